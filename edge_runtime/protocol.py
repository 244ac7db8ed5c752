"""Everything the runtime knows about the sensor protocol (versions 1 and 2), in one place.

The rest of edge_runtime sees received frames only through this module: the 1X phase
convention, conversion of a channel's 1X (acceleration, velocity or displacement) to
displacement with its group delay removed, the per-channel clipping and fault checks, node
health, and sequence counting across node reboots. The protocol's own receiver helpers
(``firmware_protocol.receiver``) do the conversions; this module applies them.

Phasor convention inside edge_runtime: a complex 1X ``D = A exp(-j phi)`` means the signal
``A cos(theta - phi)``, theta the rotor angle (0 at each keyphasor edge), phi the protocol's
canonical **lag** (PROTOCOL.md 3.5), so ``x = Re(D exp(j theta))``. Speeds are magnitudes (the
direction of rotation is not used by the filter).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from firmware_protocol import (
    AccelBlock,
    DecodeError,
    DeviceInfo,
    Health,
    Quantity,
    Status,
    Summary1X,
    summary_displacement,
)

__all__ = [
    "Received",
    "channel_values",
    "edge_times_s",
    "block_one_x_to_displacement_um",
    "summary_displacement_um",
    "clipped_channels",
    "faulty_channels",
    "SeqTracker",
    "NodeHealth",
]


@dataclass(frozen=True, eq=False)
class Received:
    """One item off a link: a frame or a decode error, the node it came from, host time."""

    node: int
    item: AccelBlock | Summary1X | Status | DeviceInfo | DecodeError
    t_rx: float = field(default_factory=time.monotonic)
    """time.monotonic() when it was received, s."""


def channel_values(block: AccelBlock) -> np.ndarray:
    """(samples_per_channel, channels) float64 in each channel's SI unit (m/s^2, m/s or m)."""
    return block.samples.astype(np.float64) * block.scale.astype(np.float64)


def edge_times_s(block: AccelBlock) -> np.ndarray | None:
    """(edges,) keyphasor edge times after the block's first sample, s; None without a keyphasor."""
    if block.keyphasor_ns is None:
        return None
    return block.keyphasor_ns.astype(np.float64) * 1e-9


def _phasor_um(amp_m: np.ndarray, lag: np.ndarray | None) -> np.ndarray:
    return amp_m * 1e6 * (1.0 if lag is None else np.exp(-1j * lag))


_POWER = np.zeros(max(Quantity) + 1, dtype=np.int64)
_POWER[Quantity.ACCELERATION], _POWER[Quantity.VELOCITY] = 2, 1
"""Per quantity code, the power k of (j Omega)^k that turns its 1X into displacement."""


def block_one_x_to_displacement_um(block: AccelBlock, x: np.ndarray, speed_rad_s: float,
                                   referenced: bool) -> np.ndarray:
    """Complex 1X displacement (C,) micrometres 0-peak from a block's complex 1X ``x`` (C,).

    ``x`` is in each channel's SI unit, with ``Re(x exp(j theta))`` the channel's 1X; when
    ``referenced`` its angle is relative to the keyphasor, the channels' group delays are
    removed and the result carries the canonical lag; otherwise only the amplitude is meaningful
    (phase 0). ValueError when the speed is not finite and > 0.

    This is ``firmware_protocol.receiver``'s conversion (``canonical_phase_lag`` then
    ``one_x_to_displacement``, PROTOCOL.md 3.5) in its complex form, per frame on the hot path,

        D = x exp(j Omega tau) / (j Omega)^k,     k = 2 acceleration, 1 velocity, 0 displacement,

    without their argument checks: a decoded block's quantity codes and group delays were
    checked when it was built (``AccelBlock``); equal to the receiver's to rounding (tested).
    """
    omega = abs(float(speed_rad_s))
    if not (omega > 0 and math.isfinite(omega)):
        raise ValueError(f"speed_rad_s={speed_rad_s!r}: converting to displacement needs a speed > 0")
    power = _POWER[block.quantity]
    scale = 1e6 / omega**power
    if not referenced:
        return (np.abs(x) * scale).astype(np.complex128)
    tau = block.group_delay_s.astype(np.float64)
    return x * scale * np.exp(1j * (omega * tau - power * (math.pi / 2)))


def summary_displacement_um(s: Summary1X) -> tuple[np.ndarray, bool]:
    """(complex displacement (C,) micrometres 0-peak, has_phase) of a summary (delay removed).

    Without a keyphasor the vector is real (phase 0) and ``has_phase`` is False. ValueError
    when the summary has no speed.
    """
    amp_m, lag = summary_displacement(s)
    return _phasor_um(amp_m, lag), lag is not None


def clipped_channels(frame: AccelBlock | Summary1X) -> np.ndarray:
    """(channels,) bool: the channel saturated (a version-1 CLIPPED flag marks every channel)."""
    return np.asarray(frame.clipped, dtype=bool)


def faulty_channels(frame: AccelBlock | Summary1X) -> np.ndarray:
    """(channels,) bool: the node reports a sensor fault on the channel (version 2)."""
    return np.asarray(frame.sensor_fault) != 0


class SeqTracker:
    """Counts frames lost between consecutive ``seq`` values of one (node, frame type).

    A gap of g means g - 1 frames never arrived. A new non-zero ``boot_id`` (version 2) is a node
    restart: its seq starts afresh, counted in ``reboots``, not as a loss. The same seq again is
    a ``duplicate``; an older one (reorder, or a version-1 node's restart) counts as
    ``out_of_order`` and restarts the count from it. Wraps at 2**32.
    """

    _MOD = 1 << 32
    _MAX_GAP = 1 << 20  # a jump larger than this is a restart, not 1e6 lost frames

    def __init__(self) -> None:
        self._last: dict[tuple[int, type], tuple[int, int]] = {}
        self.lost = 0
        self.out_of_order = 0
        self.duplicates = 0
        self.reboots = 0

    def update(self, node: int, frame) -> str:
        """Record ``frame``; return 'next', 'gap' (frames were lost before it, counted), 'first',
        'reboot', 'duplicate' (the same seq again) or 'out_of_order' (older, or a jump too large)."""
        key = (node, type(frame))
        boot = getattr(frame, "boot_id", 0)
        last = self._last.get(key)
        self._last[key] = (boot, frame.seq)
        if last is None:
            return "first"
        last_boot, last_seq = last
        if boot and last_boot and boot != last_boot:
            self.reboots += 1
            return "reboot"
        gap = (frame.seq - last_seq) % self._MOD
        if gap == 0:
            self.duplicates += 1
            return "duplicate"
        if gap > self._MAX_GAP:
            self.out_of_order += 1
            return "out_of_order"
        self.lost += gap - 1
        return "next" if gap == 1 else "gap"


@dataclass
class NodeHealth:
    """The last health each node reported; a node in FAULT is not diagnosed until it recovers."""

    health: dict[int, Health] = field(default_factory=dict)

    def update(self, node: int, status: Status) -> None:
        self.health[node] = status.health

    def is_fault(self, node: int) -> bool:
        return self.health.get(node) == Health.FAULT
