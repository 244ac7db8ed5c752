"""Classic CAN: summary/status frames as trains of 8-byte messages, and their reassembly.

Version 2 (PROTOCOL.md 5.3): one multiplexed 11-bit ID per node, base + node (base 0x680,
nodes 0..31, out of CANopen's predefined set).  Version 1 (9.4): IDs 0x100..0x32F, nodes
0..15, still assembled so that deployed nodes keep working.  On CAN FD every frame, blocks
included, travels whole over ISO-TP (``isotp_link``).  No bus I/O here: callers pass
messages (python-can ``Message`` objects or (id, data) pairs) in and get frames out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ._can_v1 import V1_MAX_NODE_ID, CanIdV1, build_v1, classify_v1, complete_v1, part_v1, to_can_v1
from ._can_v2 import (
    DEFAULT_BASE,
    ISOTP_HOST_TX_OFFSET,
    ISOTP_NODE_TX_OFFSET,
    MAX_NODE_ID,
    Mux,
    build_v2,
    check_base,
    complete_v2,
    part_v2,
    to_can_v2,
)
from .errors import DecodeError, ErrorKind, MalformedFrame, TruncatedFrame
from .frames import Frame, Status, Summary1X

__all__ = [
    "DEFAULT_BASE",
    "MAX_NODE_ID",
    "V1_MAX_NODE_ID",
    "CanIdV1",
    "Mux",
    "CanMessage",
    "NodeFrame",
    "train_id",
    "isotp_ids",
    "frame_to_can",
    "ClassicCanAssembler",
]


@dataclass(frozen=True)
class CanMessage:
    """One classic-CAN message: 11-bit ID and payload (DLC = len(data))."""

    arbitration_id: int
    data: bytes


@dataclass(frozen=True, eq=False)
class NodeFrame:
    """A frame reassembled from the bus, with the node that sent it."""

    node_id: int
    frame: Frame


def train_id(node_id: int, base: int = DEFAULT_BASE) -> int:
    """11-bit ID of node ``node_id``'s version-2 summary/status trains."""
    if not 0 <= node_id <= MAX_NODE_ID:
        raise ValueError(f"node_id={node_id} outside 0..{MAX_NODE_ID}")
    return check_base(base) + node_id


def isotp_ids(node_id: int, base: int = DEFAULT_BASE) -> tuple[int, int]:
    """(node -> host, host -> node) 11-bit ISO-TP IDs of a version-2 node."""
    arb = train_id(node_id, base)
    return arb + ISOTP_NODE_TX_OFFSET, arb + ISOTP_HOST_TX_OFFSET


def frame_to_can(frame: Frame, node_id: int | None = None, *, base: int = DEFAULT_BASE) -> list[CanMessage]:
    """Classic-CAN messages for a summary or status, in sending order, in ``frame.version``'s mapping.

    ``node_id`` defaults to ``frame.node`` (version 2; they must agree).  Blocks need CAN FD + ISO-TP.
    """
    if not isinstance(frame, Summary1X | Status):
        raise ValueError(f"{type(frame).__name__} cannot travel on classic CAN; send it over ISO-TP")
    if frame.version == 1:
        if node_id is None:
            raise ValueError("a version-1 frame has no node address: pass node_id")
        pairs = to_can_v1(frame, node_id)
    else:
        pairs = to_can_v2(frame, frame.node if node_id is None else node_id, base)
    return [CanMessage(a, d) for a, d in pairs]


@dataclass
class _Pending:
    seq8: int
    parts: dict[Any, bytes] = field(default_factory=dict)
    channels: int | None = None


class ClassicCanAssembler:
    """Rebuilds summary/status frames from classic-CAN messages of any number of nodes.

    ``feed(message)`` takes a python-can ``Message`` (or ``feed(arbitration_id, data)``),
    never raises, and returns completed ``NodeFrame``s and typed errors.  An exact repeat of
    a message (CAN's double reception) is ignored and counted in ``duplicates``; a train cut
    short by a different HEAD is a ``TruncatedFrame``, messages that contradict their train
    a ``MalformedFrame``.  Unknown IDs are counted in ``ignored``; 29-bit, remote, error and
    CAN FD frames in ``refused`` (by reason).  ``legacy_v1`` also assembles version-1 trains
    (their IDs are CANopen's: turn it off on buses shared with CANopen devices).
    """

    def __init__(self, *, base: int = DEFAULT_BASE, legacy_v1: bool = True) -> None:
        self.base = check_base(base)
        self.legacy_v1 = legacy_v1
        self._pending: dict[tuple[int, int, str], _Pending] = {}
        self._done: dict[tuple[int, int, str], _Pending] = {}  # the last completed train, to spot repeats
        self.ignored = 0
        self.frames = 0
        self.duplicates = 0
        self.refused: dict[str, int] = {"extended_id": 0, "remote": 0, "error_frame": 0, "can_fd": 0}
        self.errors: dict[ErrorKind, int] = dict.fromkeys(ErrorKind, 0)

    def _fail(self, err: DecodeError) -> list[NodeFrame | DecodeError]:
        self.errors[err.kind] += 1
        return [err]

    def _classify(self, arb_id: int) -> tuple[int, int, str | None] | None:
        """(version, node, v1 role or None) of a train message ID; None for other traffic."""
        if self.base <= arb_id <= self.base + MAX_NODE_ID:
            return 2, arb_id - self.base, None
        if self.legacy_v1 and (v1 := classify_v1(arb_id)) is not None:
            return 1, v1[0], f"{v1[1]}:{v1[2]}"
        return None

    def feed(self, message: Any, data: bytes | bytearray | None = None) -> list[NodeFrame | DecodeError]:
        """Consume one message: a python-can ``Message``, or an arbitration ID and its ``data``."""
        if data is None:
            for attr, reason in (
                ("is_error_frame", "error_frame"),
                ("is_extended_id", "extended_id"),
                ("is_remote_frame", "remote"),
                ("is_fd", "can_fd"),
            ):
                if getattr(message, attr, False):
                    self.refused[reason] += 1  # never part of a classic-CAN train, whatever its ID
                    return []
            try:
                arb_id, data = int(message.arbitration_id), bytes(message.data)
            except (AttributeError, TypeError, ValueError):
                self.refused["error_frame"] += 1
                return []
        else:
            arb_id, data = int(message), bytes(data)
        where = self._classify(arb_id)
        if where is None:
            self.ignored += 1
            return []
        version, node, role = where
        if len(data) != 8:
            return self._fail(MalformedFrame(f"0x{arb_id:03x}: DLC {len(data)}, expected 8", size=len(data)))
        try:
            if version == 2:
                train, key, seq8, is_head, channels = part_v2(data)
            else:
                train, v1role = role.split(":")  # type: ignore[union-attr]
                key, seq8, channels = part_v1(v1role, train, data)
                is_head = v1role == "head"
        except ValueError as err:
            return self._fail(MalformedFrame(f"node {node}: {err}", size=8))
        return self._add((version, node, train), key, seq8, is_head, channels, data)

    def _add(
        self, tkey: tuple[int, int, str], key: Any, seq8: int, is_head: bool, channels: int | None, data: bytes
    ) -> list[NodeFrame | DecodeError]:
        version, node, train = tkey
        pending = self._pending.get(tkey)
        done = self._done.get(tkey)
        for held in (pending, done):  # double reception of a message already taken
            if held is not None and held.parts.get(key) == data:
                self.duplicates += 1
                return []
        out: list[NodeFrame | DecodeError] = []
        if is_head:
            if pending is not None:
                out += self._fail(TruncatedFrame(f"node {node}: {train} train cut short by a new HEAD"))
            pending = self._pending[tkey] = _Pending(seq8)
        elif pending is None or pending.seq8 != seq8:
            self._pending.pop(tkey, None)
            return self._fail(TruncatedFrame(f"node {node}: {train} message without its HEAD"))
        elif key in pending.parts:
            del self._pending[tkey]
            return self._fail(MalformedFrame(f"node {node}: two different {train} messages for part {key}"))
        if channels is not None:
            if pending.channels not in (None, channels):
                del self._pending[tkey]
                return self._fail(MalformedFrame(f"node {node}: channel count changed within a train"))
            pending.channels = channels
        pending.parts[key] = data
        complete = complete_v2 if version == 2 else complete_v1
        if not complete(train, pending.parts, pending.channels):
            return out
        del self._pending[tkey]
        self._done[tkey] = pending
        try:
            if version == 2:
                frame = build_v2(train, pending.parts, pending.channels, node)
            else:
                frame = build_v1(train, pending.parts, pending.channels)
        except ValueError as err:
            return out + self._fail(MalformedFrame(f"node {node}: {err}"))
        self.frames += 1
        return out + [NodeFrame(node, frame)]
