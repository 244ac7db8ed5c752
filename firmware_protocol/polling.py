"""Polled medium access on a half-duplex RS-485 line (PROTOCOL.md 5.1.1, revision 2.1).

On a 2-wire (half-duplex) multi-drop line a node in *polled* mode transmits only in the turn
a ``Poll`` for its address grants: its oldest pending frames, whole and in order, while the
next one fits both budgets of the poll, then one Status that closes the turn.  Frames it
cannot send wait in a bounded queue; when the queue is full the oldest is dropped and
counted (the Status's ``TX_OVERFLOW`` bit and ``dropped_samples``).  Point-to-point and
4-wire (full-duplex) links keep streaming.

This module is the reference for the node side (``PollTurn``, ``NodeTxQueue``; the C header
has ``fp_poll_turn_*``) and holds the line-time arithmetic (``polled_line_load``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from .device import POLL_MIN_WIRE_BYTES, Poll
from .frames import AccelBlock
from .framing import encode_wire
from .spec import (
    COMMON_HEADER_V2_SIZE,
    CRC_SIZE,
    DEFAULT_CHANNELS,
    DEFAULT_MAX_SPEED_RAD_S,
    DEFAULT_SAMPLE_RATE_HZ,
    DEFAULT_SAMPLES_PER_CHANNEL,
    MAX_KEYPHASOR_EDGES,
    POLL_BODY,
    STATUS_SIZE_V2,
    accel_block_size,
    wire_size_max,
)

__all__ = [
    "POLL_WIRE_BYTES",
    "CLOSE_WIRE_BYTES",
    "REPLY_START_S",
    "TURN_SILENCE_S",
    "GUARD_CHARS",
    "PollTurn",
    "NodeTxQueue",
    "polled_line_load",
]

#: A Poll on the line: 40-byte frame, COBS + 2 delimiters, bytes.
POLL_WIRE_BYTES = wire_size_max(COMMON_HEADER_V2_SIZE + POLL_BODY.size + CRC_SIZE)
#: The closing Status on the line, bytes (= POLL_MIN_WIRE_BYTES).
CLOSE_WIRE_BYTES = wire_size_max(STATUS_SIZE_V2)
assert CLOSE_WIRE_BYTES == POLL_MIN_WIRE_BYTES
#: A polled node starts its reply (driver on, first delimiter) within this time after the
#: poll's trailing delimiter, s.
REPLY_START_S = 0.001
#: The host ends a turn without its closing status after this long with no byte on the line
#: (node absent, poll or status corrupted), s.  Also the longest gap a node may leave between
#: the frames of one turn.
TURN_SILENCE_S = 0.003
#: Character times the host waits after a closing status before it drives the line again
#: (the node releases its driver within one character time).
GUARD_CHARS = 2


@dataclass
class PollTurn:
    """What a node may still send in the turn one Poll granted (mirrors ``fp_poll_turn_t``)."""

    wire_left: int
    """Bytes on the line still free for data frames; the closing status is set aside."""
    frames_left: int
    """Data frames still allowed before the closing status."""

    def __init__(self, poll: Poll) -> None:
        self.wire_left = poll.max_wire_bytes - CLOSE_WIRE_BYTES
        self.frames_left = poll.max_frames

    def take(self, wire_bytes: int) -> bool:
        """Book one frame of ``wire_bytes`` (delimiters included) if it fits; else False."""
        if self.frames_left == 0 or wire_bytes > self.wire_left:
            return False
        self.wire_left -= wire_bytes
        self.frames_left -= 1
        return True

    def blocks_that_fit(self, wire_bytes: int) -> int:
        """How many frames of ``wire_bytes`` each this turn carries (books them)."""
        n = 0
        while self.take(wire_bytes):
            n += 1
        return n


class NodeTxQueue:
    """A node's pending frames in polled mode, at most ``capacity`` of them, oldest first."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1 frame")
        self._q: deque[tuple[bytes, int]] = deque()
        self.capacity = capacity
        self.lost_frames = 0
        """Frames dropped since boot because the queue was full (reported as TX_OVERFLOW)."""
        self.lost_samples = 0
        """Samples per channel of the dropped blocks (added to the Status's dropped_samples)."""

    def __len__(self) -> int:
        return len(self._q)

    def push(self, frame: object) -> None:
        """Queue a frame; when full, drop the oldest (the diagnosis wants the newest data)."""
        if len(self._q) == self.capacity:
            _, samples = self._q.popleft()
            self.lost_frames += 1
            self.lost_samples += samples
        samples = frame.samples_per_channel if isinstance(frame, AccelBlock) else 0
        self._q.append((encode_wire(frame), samples))  # type: ignore[arg-type]

    def take_turn(self, poll: Poll) -> list[bytes]:
        """The wire frames this turn sends, oldest first; the caller appends its closing Status.

        A frame larger than a whole turn's budget can never be sent: it is dropped and counted
        rather than blocking the queue for ever."""
        turn, out = PollTurn(poll), []
        while self._q:
            wire, samples = self._q[0]
            if turn.take(len(wire)):
                out.append(wire)
                self._q.popleft()
            elif not out and len(wire) > poll.max_wire_bytes - CLOSE_WIRE_BYTES:
                self._q.popleft()
                self.lost_frames += 1
                self.lost_samples += samples
            else:
                break
        return out


def polled_line_load(
    nodes: int,
    baud: float = 921_600.0,
    channels: int = DEFAULT_CHANNELS,
    samples_per_channel: int = DEFAULT_SAMPLES_PER_CHANNEL,
    sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ,
    polls_per_s: float = 2.0,
    max_speed_rad_s: float = DEFAULT_MAX_SPEED_RAD_S,
    bits_per_byte: int = 10,
) -> float:
    """Fraction of a polled half-duplex line's time that ``nodes`` streaming nodes use, worst case.

    Each node streams worst-case blocks (every keyphasor edge the block can hold at
    ``max_speed_rad_s``) and is polled ``polls_per_s`` times a second; every turn costs the
    poll, the closing status, the longest reply start ``REPLY_START_S`` and the guard.  A
    value <= 1 fits; the host must also poll each node at least as often as it makes blocks.
    """
    blocks_per_s = sample_rate_hz / samples_per_channel
    if polls_per_s < blocks_per_s:
        raise ValueError(f"polls_per_s {polls_per_s} < blocks_per_s {blocks_per_s}: the queues would grow")
    char_s = bits_per_byte / baud
    edges = min(
        MAX_KEYPHASOR_EDGES, math.floor(samples_per_channel / sample_rate_hz * max_speed_rad_s / (2 * math.pi)) + 1
    )
    block_wire = wire_size_max(accel_block_size(channels, samples_per_channel, edges))
    turn_s = (POLL_WIRE_BYTES + CLOSE_WIRE_BYTES + GUARD_CHARS) * char_s + REPLY_START_S
    per_node_s = blocks_per_s * block_wire * char_s + polls_per_s * turn_s
    return nodes * per_node_s
