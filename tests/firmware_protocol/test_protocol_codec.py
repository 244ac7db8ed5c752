"""Frame construction, encoder argument checks, decoder checks, spec arithmetic."""

from __future__ import annotations

import struct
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
    ],
)
def test_bad_block_arguments_raise_value_error(kw) -> None:
    with pytest.raises(ValueError):
        _block(**kw)


def test_bad_summary_and_status_arguments_raise_value_error() -> None:
    for call in (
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
    b = _block(samples=samples, sample_rate_hz=1 / 3, speed_rad_s=0.1)
    samples[0, 0] = 99  # the caller's array is copied, not shared
    assert b.samples[0, 0] == 0 and not b.samples.flags.writeable
    assert b.sample_rate_hz == float(np.float32(1 / 3))
    with pytest.raises(AttributeError):
        b.seq = 5  # type: ignore[misc]
    s = Summary1X(0, 0, [1.0], [-np.pi / 2])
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


def test_header_counts_are_checked_against_the_length() -> None:
    raw = bytearray(encode_frame(_block()))
    struct.pack_into("<I", raw, 24, 9)  # samples_per_channel 8 -> 9, CRC fixed up
    with pytest.raises(MalformedFrame):
        decode_frame(_recrc(raw))
    raw = bytearray(encode_frame(_block()))
    raw[21] = 1  # reserved byte
    with pytest.raises(MalformedFrame):
        decode_frame(_recrc(raw))
    raw = bytearray(encode_frame(_block()))
    struct.pack_into("<f", raw, 36, float("nan"))  # scale
    with pytest.raises(MalformedFrame):
        decode_frame(_recrc(raw))
    st = bytearray(encode_frame(Status(0, 0, Health.OK)))
    st[1] = 1  # a 36-byte status read as a block: too short for a block header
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
    assert accel_block_size(2, 4096, 510) == 18472
    # 2 ch x 4096 @ 5120 Hz streamed continuously (1.25 blocks/s), 8N1, worst-case COBS
    assert required_baud() == pytest.approx(wire_size_max(accel_block_size(2, 4096, 510)) * 1.25 * 10)
    assert 230_000 < required_baud() < 235_000 < 921_600
    assert required_baud(frames_per_s=1.0) < required_baud()


def test_public_api_is_exported() -> None:
    for name in fp.__all__:
        assert hasattr(fp, name), name
