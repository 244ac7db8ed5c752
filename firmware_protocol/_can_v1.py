"""Version-1 classic-CAN trains (PROTOCOL.md 9.4): 11-bit IDs 0x100..0x32F, nodes 0..15.

Kept so that deployed version-1 nodes keep working; new nodes use ``_can_v2``.  Pure
functions over (arbitration id, 8 data bytes); ``canbus.ClassicCanAssembler`` does the
bookkeeping for both versions.
"""

from __future__ import annotations

import enum
import struct
from typing import Any

from .frames import Status, Summary1X
from .spec import Flag

__all__ = ["V1_MAX_NODE_ID", "CanIdV1", "to_can_v1", "classify_v1", "part_v1", "complete_v1", "build_v1"]

V1_MAX_NODE_ID = 15  # the low 4 bits of every arbitration ID


class CanIdV1(enum.IntEnum):
    """Version-1 base IDs; add the node ID (0..15).  They collide with CANopen's (PROTOCOL.md 5.3)."""

    SUMMARY_HEAD = 0x100
    SUMMARY_TIME = 0x110
    SUMMARY_CHANNEL = 0x120
    STATUS_HEAD = 0x300
    STATUS_TIME = 0x310
    STATUS_INFO = 0x320
    ISOTP_SENSOR_TX = 0x400  # CAN FD, ISO-TP: sensor -> host
    ISOTP_HOST_TX = 0x440  # CAN FD, ISO-TP: host -> sensor (flow control)


_HEAD = struct.Struct("<If")  # summary: seq, speed
_STATUS_HEAD = struct.Struct("<II")  # status: seq, dropped_samples
_TIME = struct.Struct("<BBHI")  # seq8, flags, timestamp low 16 bits, timestamp bits 16..47
_CHANNEL = struct.Struct("<BBHf")  # seq8, channels<<4 | index, phase steps, amplitude
_INFO = struct.Struct("<BBHBBH")  # seq8, health, error_bits, fw major, minor, patch
_TS_LIMIT = 1 << 48
_SPEED_VALID = int(Flag.SPEED_VALID)
_KEYPHASOR = int(Flag.KEYPHASOR)
_TRAIN = {
    CanIdV1.SUMMARY_HEAD: ("summary", "head"),
    CanIdV1.SUMMARY_TIME: ("summary", "time"),
    CanIdV1.SUMMARY_CHANNEL: ("summary", "channel"),
    CanIdV1.STATUS_HEAD: ("status", "head"),
    CanIdV1.STATUS_TIME: ("status", "time"),
    CanIdV1.STATUS_INFO: ("status", "info"),
}


def _id(kind: CanIdV1, node_id: int) -> int:
    if not 0 <= node_id <= V1_MAX_NODE_ID:
        raise ValueError(f"node_id={node_id} outside 0..{V1_MAX_NODE_ID} (version 1)")
    return int(kind) + node_id


def _time(kind: CanIdV1, node_id: int, seq: int, flags: int, ts: int) -> tuple[int, bytes]:
    if flags > 0xFF:
        raise ValueError(f"flags=0x{flags:04x}: version-1 classic CAN carries only the low 8 flag bits")
    if ts >= _TS_LIMIT:
        raise ValueError(f"timestamp_us={ts} >= 2**48 cannot be sent on classic CAN")
    return _id(kind, node_id), _TIME.pack(seq & 0xFF, flags, ts & 0xFFFF, ts >> 16)


def to_can_v1(frame: Summary1X | Status, node_id: int) -> list[tuple[int, bytes]]:
    """(id, data) pairs, in sending order, of a version-1 summary or status."""
    if isinstance(frame, Summary1X):
        s = frame
        flags = s.flags | (_SPEED_VALID if s.speed_rad_s is not None else 0)
        flags |= _KEYPHASOR if s.phase_steps is not None else 0
        speed = 0.0 if s.speed_rad_s is None else s.speed_rad_s
        out = [(_id(CanIdV1.SUMMARY_HEAD, node_id), _HEAD.pack(s.seq, speed))]
        out.append(_time(CanIdV1.SUMMARY_TIME, node_id, s.seq, flags, s.timestamp_us))
        steps = s.phase_steps
        for i in range(s.channels):
            phase = 0 if steps is None else int(steps[i])
            data = _CHANNEL.pack(s.seq & 0xFF, (s.channels << 4) | i, phase, float(s.amplitude[i]))
            out.append((_id(CanIdV1.SUMMARY_CHANNEL, node_id), data))
        return out
    st = frame
    major, minor, patch = st.firmware_version
    return [
        (_id(CanIdV1.STATUS_HEAD, node_id), _STATUS_HEAD.pack(st.seq, st.dropped_samples)),
        _time(CanIdV1.STATUS_TIME, node_id, st.seq, st.flags, st.timestamp_us),
        (_id(CanIdV1.STATUS_INFO, node_id), _INFO.pack(st.seq & 0xFF, st.health, st.error_bits, major, minor, patch)),
    ]


def classify_v1(arb_id: int) -> tuple[int, str, str] | None:
    """(node, train, role) of a version-1 train ID; None for anything else."""
    try:
        kind = CanIdV1(arb_id & ~V1_MAX_NODE_ID)
    except ValueError:
        return None
    role = _TRAIN.get(kind)
    return None if role is None else (arb_id & V1_MAX_NODE_ID, *role)


def part_v1(role: str, train: str, data: bytes) -> tuple[Any, int, int | None]:
    """(part key, seq8, channel count or None) of one message; ValueError when inconsistent."""
    if role == "head":
        return "head", data[0], None  # seq u32 little-endian: its low byte is data[0]
    if role == "channel":
        channels, index = data[1] >> 4, data[1] & 0x0F
        if not 1 <= channels <= 8 or index >= channels:
            raise ValueError(f"bad channel byte 0x{data[1]:02x}")
        return ("channel", index), data[0], channels
    return role, data[0], None


def complete_v1(train: str, parts: dict[Any, bytes], channels: int | None) -> bool:
    """Whether a train holds every message it needs."""
    if "head" not in parts or "time" not in parts:
        return False
    if train == "status":
        return "info" in parts
    return channels is not None and all(("channel", i) in parts for i in range(channels))


def build_v1(train: str, parts: dict[Any, bytes], channels: int | None) -> Summary1X | Status:
    """The frame of a complete train; ValueError when its fields are inconsistent."""
    _, flags, ts_lo, ts_hi = _TIME.unpack(parts["time"])
    ts = ts_hi << 16 | ts_lo
    if train == "status":
        seq, dropped = _STATUS_HEAD.unpack(parts["head"])
        _, health, err_bits, major, minor, patch = _INFO.unpack(parts["info"])
        return Status(seq, ts, health, err_bits, dropped, (major, minor, patch), flags, version=1)
    seq, speed = _HEAD.unpack(parts["head"])
    recs = [_CHANNEL.unpack(parts[("channel", i)]) for i in range(channels or 0)]
    has_speed, has_kp = bool(flags & _SPEED_VALID), bool(flags & _KEYPHASOR)
    if not has_speed and parts["head"][4:8] != bytes(4):
        raise ValueError("speed field is not 0 without SPEED_VALID")
    if not has_kp and any(r[2] for r in recs):
        raise ValueError("phase without KEYPHASOR")
    return Summary1X.from_phase_steps(
        seq,
        ts,
        [r[3] for r in recs],
        [r[2] for r in recs] if has_kp else None,
        speed if has_speed else None,
        flags & ~(_SPEED_VALID | _KEYPHASOR),
        version=1,
    )
