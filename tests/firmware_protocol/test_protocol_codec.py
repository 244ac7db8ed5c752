"""Frame construction, encoder argument checks, decoder checks, spec arithmetic."""

from __future__ import annotations

import struct
import warnings
import zlib

import numpy as np
import pytest

import firmware_protocol as fp
from firmware_protocol import (
    AccelBlock,
    CrcError,
    DecodeError,
    Flag,
    Health,
    MalformedFrame,
    ProtocolError,
    Status,
    Summary1X,
    TruncatedFrame,
    decode_frame,
    encode_frame,
)
from firmware_protocol.spec import MAX_FRAME_BYTES, accel_block_size, required_baud, wire_size_max


def _block(**kw) -> AccelBlock:
    args = dict(seq=1, timestamp_us=2, sample_rate_hz=5120.0, scale=[0.01, 0.02], samples=np.zeros((8, 2), np.int16))
    args.update(kw)
    return AccelBlock(**args)


def _recrc(raw: bytes | bytearray) -> bytes:
    raw = bytearray(raw)
    struct.pack_into("<I", raw, len(raw) - 4, zlib.crc32(raw[:-4]))
    return bytes(raw)


@pytest.mark.parametrize(
    "kw",
    [
        dict(samples=np.zeros((8,), np.int16)),  # not 2-D
        dict(samples=np.zeros((0, 2), np.int16)),  # no samples
        dict(samples=np.zeros((4, 9), np.int16), scale=[1.0] * 9),  # too many channels
        dict(samples=np.full((4, 2), 40000)),  # beyond int16
        dict(samples=np.zeros((4, 2)) + 0.5),  # floats are not counts
        dict(scale=[0.01]),  # one scale per channel
        dict(scale=[0.01, float("nan")]),
        dict(scale=[0.01, 0.0]),
        dict(sample_rate_hz=0.0),
        dict(sample_rate_hz=float("inf")),
        dict(speed_rad_s=float("nan")),
        dict(keyphasor_ns=[5, 5]),  # not strictly increasing
        dict(keyphasor_ns=[-1]),
        dict(keyphasor_ns=np.arange(5000)),  # too many edges
        dict(flags=int(Flag.SPEED_VALID)),  # implied by speed_rad_s
        dict(flags=0x10000),
        dict(seq=2**32),
        dict(seq=1.5),
        dict(timestamp_us=-1),
        dict(samples=np.zeros((8192, 8), np.int16), scale=[1.0] * 8),  # > MAX_FRAME_BYTES
        # finite but implausible (PROTOCOL.md 1.1)
        dict(sample_rate_hz=1e-45),
        dict(sample_rate_hz=3.4e38),
        dict(speed_rad_s=1e30),
        dict(speed_rad_s=-1.0),  # version 2 sends the magnitude; the direction is a flag
        dict(scale=[0.01, 3e38]),
        dict(scale=[0.01, 1e-20]),
        dict(keyphasor_ns=[10, 5_000_000]),  # after the end of an 8-sample block (1.5625 ms)
        dict(sample_rate_hz=1.0, samples=np.zeros((5, 2), np.int16), keyphasor_ns=[]),  # 5 s > u32 ns of edges
        # version-2 fields
        dict(quantity=[1, 4]),
        dict(group_delay_s=[0.0, -1e-3]),
        dict(group_delay_s=[0.0, 2.0]),
        dict(group_delay_s=[1e-3, 0.0], delay_compensated=[True, False]),  # compensated means nothing is left
        dict(sensor_fault=[0, 16]),
        dict(clipped=[False, False], flags=int(Flag.CLIPPED)),
        dict(samples_lost=9),  # more than the block holds
        dict(node=255),  # the broadcast address is for host -> node frames
        dict(boot_id=2**32),
        dict(version=3),
        # version 1 cannot carry them
        dict(version=1, boot_id=1),
        dict(version=1, quantity=[1, 3]),
        dict(version=1, clipped=[True, False]),
        dict(version=1, samples_lost=1),
    ],
)
def test_bad_block_arguments_raise_value_error(kw) -> None:
    with pytest.raises(ValueError):
        _block(**kw)


def test_bad_summary_and_status_arguments_raise_value_error() -> None:
    for call in (
        lambda: Summary1X(0, 0, [1.0]),  # version 2 states its window
        lambda: Summary1X(0, 0, [1.0], window_s=1e-6),
        lambda: Summary1X(0, 0, [1.0], window_s=1.0, quality_pct=[101]),
        lambda: Summary1X(0, 0, [1.0], window_s=1.0, revolutions=70000),
        lambda: Summary1X(0, 0, [2e7], window_s=1.0),  # implausible amplitude
        lambda: Summary1X(0, 0, [1.0], window_s=1.0, version=1),  # version 1 has no window
        lambda: Status(0, 0, Health.OK, channel_faults=1, version=1),
        lambda: Status(0, 0, Health.OK, channel_faults=256),
        lambda: Summary1X(0, 0, [-1.0]),
        lambda: Summary1X(0, 0, [1.0] * 9),
        lambda: Summary1X(0, 0, [1.0, 2.0], [0.0]),
        lambda: Summary1X(0, 0, [1.0], [float("inf")]),
        lambda: Status(0, 0, 7),
        lambda: Status(0, 0, Health.OK, firmware_version=(1, 2)),
        lambda: Status(0, 0, Health.OK, firmware_version=(256, 0, 0)),
        lambda: Status(0, 0, Health.OK, dropped_samples=2**32),
        lambda: encode_frame(object()),  # type: ignore[arg-type]
    ):
        with pytest.raises(ValueError):
            call()


def test_frames_are_immutable_and_hold_wire_precision() -> None:
    samples = np.arange(16, dtype=np.int16).reshape(8, 2)
    b = _block(samples=samples, sample_rate_hz=1000 / 3, speed_rad_s=0.1)
    samples[0, 0] = 99  # the caller's array is copied, not shared
    assert b.samples[0, 0] == 0 and not b.samples.flags.writeable
    assert b.sample_rate_hz == float(np.float32(1000 / 3))
    with pytest.raises(AttributeError):
        b.seq = 5  # type: ignore[misc]
    s = Summary1X(0, 0, [1.0], [-np.pi / 2], window_s=1.0)
    assert s.phase_steps[0] == 49152 and s.phase_rad[0] == pytest.approx(1.5 * np.pi)


def test_decoded_block_is_zero_copy_numpy() -> None:
    b = _block(samples=np.arange(-8, 8, dtype=np.int16).reshape(8, 2), keyphasor_ns=[10, 20], speed_rad_s=100.0)
    raw = encode_frame(b)
    d = decode_frame(raw)
    assert d.samples.dtype == np.int16 and d.samples.shape == (8, 2)
    assert not d.samples.flags.writeable and not d.samples.flags.owndata  # a view on the frame bytes
    assert d.scale.dtype == np.float32 and d.keyphasor_ns.dtype == np.uint32
    np.testing.assert_allclose(d.acceleration(), b.samples * np.float32([0.01, 0.02]))
    assert d.duration_s == pytest.approx(8 / 5120)


def test_flags_round_trip_including_unknown_bits() -> None:
    b = _block(flags=0x8000 | int(Flag.CLIPPED), speed_rad_s=1.0, keyphasor_ns=[])
    raw = encode_frame(b)
    assert struct.unpack_from("<H", raw, 2)[0] == 0x8000 | 0x7
    assert decode_frame(raw).flags == 0x8004


@pytest.mark.parametrize(
    ("version", "spc", "reserved", "scale"),
    [(1, 24, 21, 36), (2, 32, 29, 48)],  # offsets of samples_per_channel, a reserved byte, scale[0]
)
def test_header_counts_are_checked_against_the_length(version: int, spc: int, reserved: int, scale: int) -> None:
    raw = bytearray(encode_frame(_block(version=version)))
    struct.pack_into("<I", raw, spc, 9)  # samples_per_channel 8 -> 9, CRC fixed up
    with pytest.raises(MalformedFrame):
        decode_frame(_recrc(raw))
    raw = bytearray(encode_frame(_block(version=version)))
    raw[reserved] = 1
    with pytest.raises(MalformedFrame):
        decode_frame(_recrc(raw))
    raw = bytearray(encode_frame(_block(version=version)))
    struct.pack_into("<f", raw, scale, float("nan"))
    with pytest.raises(MalformedFrame):
        decode_frame(_recrc(raw))
    st = bytearray(encode_frame(Status(0, 0, Health.OK, version=version)))
    st[1] = 1  # a status read as a block: too short for a block header
    with pytest.raises(MalformedFrame):
        decode_frame(_recrc(st))


def test_length_field_and_crc_order() -> None:
    raw = encode_frame(_block())
    with pytest.raises(TruncatedFrame):
        decode_frame(raw[:-1])
    with pytest.raises(TruncatedFrame):
        decode_frame(raw[:10])
    bad = bytearray(raw)
    bad[40] ^= 1
    with pytest.raises(CrcError):
        decode_frame(bad)
    with pytest.raises(fp.OversizeFrame):
        decode_frame(bytes(MAX_FRAME_BYTES + 1))


def test_error_tree() -> None:
    kinds = set()
    for cls in (
        fp.CrcError,
        fp.TruncatedFrame,
        fp.OversizeFrame,
        fp.UnknownVersion,
        fp.UnknownFrameType,
        fp.CobsError,
        fp.MalformedFrame,
    ):
        assert issubclass(cls, DecodeError) and issubclass(cls, ProtocolError)
        assert not issubclass(cls, ValueError)  # ValueError means "bad argument to an encoder"
        kinds.add(cls.kind)
    assert kinds == set(fp.ErrorKind)


def test_sizes_and_baud_rate() -> None:
    assert accel_block_size(2, 4096, 510, version=1) == 18472
    assert accel_block_size(2, 4096, 510) == 18472 + 8 + 2 * 8 + 4  # v2: longer header, 12-byte channel records
    # 2 ch x 4096 @ 5120 Hz streamed continuously (1.25 blocks/s), 8N1, worst-case COBS, both delimiters
    assert wire_size_max(18500) == 18500 + 73 + 2 and wire_size_max(18472, version=1) == 18472 + 73 + 1
    assert required_baud() == pytest.approx(wire_size_max(accel_block_size(2, 4096, 510)) * 1.25 * 10)
    assert 230_000 < required_baud(version=1) < required_baud() < 235_000 < 921_600
    assert required_baud(frames_per_s=1.0) < required_baud()


def test_public_api_is_exported() -> None:
    for name in fp.__all__:
        assert hasattr(fp, name), name


def test_a_signalling_nan_scale_is_refused_without_a_warning() -> None:
    snan = np.array([0x7FA00000], np.uint32).view(np.float32)  # what a mutated frame can carry
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="scale"):
            _block(scale=snan, samples=np.zeros((8, 1), np.int16))
