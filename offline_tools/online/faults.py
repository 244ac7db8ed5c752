"""Fault injection on the frames a simulated node sends: pure over its inputs, every fault counted.

Single-frame faults (each frame gets at most one; chosen by a schedule of frame indices first,
else by one uniform draw against the rates in ``FRAME_FAULTS`` order):

- ``drop``: the frame is not sent (the receiver sees a gap in ``seq``);
- ``bitflip``: one bit flipped anywhere in the frame except its length field (bytes 4-7), before
  COBS, so the receiver's CRC-32 check is what catches it (CRC-32 detects every single-bit error;
  a flip in the length field would read as a truncation, which ``truncate`` covers);
- ``truncate``: the frame cut to a random length of 1 .. n-1 bytes before COBS (``truncated``);
- ``duplicate``: sent twice in a row;
- ``reorder``: held back and sent right after the next frame of the same type (whose own fault
  draw is skipped, so it is sent).

Link faults (stall, port closed and reopened) and node health are windows of scenario time the
sending loop checks (``FaultInjector.link_state``, ``health_at``). Frames the node produces while
the link is stalled or closed are lost at the node (its transmit buffer overflows) and counted.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from .scenario import FRAME_FAULTS, FaultConfig

__all__ = ["FaultInjector", "flip_bit", "truncate", "LENGTH_FIELD"]

LENGTH_FIELD = range(4, 8)
"""Byte offsets of the frame's length field, which bit flips avoid."""


def flip_bit(frame: bytes, rng: np.random.Generator) -> bytes:
    """``frame`` with one random bit flipped outside the length field."""
    positions = [i for i in range(len(frame)) if i not in LENGTH_FIELD]
    pos = int(positions[int(rng.integers(len(positions)))])
    out = bytearray(frame)
    out[pos] ^= 1 << int(rng.integers(8))
    return bytes(out)


def truncate(frame: bytes, rng: np.random.Generator) -> bytes:
    """The first 1 .. len(frame)-1 bytes of ``frame``."""
    return frame[: int(rng.integers(1, len(frame)))]


class FaultInjector:
    """Decides and applies each frame's fault; ``counts[fault][frame_type]`` says what was done."""

    def __init__(self, cfg: FaultConfig, rng: np.random.Generator) -> None:
        self.cfg, self.rng = cfg, rng
        self.counts: dict[str, Counter] = {k: Counter() for k in (*FRAME_FAULTS, "stall_lost", "reopen_lost")}
        self._held: dict[str, Any] = {}  # frame type -> the frame held back by a reorder
        self._scheduled = {i: kind for kind in reversed(FRAME_FAULTS) if kind in cfg.frame
                           for i in cfg.frame[kind].frames}
        rates = [cfg.frame[k].rate if k in cfg.frame else 0.0 for k in FRAME_FAULTS]
        self._edges = np.cumsum(rates)

    def choose(self, index: int) -> str | None:
        """The fault of frame ``index`` (None: sent as is). Draws one uniform number per frame, always."""
        u = self.rng.random()
        if index in self._scheduled:
            return self._scheduled[index]
        k = int(np.searchsorted(self._edges, u, side="right"))
        return FRAME_FAULTS[k] if k < len(FRAME_FAULTS) else None

    def apply(self, index: int, frame_type: str, item: Any) -> tuple[list[Any], str | None]:
        """(items to send now, in order; the fault applied). ``item`` is the frame's bytes (serial) or object (CAN)."""
        fault = self.choose(index)
        if frame_type in self._held:  # this frame releases a held one: it goes first, untouched
            return [item, self._held.pop(frame_type)], None
        if fault is None:
            return [item], None
        self.counts[fault][frame_type] += 1
        if fault == "drop":
            return [], fault
        if fault == "bitflip":
            return [flip_bit(self._bytes(item, fault), self.rng)], fault
        if fault == "truncate":
            return [truncate(self._bytes(item, fault), self.rng)], fault
        if fault == "duplicate":
            return [item, item], fault
        self._held[frame_type] = item  # reorder
        return [], fault

    @staticmethod
    def _bytes(item: Any, fault: str) -> bytes:
        if not isinstance(item, bytes | bytearray):
            raise ValueError(f"fault {fault!r} needs the frame's bytes (a serial link), not {type(item).__name__}")
        return bytes(item)

    def flush(self) -> list[Any]:
        """Frames still held back by a reorder (sent at the end of the run)."""
        held, self._held = list(self._held.values()), {}
        return held

    def link_state(self, t: float) -> str:
        """'up', 'stalled' or 'closed' at scenario time t (s)."""
        for w in self.cfg.reopen:
            if w.at_s <= t < w.at_s + w.duration_s:
                return "closed"
        for w in self.cfg.stall:
            if w.at_s <= t < w.at_s + w.duration_s:
                return "stalled"
        return "up"

    def lost_in_link(self, state: str, frame_type: str) -> None:
        """Count a frame lost at the node because the link was stalled or closed."""
        self.counts["stall_lost" if state == "stalled" else "reopen_lost"][frame_type] += 1

    def health_at(self, t: float) -> tuple[str, int]:
        """(health name, error bits) the node reports at time t (s); the last window that covers t wins."""
        out = ("OK", 0)
        for w in self.cfg.health:
            if w.at_s <= t < w.at_s + w.duration_s:
                out = (w.health, w.error_bits)
        return out

    def health_changes(self) -> list[float]:
        """Times at which the reported health changes (a status frame is sent at each)."""
        return sorted({x for w in self.cfg.health for x in (w.at_s, w.at_s + w.duration_s)})

    def summary(self) -> dict[str, dict[str, int]]:
        """{fault: {frame type: count}} of the faults that happened."""
        return {k: dict(v) for k, v in self.counts.items() if v}
