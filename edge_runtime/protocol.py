"""Everything the runtime knows about the sensor protocol, in one place.

The rest of edge_runtime sees received frames only through this module: the 1X phase
convention, conversion of a node's 1X (acceleration) to displacement, the checks that say a
frame must not be diagnosed (clipped, node in FAULT), and sequence-gap counting. When the
protocol gains versions (boot id, per-channel measured quantity and group delay), this is
the module that changes.

Phase convention (protocol version 1): a channel's complex 1X ``X = A exp(j phi)`` means the
signal ``A cos(theta(t) + phi)``, theta the rotor angle, 0 at each keyphasor edge. A summary's
``phase_rad`` is this ``phi``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from firmware_protocol import AccelBlock, DecodeError, Flag, Health, Status, Summary1X

__all__ = [
    "Received",
    "is_clipped",
    "acceleration",
    "edge_times_s",
    "accel_to_displacement_um",
    "summary_displacement_um",
    "SeqTracker",
    "NodeHealth",
]


@dataclass(frozen=True, eq=False)
class Received:
    """One item off a link: a frame or a decode error, the node it came from, host time."""

    node: int
    item: AccelBlock | Summary1X | Status | DecodeError
    t_rx: float = field(default_factory=time.monotonic)
    """time.monotonic() when it was received, s."""


def is_clipped(frame: AccelBlock | Summary1X) -> bool:
    """True when the node saw a saturated ADC sample in the analysed block."""
    return bool(frame.flags & Flag.CLIPPED)


def acceleration(block: AccelBlock) -> np.ndarray:
    """(samples_per_channel, channels) float64 acceleration, m/s^2."""
    return block.samples.astype(np.float64) * block.scale.astype(np.float64)


def edge_times_s(block: AccelBlock) -> np.ndarray | None:
    """(edges,) keyphasor edge times after the block's first sample, s; None without a keyphasor."""
    if block.keyphasor_ns is None:
        return None
    return block.keyphasor_ns.astype(np.float64) * 1e-9


def accel_to_displacement_um(x_acc: np.ndarray, speed_rad_s: float) -> np.ndarray:
    """Complex 1X acceleration (C,) m/s^2 -> complex 1X displacement (C,) micrometres 0-peak.

    A harmonic x exp(j omega t) has acceleration -omega^2 x exp(j omega t): divide by -omega^2.
    """
    if not speed_rad_s > 0:
        raise ValueError(f"speed_rad_s={speed_rad_s} must be > 0 to convert acceleration to displacement")
    return np.asarray(x_acc, dtype=np.complex128) / (-(speed_rad_s**2)) * 1e6


def summary_displacement_um(s: Summary1X) -> tuple[np.ndarray, bool]:
    """(complex displacement (C,) micrometres 0-peak, has_phase) of a version-1 summary.

    Version-1 summaries carry acceleration amplitude (m/s^2) and, with a keyphasor, phase.
    Without a phase the vector is real (phase 0) and ``has_phase`` is False.
    """
    if s.speed_rad_s is None or not s.speed_rad_s > 0:
        raise ValueError("summary has no positive speed: its 1X cannot be converted to displacement")
    phase = s.phase_rad if s.phase_rad is not None else np.zeros(s.channels)
    x_acc = s.amplitude.astype(np.float64) * np.exp(1j * phase)
    return accel_to_displacement_um(x_acc, float(s.speed_rad_s)), s.phase_rad is not None


class SeqTracker:
    """Counts frames lost between consecutive ``seq`` values of one (node, frame type).

    A gap of g means g - 1 frames never arrived. A repeated or older seq (duplicate, reorder,
    or a node restart) counts as ``out_of_order`` and restarts the count from it. Wraps at 2**32.
    """

    _MOD = 1 << 32
    _MAX_GAP = 1 << 20  # a jump larger than this is a restart, not 1e6 lost frames

    def __init__(self) -> None:
        self._last: dict[tuple[int, type], int] = {}
        self.lost = 0
        self.out_of_order = 0

    def update(self, node: int, frame: AccelBlock | Summary1X | Status) -> int:
        """Record ``frame``; return how many frames of its kind were lost just before it."""
        key = (node, type(frame))
        last = self._last.get(key)
        self._last[key] = frame.seq
        if last is None:
            return 0
        gap = (frame.seq - last) % self._MOD
        if gap == 0 or gap > self._MAX_GAP:
            self.out_of_order += 1
            return 0
        self.lost += gap - 1
        return gap - 1


@dataclass
class NodeHealth:
    """The last health each node reported; a node in FAULT is not diagnosed until it recovers."""

    health: dict[int, Health] = field(default_factory=dict)

    def update(self, node: int, status: Status) -> None:
        self.health[node] = status.health

    def is_fault(self, node: int) -> bool:
        return self.health.get(node) == Health.FAULT
