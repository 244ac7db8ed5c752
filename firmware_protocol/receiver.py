"""Receiver-side meaning of the numbers: phase convention, group delay, displacement.

Pure functions over frame fields (PROTOCOL.md 3.5).  The canonical phase is the **lag** of
the 1X positive peak behind the keyphasor edge, phi in [0, 2 pi):

    x(t) = A cos(Omega (t - t_k) - phi)            (t_k: keyphasor edge, Omega: speed, rad/s)

A channel whose samples lag the physical signal by its group delay tau (ADC and anti-alias
filter) shows y(t) = x(t - tau), i.e. the lag phi + Omega tau; the true lag is

    phi = phi_measured - Omega tau                 (mod 2 pi)

A frame with PHASE_LEAD sends the lead, -phi.  A 1X phasor converts to displacement with
d = v / (j Omega) = a / (j Omega)^2: amplitude d = v / Omega = a / Omega^2, and lag
phi_d = phi_v + pi/2 = phi_a + pi.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .frames import AccelBlock, Summary1X
from .spec import Flag, Quantity

__all__ = [
    "canonical_phase_lag",
    "summary_phase_lag",
    "signed_speed_rad_s",
    "one_x_to_displacement",
    "summary_displacement",
    "block_displacement",
    "SeqStep",
    "seq_step",
]

_TWO_PI = 2.0 * math.pi


def canonical_phase_lag(
    phase_rad: Any,
    speed_rad_s: float | None,
    group_delay_s: Any = 0.0,
    *,
    phase_lead: bool = False,
) -> np.ndarray:
    """Delay-compensated 1X phase lag, radians in [0, 2 pi), shape of ``phase_rad``.

    phase_rad : (channels,) float, radians, as sent (lag, or lead with ``phase_lead``).
    speed_rad_s : rotor speed Omega, rad/s (its magnitude is used); may be None only when
        every delay is 0.
    group_delay_s : (channels,) or scalar, seconds tau still contained in the phase.
    """
    phase = np.asarray(phase_rad, dtype=np.float64)
    tau = np.broadcast_to(np.asarray(group_delay_s, dtype=np.float64), phase.shape)
    if not np.all(np.isfinite(phase)) or not np.all(np.isfinite(tau)) or np.any(tau < 0):
        raise ValueError("phase_rad must be finite and group_delay_s finite and >= 0")
    lag = -phase if phase_lead else phase
    if np.any(tau):
        if speed_rad_s is None or not math.isfinite(speed_rad_s):
            raise ValueError("removing a group delay needs the rotor speed (rad/s)")
        lag = lag - abs(float(speed_rad_s)) * tau
    return np.mod(lag, _TWO_PI)


def summary_phase_lag(s: Summary1X) -> np.ndarray | None:
    """(channels,) canonical delay-compensated lag of a summary, radians; None without keyphasor.

    Version 1 stated no convention and no delay: its phases are taken as lags, uncompensated.
    """
    if s.phase_rad is None:
        return None
    lead = s.version >= 2 and bool(s.flags & Flag.PHASE_LEAD)
    return canonical_phase_lag(s.phase_rad, s.speed_rad_s, s.group_delay_s, phase_lead=lead)


def signed_speed_rad_s(frame: AccelBlock | Summary1X) -> float | None:
    """Speed in the machine's reference direction, rad/s: negative with REVERSE_ROTATION (v2)."""
    if frame.speed_rad_s is None:
        return None
    if frame.version >= 2 and frame.flags & Flag.REVERSE_ROTATION:
        return -frame.speed_rad_s
    return frame.speed_rad_s


def one_x_to_displacement(
    amplitude: Any, phase_lag_rad: Any, quantity: Any, speed_rad_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """1X phasors as displacement: ((channels,) metres 0-peak, (channels,) lag radians in [0, 2 pi)).

    amplitude : (channels,) peak amplitude in the SI unit of ``quantity`` (m/s^2, m/s or m).
    phase_lag_rad : (channels,) canonical lag, radians (``summary_phase_lag``).
    quantity : (channels,) Quantity codes.
    speed_rad_s : Omega, rad/s, > 0 (the 1X frequency).
    """
    amp = np.asarray(amplitude, dtype=np.float64)
    lag = np.asarray(phase_lag_rad, dtype=np.float64)
    q = np.broadcast_to(np.asarray(quantity), amp.shape)
    omega = abs(float(speed_rad_s))
    if not omega > 0 or not math.isfinite(omega):
        raise ValueError(f"speed_rad_s={speed_rad_s!r}: converting to displacement needs a speed > 0")
    known = np.isin(q, [int(x) for x in Quantity])
    if not np.all(known):
        raise ValueError(f"unknown quantity codes {np.unique(q[~known]).tolist()}")
    power = np.where(q == Quantity.ACCELERATION, 2, np.where(q == Quantity.VELOCITY, 1, 0))  # (j Omega)^power
    return amp / omega**power, np.mod(lag + power * (math.pi / 2), _TWO_PI)


def summary_displacement(s: Summary1X) -> tuple[np.ndarray, np.ndarray | None]:
    """A summary's 1X as displacement: ((channels,) m 0-peak, (channels,) canonical lag rad or None)."""
    if s.speed_rad_s is None:
        raise ValueError("a summary without speed cannot be converted to displacement")
    lag = summary_phase_lag(s)
    zero = np.zeros(s.channels)
    amp, lag_d = one_x_to_displacement(s.amplitude, zero if lag is None else lag, s.quantity, s.speed_rad_s)
    return amp, None if lag is None else lag_d


def block_displacement(block: AccelBlock, channel: int, f_low_hz: float) -> np.ndarray:
    """(samples_per_channel,) float64 displacement of one channel, metres, by spectral integration.

    Each FFT bin of frequency f is divided by (j 2 pi f)^k (k = 2 for acceleration, 1 for
    velocity, 0 for displacement); bins below ``f_low_hz`` (Hz) and the mean are set to 0,
    because integration amplifies drift and noise there without bound.  The block is
    treated as periodic: use whole revolutions, or accept leakage at its ends.
    """
    if not 0 <= channel < block.channels:
        raise ValueError(f"channel {channel} outside 0..{block.channels - 1}")
    if not f_low_hz > 0:
        raise ValueError("f_low_hz must be > 0")
    x = block.samples[:, channel].astype(np.float64) * float(block.scale[channel])
    q = int(block.quantity[channel])
    k = 2 if q == Quantity.ACCELERATION else 1 if q == Quantity.VELOCITY else 0
    if k == 0:
        return x
    spec = np.fft.rfft(x)
    f = np.fft.rfftfreq(x.size, d=1.0 / block.sample_rate_hz)
    keep = f >= f_low_hz
    spec[~keep] = 0.0
    spec[keep] /= (2j * math.pi * f[keep]) ** k
    return np.fft.irfft(spec, n=x.size)


class SeqStep(NamedTuple):
    """What one frame's (boot_id, seq) says after the previous frame of its type and node."""

    lost: int
    """Frames of this type missed in between (0 when rebooted or repeated)."""
    rebooted: bool
    """The boot id changed: the node restarted and its seq began again; nothing was lost."""
    repeated: bool
    """seq is not after the previous one (a repeat, or out of order): not counted as a loss."""


def seq_step(prev: tuple[int, int] | None, boot_id: int, seq: int) -> SeqStep:
    """Loss accounting for one frame: ``prev`` = (boot_id, seq) of the previous frame, or None.

    seq is u32 and wraps; a step of more than 2**31 is taken as going backwards.  A version-1
    node has boot id 0 throughout, so its reboot still looks like a loss (or a repeat).
    """
    if prev is None:
        return SeqStep(0, False, False)
    prev_boot, prev_seq = prev
    if boot_id != prev_boot:
        return SeqStep(0, True, False)
    step = (seq - prev_seq) % 2**32
    if step == 0 or step > 2**31:
        return SeqStep(0, False, True)
    return SeqStep(step - 1, False, False)
