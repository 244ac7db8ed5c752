"""Version-2 classic-CAN trains (PROTOCOL.md 5.3): one multiplexed 11-bit ID per node.

ID = base + node (base 0x680 by default, nodes 0..31); byte 0 is the multiplexor, byte 1
``seq & 0xFF``.  Pure functions over (arbitration id, 8 data bytes); ``canbus`` does the
bookkeeping.  The DBC file ``can/fp_classic_v2.dbc`` describes the same layout.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from .frames import Status, Summary1X
from .spec import Flag

__all__ = [
    "DEFAULT_BASE",
    "MAX_NODE_ID",
    "NODE_SPAN",
    "ISOTP_NODE_TX_OFFSET",
    "ISOTP_HOST_TX_OFFSET",
    "Mux",
    "check_base",
    "to_can_v2",
    "part_v2",
    "complete_v2",
    "build_v2",
]

DEFAULT_BASE = 0x680  # 0x680..0x6DF: the block CANopen's predefined set and CiA 301's restricted IDs leave free
MAX_NODE_ID = 31
NODE_SPAN = 0x20  # IDs per use: trains at base, ISO-TP node -> host at base + 0x20, host -> node at base + 0x40
ISOTP_NODE_TX_OFFSET = 0x20
ISOTP_HOST_TX_OFFSET = 0x40


class Mux:
    """Byte 0 of a version-2 train message."""

    SUMMARY_HEAD = 0x00
    SUMMARY_TIME = 0x01
    SUMMARY_BOOT = 0x02
    SUMMARY_SPEED = 0x03
    SUMMARY_WINDOW = 0x04
    SUMMARY_CHANNEL = 0x10  # + channel
    SUMMARY_CHANNEL_INFO = 0x20  # + channel
    STATUS_HEAD = 0x30
    STATUS_TIME = 0x31
    STATUS_BOOT = 0x32
    STATUS_INFO = 0x33
    STATUS_DROPPED = 0x34


_SUMMARY_FIXED = (Mux.SUMMARY_HEAD, Mux.SUMMARY_TIME, Mux.SUMMARY_BOOT, Mux.SUMMARY_SPEED, Mux.SUMMARY_WINDOW)
_STATUS_ALL = frozenset(range(Mux.STATUS_HEAD, Mux.STATUS_DROPPED + 1))
_TS_LIMIT = 1 << 48
_SPEED_VALID, _KEYPHASOR, _CLIPPED = int(Flag.SPEED_VALID), int(Flag.KEYPHASOR), int(Flag.CLIPPED)
_U32_U16 = struct.Struct("<BBIH")  # mux, seq8, u32, u16
_TIME = struct.Struct("<BBHI")  # mux, seq8, timestamp bits 0..15, bits 16..47
_F32_U8_U8 = struct.Struct("<BBfBB")  # mux, seq8, f32, u8, u8
_CHANNEL = struct.Struct("<BBHf")  # mux, seq8, phase u16, amplitude f32
_INFO = struct.Struct("<BBBBBBH")  # mux, seq8, health, channel_faults, fw major, minor, patch


def check_base(base: int) -> int:
    """``base`` if the 0x60 IDs from it fit 11 bits and it is a multiple of 0x20; else ValueError."""
    if not isinstance(base, int) or base % NODE_SPAN or not 0 <= base <= 0x7FF - 3 * NODE_SPAN + 1:
        raise ValueError(f"base=0x{base:x}: a multiple of 0x20 with base + 0x5F <= 0x7FF")
    return base


def _ts(ts: int) -> tuple[int, int]:
    if ts >= _TS_LIMIT:
        raise ValueError(f"timestamp_us={ts} >= 2**48 cannot be sent on classic CAN")
    return ts & 0xFFFF, ts >> 16


def _info_byte(quantity: int, clipped: bool, compensated: bool, fault: int) -> int:
    return (quantity & 0x3) | (0x4 if clipped else 0) | (0x8 if compensated else 0) | (fault << 4)


def to_can_v2(frame: Summary1X | Status, node_id: int, base: int = DEFAULT_BASE) -> list[tuple[int, bytes]]:
    """(id, data) pairs, in sending order, of a version-2 summary or status."""
    if not 0 <= node_id <= MAX_NODE_ID:
        raise ValueError(f"node_id={node_id} outside 0..{MAX_NODE_ID}")
    if frame.node != node_id:
        raise ValueError(f"frame.node={frame.node} but it is sent as CAN node {node_id}: they must agree")
    arb = check_base(base) + node_id
    s8 = frame.seq & 0xFF
    lo, hi = _ts(frame.timestamp_us)
    if isinstance(frame, Status):
        major, minor, patch = frame.firmware_version
        msgs = [
            _U32_U16.pack(Mux.STATUS_HEAD, s8, frame.seq, frame.error_bits),
            _TIME.pack(Mux.STATUS_TIME, s8, lo, hi),
            _U32_U16.pack(Mux.STATUS_BOOT, s8, frame.boot_id, frame.flags),
            _INFO.pack(Mux.STATUS_INFO, s8, frame.health, frame.channel_faults, major, minor, patch),
            _U32_U16.pack(Mux.STATUS_DROPPED, s8, frame.dropped_samples, 0),
        ]
        return [(arb, m) for m in msgs]
    s = frame
    flags = s.flags | (_SPEED_VALID if s.speed_rad_s is not None else 0)
    flags |= _KEYPHASOR if s.phase_steps is not None else 0
    speed = 0.0 if s.speed_rad_s is None else s.speed_rad_s
    msgs = [
        _U32_U16.pack(Mux.SUMMARY_HEAD, s8, s.seq, flags),
        _TIME.pack(Mux.SUMMARY_TIME, s8, lo, hi),
        _U32_U16.pack(Mux.SUMMARY_BOOT, s8, s.boot_id, s.revolutions),
        _F32_U8_U8.pack(Mux.SUMMARY_SPEED, s8, speed, s.channels, 0),
        _F32_U8_U8.pack(Mux.SUMMARY_WINDOW, s8, s.window_s, 0, 0),
    ]
    steps = s.phase_steps
    for c in range(s.channels):
        phase = 0 if steps is None else int(steps[c])
        msgs.append(_CHANNEL.pack(Mux.SUMMARY_CHANNEL + c, s8, phase, float(s.amplitude[c])))
        info = _info_byte(int(s.quantity[c]), bool(s.clipped[c]), bool(s.delay_compensated[c]), int(s.sensor_fault[c]))
        msgs.append(
            _F32_U8_U8.pack(Mux.SUMMARY_CHANNEL_INFO + c, s8, float(s.group_delay_s[c]), info, int(s.quality_pct[c]))
        )
    return [(arb, m) for m in msgs]


def part_v2(data: bytes) -> tuple[str, int, int, bool, int | None]:
    """(train, mux, seq8, is_head, channel count or None) of one message; ValueError for an unknown mux."""
    mux, seq8 = data[0], data[1]
    if mux in _STATUS_ALL:
        return "status", mux, seq8, mux == Mux.STATUS_HEAD, None
    channel_mux = Mux.SUMMARY_CHANNEL <= mux < Mux.SUMMARY_CHANNEL + 8
    info_mux = Mux.SUMMARY_CHANNEL_INFO <= mux < Mux.SUMMARY_CHANNEL_INFO + 8
    if mux not in _SUMMARY_FIXED and not channel_mux and not info_mux:
        raise ValueError(f"unknown multiplexor 0x{mux:02x}")
    channels = None
    if mux == Mux.SUMMARY_SPEED:
        channels = data[6]
        if not 1 <= channels <= 8 or data[7]:
            raise ValueError(f"SUMMARY_SPEED: channels={channels}, reserved byte {data[7]}")
    return "summary", mux, seq8, mux == Mux.SUMMARY_HEAD, channels


def complete_v2(train: str, parts: dict[Any, bytes], channels: int | None) -> bool:
    """Whether a train holds every message it needs (extra channel messages are an error at build)."""
    if train == "status":
        return _STATUS_ALL.issubset(parts)
    if channels is None or not all(m in parts for m in _SUMMARY_FIXED):
        return False
    return all(Mux.SUMMARY_CHANNEL + c in parts and Mux.SUMMARY_CHANNEL_INFO + c in parts for c in range(channels))


def build_v2(train: str, parts: dict[Any, bytes], channels: int | None, node: int) -> Summary1X | Status:
    """The frame of a complete train; ValueError when its fields are inconsistent."""
    _, _, lo, hi = _TIME.unpack(parts[Mux.SUMMARY_TIME if train == "summary" else Mux.STATUS_TIME])
    ts = hi << 16 | lo
    if train == "status":
        _, _, seq, err_bits = _U32_U16.unpack(parts[Mux.STATUS_HEAD])
        _, _, boot, flags = _U32_U16.unpack(parts[Mux.STATUS_BOOT])
        _, _, health, faults, major, minor, patch = _INFO.unpack(parts[Mux.STATUS_INFO])
        _, _, dropped, reserved = _U32_U16.unpack(parts[Mux.STATUS_DROPPED])
        if reserved:
            raise ValueError("STATUS_DROPPED: reserved bytes are not 0")
        return Status(
            seq, ts, health, err_bits, dropped, (major, minor, patch), flags,
            version=2, boot_id=boot, node=node, channel_faults=faults,
        )  # fmt: skip
    c = channels or 0
    if any(m >= Mux.SUMMARY_CHANNEL and (m & 0x0F) >= c for m in parts):
        raise ValueError(f"channel messages beyond the {c} channels of SUMMARY_SPEED")
    _, _, seq, flags = _U32_U16.unpack(parts[Mux.SUMMARY_HEAD])
    _, _, boot, revolutions = _U32_U16.unpack(parts[Mux.SUMMARY_BOOT])
    _, _, speed, _, _ = _F32_U8_U8.unpack(parts[Mux.SUMMARY_SPEED])
    _, _, window, r1, r2 = _F32_U8_U8.unpack(parts[Mux.SUMMARY_WINDOW])
    if r1 or r2:
        raise ValueError("SUMMARY_WINDOW: reserved bytes are not 0")
    ch = [_CHANNEL.unpack(parts[Mux.SUMMARY_CHANNEL + i]) for i in range(c)]
    info = [_F32_U8_U8.unpack(parts[Mux.SUMMARY_CHANNEL_INFO + i]) for i in range(c)]
    has_speed, has_kp = bool(flags & _SPEED_VALID), bool(flags & _KEYPHASOR)
    if not has_speed and parts[Mux.SUMMARY_SPEED][2:6] != bytes(4):
        raise ValueError("speed field is not 0 without SPEED_VALID")
    if not has_kp and any(r[2] for r in ch):
        raise ValueError("phase without KEYPHASOR")
    bits = np.array([r[3] for r in info], dtype=np.uint8)
    clipped = (bits & 0x4) != 0
    if bool(flags & _CLIPPED) != bool(clipped.any()):
        raise ValueError("CLIPPED flag disagrees with the channels' clipping bits")
    return Summary1X.from_phase_steps(
        seq, ts, [r[3] for r in ch], [r[2] for r in ch] if has_kp else None, speed if has_speed else None,
        flags & ~(_SPEED_VALID | _KEYPHASOR), version=2, boot_id=boot, node=node,
        quantity=bits & 0x3, group_delay_s=[r[2] for r in info], delay_compensated=(bits & 0x8) != 0,
        clipped=clipped, sensor_fault=bits >> 4, window_s=window, revolutions=revolutions,
        quality_pct=[r[4] for r in info],
    )  # fmt: skip
