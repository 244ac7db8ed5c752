"""Property tests (hypothesis): round trips, arbitrary bytes, stream chunking, classic CAN."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from firmware_protocol import (
    AccelBlock,
    Axis,
    ChannelInfo,
    ClassicCanAssembler,
    DecodeError,
    DeviceInfo,
    Health,
    HostMessage,
    NodeFrame,
    Poll,
    Quantity,
    RequestDeviceInfo,
    SensorType,
    SetConfig,
    Status,
    StreamDecoder,
    Summary1X,
    TimeSync,
    decode_frame,
    encode_frame,
    encode_wire,
    frame_to_can,
)
from firmware_protocol.spec import COMMON_HEADER, MAX_CHANNELS

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
u16 = st.integers(0, 0xFFFF)
extra_flags = st.integers(0, 0xFFFF).map(lambda f: f & ~0x7)  # CLIPPED comes from the channels
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
versions = st.sampled_from([1, 2])
rates = st.floats(min_value=1.0, max_value=1e6, width=32)


def f32_between(lo: float, hi: float) -> st.SearchStrategy[float]:
    """float32 values inside [lo, hi] (the bounds themselves need not be float32 numbers)."""
    a, b = np.float32(lo), np.float32(hi)
    a = a if float(a) >= lo else np.nextafter(a, np.float32(np.inf))  # compared in float64, not float32
    b = b if float(b) <= hi else np.nextafter(b, np.float32(-np.inf))
    return st.floats(min_value=float(a), max_value=float(b), width=32)


scales = f32_between(1e-12, 1e3)
text = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=16)


def _speed(draw: st.DrawFn, version: int) -> float | None:
    lo = 0.0 if version == 2 else -5e4
    return draw(st.none() | st.floats(min_value=lo, max_value=5e4, width=32))


@st.composite
def _v2_channels(draw: st.DrawFn, c: int, version: int) -> dict:
    if version == 1:
        return dict(clipped=[draw(st.booleans())] * c)
    comp = draw(st.lists(st.booleans(), min_size=c, max_size=c))
    delays = [0.0 if k else draw(st.floats(0, 1.0, width=32)) for k in comp]
    return dict(
        boot_id=draw(u32),
        node=draw(st.integers(0, 31) | st.integers(0, 254)),  # CAN nodes are 0..31
        quantity=draw(st.lists(st.sampled_from(list(Quantity)), min_size=c, max_size=c)),
        group_delay_s=delays,
        delay_compensated=comp,
        clipped=draw(st.lists(st.booleans(), min_size=c, max_size=c)),
        sensor_fault=draw(st.lists(st.integers(0, 15), min_size=c, max_size=c)),
    )


@st.composite
def accel_blocks(draw: st.DrawFn, max_samples: int = 48) -> AccelBlock:
    version = draw(versions)
    c = draw(st.integers(1, MAX_CHANNELS))
    n = draw(st.integers(1, max_samples))
    rate = draw(rates)
    span_ns = n * 1e9 / float(np.float32(rate))
    kw = draw(_v2_channels(c, version))
    edges = None
    if span_ns <= 2**32 - 1 and draw(st.booleans()):
        top = min(2**32 - 1, int(np.ceil(span_ns)) - 1)
        edges = [e for e in sorted(draw(st.sets(st.integers(0, max(top, 0)), max_size=12))) if e < span_ns]
    if version == 2:
        kw["samples_lost"] = draw(st.integers(0, n))
    return AccelBlock(
        seq=draw(u32),
        timestamp_us=draw(u64),
        sample_rate_hz=rate,
        scale=draw(arrays(np.float32, c, elements=scales)),
        samples=draw(arrays(np.int16, (n, c))),
        speed_rad_s=_speed(draw, version),
        keyphasor_ns=None if edges is None else np.array(edges, dtype=np.uint32),
        flags=draw(extra_flags),
        version=version,
        **kw,
    )


@st.composite
def summaries(
    draw: st.DrawFn,
    ts: st.SearchStrategy[int] = u64,
    flags: st.SearchStrategy[int] = extra_flags,
    version: st.SearchStrategy[int] = versions,
) -> Summary1X:
    v = draw(version)
    c = draw(st.integers(1, MAX_CHANNELS))
    phase = draw(st.none() | arrays(np.float64, c, elements=st.floats(-50, 50)))
    amp = draw(arrays(np.float32, c, elements=st.floats(0, 1e6, width=32)))
    kw = draw(_v2_channels(c, v))
    if v == 2:
        kw |= dict(
            window_s=draw(f32_between(1e-3, 3600)),
            revolutions=draw(u16),
            quality_pct=draw(st.lists(st.integers(0, 100), min_size=c, max_size=c)),
        )
    return Summary1X(draw(u32), draw(ts), amp, phase, _speed(draw, v), draw(flags), version=v, **kw)


@st.composite
def statuses(
    draw: st.DrawFn,
    ts: st.SearchStrategy[int] = u64,
    flags: st.SearchStrategy[int] = u16,
    version: st.SearchStrategy[int] = versions,
) -> Status:
    v = draw(version)
    fw = (draw(st.integers(0, 255)), draw(st.integers(0, 255)), draw(st.integers(0, 0xFFFF)))
    node = draw(st.integers(0, 31) | st.integers(0, 254))
    kw = dict(boot_id=draw(u32), node=node, channel_faults=draw(st.integers(0, 255)))
    return Status(
        draw(u32),
        draw(ts),
        draw(st.sampled_from(Health)),
        draw(st.integers(0, 0xFFFF)),
        draw(u32),
        fw,
        draw(flags),
        version=v,
        **(kw if v == 2 else {}),
    )


@st.composite
def device_infos(draw: st.DrawFn) -> DeviceInfo:
    chans = draw(
        st.lists(
            st.builds(
                ChannelInfo,
                st.sampled_from(list(SensorType)),
                st.sampled_from(list(Quantity)),
                f32_between(1e-9, 1e9),
                st.sampled_from(list(Axis)),
                f32_between(0, 6.28),
                text,
                text,
            ),
            min_size=1,
            max_size=MAX_CHANNELS,
        )
    )
    return DeviceInfo(
        draw(u32), draw(u64), draw(text), (1, 2, 3), tuple(chans), draw(rates), draw(st.integers(1, 65536)),
        draw(u16), draw(u16), boot_id=draw(u32), node=draw(st.integers(0, 254)),
    )  # fmt: skip


host = dict(boot_id=u32, node=st.integers(0, 255))
host_messages = st.one_of(
    st.builds(RequestDeviceInfo, u32, u64, u16, **host),
    st.builds(SetConfig, u32, u64, rates, st.integers(1, 65536), u16, **host),
    st.builds(TimeSync, u32, u64, st.integers(1, 2**32 - 1), u16, **host),
    st.builds(Poll, u32, u64, st.integers(51, 2**32 - 1), u16, u16, boot_id=u32, node=st.integers(0, 254)),
)


frames = st.one_of(accel_blocks(), summaries(), statuses(), device_infos(), host_messages)


@SETTINGS
@given(frames)
def test_round_trip_is_exact(frame) -> None:
    raw = encode_frame(frame)
    back = decode_frame(raw)
    assert back == frame
    assert encode_frame(back) == raw
    assert COMMON_HEADER.unpack_from(raw)[3] == len(raw)  # the length field
    assert zlib.crc32(raw[:-4]) == int.from_bytes(raw[-4:], "little")


@SETTINGS
@given(st.binary(max_size=400))
def test_decode_frame_of_any_bytes_raises_only_decode_errors(data: bytes) -> None:
    try:
        decode_frame(data)
    except DecodeError:
        pass


@st.composite
def crc_valid_frames(draw: st.DrawFn) -> bytes:
    """Random bodies behind a well-formed header and a correct CRC: drives the field checks."""
    body = draw(st.binary(max_size=160))
    n = 20 + len(body) + 4
    head = COMMON_HEADER.pack(
        draw(st.sampled_from([1, 1, 1, 2, 2, 2, 0, 255])),
        draw(st.sampled_from([0, 1, 2, 3, 4, 5, 0x81, 0x82, 0x83, 0x84])),
        draw(st.integers(0, 0xFFFF)),
        draw(st.sampled_from([n, n, n, n - 1, n + 1, 0, 2**32 - 1])),
        draw(u32),
        draw(u64),
    )
    raw = head + body
    return raw + struct.pack("<I", zlib.crc32(raw))


@SETTINGS
@given(crc_valid_frames())
def test_crc_valid_garbage_is_rejected_or_decodes_bijectively(raw: bytes) -> None:
    try:
        frame = decode_frame(raw)
    except DecodeError:
        return
    assert encode_frame(frame) == raw  # reserved bytes are checked: one frame, one encoding


@SETTINGS
@given(st.lists(frames, min_size=1, max_size=4), st.lists(st.binary(max_size=40), min_size=5, max_size=5))
def test_stream_recovers_every_frame_between_junk(fs, junk) -> None:
    """Junk (ended by a delimiter) before, between and after frames never costs a frame."""
    stream = b"".join(j + b"\x00" + encode_wire(f) for j, f in zip(junk, fs, strict=False)) + junk[-1]
    dec = StreamDecoder()
    out = dec.feed(stream)
    good = [x for x in out if not isinstance(x, DecodeError)]
    assert good == fs
    assert dec.stats.frames == len(fs)
    assert dec.buffered_bytes <= dec.max_encoded_bytes


v2_frames = st.one_of(
    accel_blocks().filter(lambda f: f.version == 2),
    summaries(version=st.just(2)),
    statuses(version=st.just(2)),
    device_infos(),
    host_messages,
)


@SETTINGS
@given(st.lists(v2_frames, min_size=1, max_size=4), st.lists(st.binary(max_size=40), min_size=5, max_size=5))
def test_a_version_2_frame_after_noise_without_delimiter_is_never_lost(fs, junk) -> None:
    """Version 2's leading delimiter: line noise right before a frame (no 0x00 in it) costs no frame."""
    junk = [j.replace(b"\x00", b"\x01") for j in junk]
    stream = b"".join(j + encode_wire(f) for j, f in zip(junk, fs, strict=False)) + junk[-1]
    out = StreamDecoder().feed(stream)
    assert [x for x in out if not isinstance(x, DecodeError)] == fs


def _summary(items: list) -> list:
    return [(type(x).__name__, str(x)) if isinstance(x, DecodeError) else x for x in items]


@SETTINGS
@given(
    st.lists(st.one_of(frames.map(encode_wire), st.binary(max_size=60)), max_size=6).map(b"".join),
    st.lists(st.integers(0, 2000), max_size=6),
)
def test_stream_result_does_not_depend_on_chunking(stream: bytes, cuts: list[int]) -> None:
    whole = StreamDecoder().feed(stream)
    dec = StreamDecoder()
    pieces: list = []
    bounds = [0, *sorted(c % (len(stream) + 1) for c in cuts), len(stream)]
    for a, b in zip(bounds, bounds[1:], strict=False):
        pieces += dec.feed(memoryview(stream)[a:b])
    assert _summary(pieces) == _summary(whole)


@SETTINGS
@given(st.binary(max_size=3000), st.integers(8, 200))
def test_stream_of_any_bytes_never_raises_and_stays_bounded(data: bytes, max_frame: int) -> None:
    dec = StreamDecoder(max_frame_bytes=max_frame)
    for i in range(0, len(data), 97):
        for item in dec.feed(data[i : i + 97]):
            assert isinstance(item, DecodeError | AccelBlock | Summary1X | Status | DeviceInfo | HostMessage)
        assert dec.buffered_bytes <= dec.max_encoded_bytes
    assert dec.stats.bytes_in == len(data)


@SETTINGS
@given(frames, st.data())
def test_a_damaged_frame_never_comes_out_as_another_frame(frame, data) -> None:
    wire = bytearray(encode_wire(frame))
    for _ in range(data.draw(st.integers(1, 4))):
        wire[data.draw(st.integers(0, len(wire) - 1))] ^= 1 << data.draw(st.integers(0, 7))
    for item in StreamDecoder().feed(bytes(wire)):
        if not isinstance(item, DecodeError):
            assert encode_frame(item) == encode_frame(frame)


can_ts = st.integers(0, 2**48 - 1)
can_frames = st.one_of(
    summaries(ts=can_ts, flags=st.integers(0, 0xFF).map(lambda f: f & ~0x7), version=st.just(1)),
    statuses(ts=can_ts, flags=st.integers(0, 0xFF), version=st.just(1)),
    summaries(ts=can_ts, version=st.just(2)).filter(lambda f: f.node <= 31),  # v2: all 16 flag bits
    statuses(ts=can_ts, version=st.just(2)).filter(lambda f: f.node <= 31),
)


@SETTINGS
@given(can_frames, st.integers(0, 15))
def test_classic_can_round_trip(frame, node) -> None:
    node = frame.node if frame.version == 2 else node
    msgs = frame_to_can(frame, node)
    assert all(len(m.data) == 8 and m.arbitration_id < 0x800 for m in msgs)
    asm = ClassicCanAssembler()
    out = [x for m in msgs for x in asm.feed(m.arbitration_id, m.data)]
    assert len(out) == 1 and isinstance(out[0], NodeFrame)
    assert out[0].node_id == node and out[0].frame == frame


@SETTINGS
@given(can_frames, st.lists(st.tuples(st.integers(0, 0x7FF), st.binary(max_size=9)), max_size=12))
def test_can_assembler_survives_any_messages(frame, noise) -> None:
    asm = ClassicCanAssembler()
    for arb, data in noise:
        for item in asm.feed(arb, data):
            assert isinstance(item, DecodeError | NodeFrame)
    # after any noise, a complete train still comes through
    msgs = frame_to_can(frame, frame.node if frame.version == 2 else 9)
    out = [x for m in msgs for x in asm.feed(m.arbitration_id, m.data)]
    assert isinstance(out[-1], NodeFrame) and out[-1].frame == frame


def test_timestamps_beyond_48_bits_do_not_fit_classic_can() -> None:
    with pytest.raises(ValueError):
        frame_to_can(Status(0, 2**48, Health.OK, version=1), 1)


@SETTINGS
@given(can_frames, st.data())
def test_double_receptions_anywhere_in_a_train_never_lose_it(frame, data) -> None:
    """CAN's double reception repeats a message right after itself; any such repeats cost nothing."""
    node = frame.node if frame.version == 2 else 9
    msgs = frame_to_can(frame, node)
    repeats = data.draw(st.lists(st.integers(0, len(msgs) - 1), max_size=6))
    stream = [m for i, m in enumerate(msgs) for m in [m] * (1 + repeats.count(i))]
    asm = ClassicCanAssembler()
    out = [x for m in stream for x in asm.feed(m.arbitration_id, m.data)]
    assert [(x.node_id, x.frame) for x in out] == [(node, frame)]
    assert asm.duplicates == len(repeats) and sum(asm.errors.values()) == 0
