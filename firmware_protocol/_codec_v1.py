"""Version-1 layouts (PROTOCOL.md, "Version 1"): encoders and body decoders.

Called by ``codec`` after the common checks (size, length, CRC, version, type).  A body
decoder raises ``MalformedFrame``, or ``ValueError`` from a frame constructor (which
``codec`` turns into ``MalformedFrame``).
"""

from __future__ import annotations

import struct

import numpy as np

from .errors import MalformedFrame
from .frames import AccelBlock, Status, Summary1X
from .spec import (
    ACCEL_FIXED_SIZE,
    ACCEL_HEADER,
    COMMON_HEADER,
    COMMON_HEADER_SIZE,
    CRC_SIZE,
    DERIVED_FLAGS,
    MAX_CHANNELS,
    MAX_KEYPHASOR_EDGES,
    STATUS_BODY,
    STATUS_SIZE,
    SUMMARY_FIXED_SIZE,
    SUMMARY_HEADER,
    Flag,
    FrameType,
    accel_block_size,
    summary_size,
)

__all__ = ["encode_v1", "DECODERS_V1"]

_U32 = struct.Struct("<I")
_SUMMARY_CHANNEL = np.dtype([("amplitude", "<f4"), ("phase", "<u2"), ("reserved", "<u2")])
_SPEED_VALID = int(Flag.SPEED_VALID)  # plain ints: IntFlag arithmetic could drop unknown bits
_KEYPHASOR = int(Flag.KEYPHASOR)


def _encode_accel(b: AccelBlock) -> bytearray:
    c, n = b.channels, b.samples_per_channel
    edges = b.keyphasor_ns
    e = 0 if edges is None else int(edges.size)
    flags = b.flags
    if b.speed_rad_s is not None:
        flags |= _SPEED_VALID
    if edges is not None:
        flags |= _KEYPHASOR
    size = accel_block_size(c, n, e, 1)
    buf = bytearray(size)
    COMMON_HEADER.pack_into(buf, 0, 1, FrameType.ACCEL_BLOCK, flags, size, b.seq, b.timestamp_us)
    speed = 0.0 if b.speed_rad_s is None else b.speed_rad_s
    ACCEL_HEADER.pack_into(buf, COMMON_HEADER_SIZE, c, 0, e, n, b.sample_rate_hz, speed)
    off = ACCEL_FIXED_SIZE
    # numpy writes straight into the frame buffer: no per-sample Python work
    np.frombuffer(buf, "<f4", c, off)[:] = b.scale
    off += 4 * c
    if e:
        np.frombuffer(buf, "<u4", e, off)[:] = edges
        off += 4 * e
    np.frombuffer(buf, "<i2", n * c, off)[:] = b.samples.reshape(-1)
    return buf


def _encode_summary(s: Summary1X) -> bytearray:
    c = s.channels
    flags = s.flags
    if s.speed_rad_s is not None:
        flags |= _SPEED_VALID
    if s.phase_steps is not None:
        flags |= _KEYPHASOR
    size = summary_size(c, 1)
    buf = bytearray(size)
    COMMON_HEADER.pack_into(buf, 0, 1, FrameType.SUMMARY_1X, flags, size, s.seq, s.timestamp_us)
    speed = 0.0 if s.speed_rad_s is None else s.speed_rad_s
    SUMMARY_HEADER.pack_into(buf, COMMON_HEADER_SIZE, c, 0, 0, speed)
    rec = np.frombuffer(buf, _SUMMARY_CHANNEL, c, SUMMARY_FIXED_SIZE)
    rec["amplitude"] = s.amplitude
    if s.phase_steps is not None:
        rec["phase"] = s.phase_steps
    return buf


def _encode_status(s: Status) -> bytearray:
    buf = bytearray(STATUS_SIZE)
    COMMON_HEADER.pack_into(buf, 0, 1, FrameType.STATUS, s.flags, STATUS_SIZE, s.seq, s.timestamp_us)
    major, minor, patch = s.firmware_version
    STATUS_BODY.pack_into(buf, COMMON_HEADER_SIZE, s.health, 0, s.error_bits, s.dropped_samples, major, minor, patch)
    return buf


def encode_v1(frame: AccelBlock | Summary1X | Status) -> bytearray:
    """The frame in the version-1 layout, CRC field still 0."""
    if isinstance(frame, AccelBlock):
        return _encode_accel(frame)
    if isinstance(frame, Summary1X):
        return _encode_summary(frame)
    if isinstance(frame, Status):
        return _encode_status(frame)
    raise ValueError(f"{type(frame).__name__} has no version-1 layout")


def _decode_accel(data: bytes, flags: int, length: int, seq: int, ts: int) -> AccelBlock:
    if length < ACCEL_FIXED_SIZE + CRC_SIZE:
        raise MalformedFrame(f"{length} bytes is too short for a block header", size=length)
    c, reserved, e, n, rate, speed = ACCEL_HEADER.unpack_from(data, COMMON_HEADER_SIZE)
    if reserved:
        raise MalformedFrame("reserved byte is not 0", size=length)
    if not 1 <= c <= MAX_CHANNELS or e > MAX_KEYPHASOR_EDGES:
        raise MalformedFrame(f"channels={c} or keyphasor edges={e} out of range", size=length)
    # the length field was checked against the bytes received; now against the header's counts
    expected = accel_block_size(c, n, e, 1)
    if expected != length:
        raise MalformedFrame(f"header describes {expected} bytes, frame has {length}", size=length)
    has_speed = bool(flags & _SPEED_VALID)
    has_kp = bool(flags & _KEYPHASOR)
    if not has_kp and e:
        raise MalformedFrame("keyphasor edges without the KEYPHASOR flag", size=length)
    if not has_speed and _U32.unpack_from(data, COMMON_HEADER_SIZE + 12)[0]:
        raise MalformedFrame("speed field is not 0 without SPEED_VALID", size=length)
    off = ACCEL_FIXED_SIZE
    scale = np.frombuffer(data, "<f4", c, off)
    off += 4 * c
    edges = np.frombuffer(data, "<u4", e, off) if has_kp else None
    off += 4 * e
    samples = np.frombuffer(data, "<i2", n * c, off).reshape(n, c)
    return AccelBlock(
        seq,
        ts,
        rate,
        scale,
        samples,
        speed if has_speed else None,
        edges,
        flags & ~DERIVED_FLAGS,
        version=1,
    )


def _decode_summary(data: bytes, flags: int, length: int, seq: int, ts: int) -> Summary1X:
    if length < SUMMARY_FIXED_SIZE + CRC_SIZE:
        raise MalformedFrame(f"{length} bytes is too short for a summary header", size=length)
    c, r1, r2, speed = SUMMARY_HEADER.unpack_from(data, COMMON_HEADER_SIZE)
    if r1 or r2:
        raise MalformedFrame("reserved field is not 0", size=length)
    if not 1 <= c <= MAX_CHANNELS or summary_size(c, 1) != length:
        raise MalformedFrame(f"channels={c} does not match length {length}", size=length)
    has_speed = bool(flags & _SPEED_VALID)
    has_kp = bool(flags & _KEYPHASOR)
    if not has_speed and _U32.unpack_from(data, COMMON_HEADER_SIZE + 4)[0]:
        raise MalformedFrame("speed field is not 0 without SPEED_VALID", size=length)
    rec = np.frombuffer(data, _SUMMARY_CHANNEL, c, SUMMARY_FIXED_SIZE)
    if np.any(rec["reserved"]) or (not has_kp and np.any(rec["phase"])):
        raise MalformedFrame("reserved field or phase without KEYPHASOR is not 0", size=length)
    return Summary1X.from_phase_steps(
        seq,
        ts,
        rec["amplitude"],
        rec["phase"] if has_kp else None,
        speed if has_speed else None,
        flags & ~DERIVED_FLAGS,
        version=1,
    )


def _decode_status(data: bytes, flags: int, length: int, seq: int, ts: int) -> Status:
    if length != STATUS_SIZE:
        raise MalformedFrame(f"status frame of {length} bytes, expected {STATUS_SIZE}", size=length)
    health, reserved, err_bits, dropped, major, minor, patch = STATUS_BODY.unpack_from(data, COMMON_HEADER_SIZE)
    if reserved:
        raise MalformedFrame("reserved byte is not 0", size=length)
    return Status(seq, ts, health, err_bits, dropped, (major, minor, patch), flags, version=1)


#: frame type -> body decoder(data, flags, length, seq, timestamp_us)
DECODERS_V1 = {
    FrameType.ACCEL_BLOCK: _decode_accel,
    FrameType.SUMMARY_1X: _decode_summary,
    FrameType.STATUS: _decode_status,
}
