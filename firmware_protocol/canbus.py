"""CAN mapping: arbitration-ID map, and 1X-summary/status frames as classic-CAN messages.

On classic CAN (8-byte payloads) a sensor sends no raw blocks; each summary/status frame
becomes a short train of 8-byte messages (layouts in PROTOCOL.md, section "CAN"):

    summary: HEAD (seq u32, speed f32), TIME (seq8, flags u8, timestamp u48),
             one CHANNEL per channel (seq8, channels<<4 | index, phase u16, amplitude f32)
    status:  HEAD (seq u32, dropped u32), TIME (as above),
             INFO (seq8, health u8, error_bits u16, fw major u8, minor u8, patch u16)

The mapping is lossless for timestamps below 2**48 us (8.9 years of sensor uptime) and
flags below 0x100.  CAN's own CRC protects each message, so no CRC-32 is added.  On CAN FD
every frame, blocks included, travels whole (with its CRC-32) over ISO-TP: isotp_link.py.
No bus I/O here: callers pass (arbitration_id, data) pairs in and out.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass, field

from .errors import DecodeError, ErrorKind, MalformedFrame, TruncatedFrame
from .frames import Frame, Status, Summary1X
from .spec import Flag

__all__ = [
    "MAX_NODE_ID",
    "CanId",
    "CanMessage",
    "NodeFrame",
    "arbitration_id",
    "split_arbitration_id",
    "summary_to_can",
    "status_to_can",
    "frame_to_can",
    "ClassicCanAssembler",
]

MAX_NODE_ID = 15  # the low 4 bits of every arbitration ID


class CanId(enum.IntEnum):
    """Base 11-bit arbitration IDs; add the node ID (0..15).  Lower ID wins arbitration."""

    SUMMARY_HEAD = 0x100
    SUMMARY_TIME = 0x110
    SUMMARY_CHANNEL = 0x120
    STATUS_HEAD = 0x300
    STATUS_TIME = 0x310
    STATUS_INFO = 0x320
    ISOTP_SENSOR_TX = 0x400  # CAN FD, ISO-TP: sensor -> host, every frame type
    ISOTP_HOST_TX = 0x440  # CAN FD, ISO-TP: host -> sensor (flow control only)


_BY_BASE = {int(k): k for k in CanId}
_HEAD = struct.Struct("<If")  # summary: seq, speed
_STATUS_HEAD = struct.Struct("<II")  # status: seq, dropped_samples
_TIME = struct.Struct("<BBHI")  # seq8, flags, timestamp low 16 bits, timestamp bits 16..47
_CHANNEL = struct.Struct("<BBHf")  # seq8, channels<<4 | index, phase steps, amplitude
_INFO = struct.Struct("<BBHBBH")  # seq8, health, error_bits, fw major, minor, patch
_TS_LIMIT = 1 << 48
_SPEED_VALID = int(Flag.SPEED_VALID)
_KEYPHASOR = int(Flag.KEYPHASOR)


@dataclass(frozen=True)
class CanMessage:
    """One CAN message: 11-bit ID and payload (DLC = len(data))."""

    arbitration_id: int
    data: bytes


@dataclass(frozen=True, eq=False)
class NodeFrame:
    """A frame reassembled from the bus, with the node that sent it."""

    node_id: int
    frame: Frame


def arbitration_id(kind: CanId, node_id: int) -> int:
    """11-bit ID of message ``kind`` from/to sensor ``node_id``."""
    if not 0 <= node_id <= MAX_NODE_ID:
        raise ValueError(f"node_id={node_id} outside 0..{MAX_NODE_ID}")
    return int(kind) + node_id


def split_arbitration_id(arb_id: int) -> tuple[CanId, int] | None:
    """(kind, node_id) for an ID of this protocol, None for other traffic on the bus."""
    kind = _BY_BASE.get(arb_id & ~MAX_NODE_ID)
    return None if kind is None else (kind, arb_id & MAX_NODE_ID)


def _time_message(kind: CanId, node_id: int, seq: int, flags: int, ts: int) -> CanMessage:
    if flags > 0xFF:
        raise ValueError(f"flags=0x{flags:04x}: classic CAN carries only the low 8 flag bits")
    if ts >= _TS_LIMIT:
        raise ValueError(f"timestamp_us={ts} >= 2**48 cannot be sent on classic CAN")
    data = _TIME.pack(seq & 0xFF, flags, ts & 0xFFFF, ts >> 16)
    return CanMessage(arbitration_id(kind, node_id), data)


def summary_to_can(s: Summary1X, node_id: int) -> list[CanMessage]:
    """The 2 + channels messages, in sending order, that carry ``s`` on classic CAN."""
    flags = s.flags | (_SPEED_VALID if s.speed_rad_s is not None else 0)
    flags |= _KEYPHASOR if s.phase_steps is not None else 0
    seq8 = s.seq & 0xFF
    speed = 0.0 if s.speed_rad_s is None else s.speed_rad_s
    msgs = [
        CanMessage(arbitration_id(CanId.SUMMARY_HEAD, node_id), _HEAD.pack(s.seq, speed)),
        _time_message(CanId.SUMMARY_TIME, node_id, s.seq, flags, s.timestamp_us),
    ]
    steps = s.phase_steps
    for i in range(s.channels):
        phase = 0 if steps is None else int(steps[i])
        data = _CHANNEL.pack(seq8, (s.channels << 4) | i, phase, float(s.amplitude[i]))
        msgs.append(CanMessage(arbitration_id(CanId.SUMMARY_CHANNEL, node_id), data))
    return msgs


def status_to_can(s: Status, node_id: int) -> list[CanMessage]:
    """The 3 messages, in sending order, that carry ``s`` on classic CAN."""
    major, minor, patch = s.firmware_version
    return [
        CanMessage(arbitration_id(CanId.STATUS_HEAD, node_id), _STATUS_HEAD.pack(s.seq, s.dropped_samples)),
        _time_message(CanId.STATUS_TIME, node_id, s.seq, s.flags, s.timestamp_us),
        CanMessage(
            arbitration_id(CanId.STATUS_INFO, node_id),
            _INFO.pack(s.seq & 0xFF, s.health, s.error_bits, major, minor, patch),
        ),
    ]


def frame_to_can(frame: Frame, node_id: int) -> list[CanMessage]:
    """Classic-CAN messages for a summary or status frame (blocks need CAN FD + ISO-TP)."""
    if isinstance(frame, Summary1X):
        return summary_to_can(frame, node_id)
    if isinstance(frame, Status):
        return status_to_can(frame, node_id)
    raise ValueError(f"{type(frame).__name__} cannot travel on classic CAN; send blocks over ISO-TP on CAN FD")


@dataclass
class _Pending:
    seq: int
    head: bytes
    time: bytes | None = None
    parts: dict[int, bytes] = field(default_factory=dict)  # channel index -> CHANNEL / 0 -> INFO
    channels: int | None = None


_SUMMARY, _STATUS = "summary", "status"
_ROLE = {
    CanId.SUMMARY_HEAD: (_SUMMARY, "head"),
    CanId.SUMMARY_TIME: (_SUMMARY, "time"),
    CanId.SUMMARY_CHANNEL: (_SUMMARY, "part"),
    CanId.STATUS_HEAD: (_STATUS, "head"),
    CanId.STATUS_TIME: (_STATUS, "time"),
    CanId.STATUS_INFO: (_STATUS, "part"),
}


class ClassicCanAssembler:
    """Rebuilds summary/status frames from classic-CAN messages of any number of nodes.

    ``feed`` never raises; it returns completed ``NodeFrame``s and typed errors.  A train
    interrupted by the next HEAD is reported as ``TruncatedFrame``; messages that disagree
    with their HEAD as ``MalformedFrame``.  Other IDs are counted in ``ignored``.
    """

    def __init__(self) -> None:
        self._pending: dict[tuple[int, str], _Pending] = {}
        self.ignored = 0
        self.frames = 0
        self.errors: dict[ErrorKind, int] = dict.fromkeys(ErrorKind, 0)

    def _fail(self, err: DecodeError) -> list[NodeFrame | DecodeError]:
        self.errors[err.kind] += 1
        return [err]

    def feed(self, arb_id: int, data: bytes | bytearray) -> list[NodeFrame | DecodeError]:
        split = split_arbitration_id(arb_id)
        role = None if split is None else _ROLE.get(split[0])
        if split is None or role is None:
            self.ignored += 1
            return []
        node, (kind, part) = split[1], role
        key = (node, kind)
        data = bytes(data)
        if len(data) != 8:
            self._pending.pop(key, None)
            return self._fail(MalformedFrame(f"0x{arb_id:03x}: DLC {len(data)}, expected 8", size=len(data)))
        out: list[NodeFrame | DecodeError] = []
        if part == "head":
            if key in self._pending:
                out += self._fail(TruncatedFrame(f"node {node}: {kind} train cut short by a new HEAD"))
            self._pending[key] = _Pending(seq=struct.unpack_from("<I", data)[0], head=data)
            return out
        pending = self._pending.get(key)
        if pending is None or data[0] != pending.seq & 0xFF:
            self._pending.pop(key, None)
            return self._fail(TruncatedFrame(f"node {node}: {kind} message 0x{arb_id:03x} without its HEAD"))
        if part == "time":
            if pending.time is not None:
                self._pending.pop(key)
                return self._fail(MalformedFrame(f"node {node}: duplicate {kind} TIME"))
            pending.time = data
        else:
            index = 0
            if kind == _SUMMARY:
                channels, index = data[1] >> 4, data[1] & 0x0F
                if pending.channels not in (None, channels) or not 1 <= channels <= 8 or index >= channels:
                    self._pending.pop(key)
                    return self._fail(MalformedFrame(f"node {node}: bad channel byte 0x{data[1]:02x}"))
                pending.channels = channels
            if index in pending.parts:
                self._pending.pop(key)
                return self._fail(MalformedFrame(f"node {node}: duplicate {kind} part {index}"))
            pending.parts[index] = data
        needed = 1 if kind == _STATUS else pending.channels
        if pending.time is not None and needed is not None and len(pending.parts) == needed:
            del self._pending[key]
            try:
                frame = self._build(kind, pending.head, pending.time, pending.parts)
            except ValueError as err:
                return self._fail(MalformedFrame(f"node {node}: {err}"))
            self.frames += 1
            return [NodeFrame(node, frame)]
        return out

    @staticmethod
    def _build(kind: str, head: bytes, time: bytes, parts: dict[int, bytes]) -> Frame:
        """The frame of a complete train; ValueError when its fields are inconsistent."""
        _, flags, ts_lo, ts_hi = _TIME.unpack(time)
        ts = ts_hi << 16 | ts_lo
        if kind == _STATUS:
            seq, dropped = _STATUS_HEAD.unpack(head)
            _, health, err_bits, major, minor, patch = _INFO.unpack(parts[0])
            return Status(seq, ts, health, err_bits, dropped, (major, minor, patch), flags, version=1)
        seq, speed = _HEAD.unpack(head)
        recs = [_CHANNEL.unpack(parts[i]) for i in range(len(parts))]
        has_speed, has_kp = bool(flags & _SPEED_VALID), bool(flags & _KEYPHASOR)
        if not has_speed and head[4:8] != bytes(4):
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
