"""Synthetic accelerometer blocks (protocol version 1) whose 1X is a given complex displacement.

Numpy and firmware_protocol only, so the edge runtime's tests can use it too. The physics comes
from the caller: pass the complex 1X displacement at each probe, e.g. from the exact solver
(:func:`solver_blocks`).

Signal per channel, rotor angle theta(t) (0 at each keyphasor edge), speed ramping linearly by
+-``drift`` across the block:

    a(t) = |D| omega(t)^2 cos(theta + arg D + pi) + r2 |D| omega^2 cos(2 theta + u2) + r3 ... + noise

i.e. the acceleration -omega^2 x of the displacement x = Re(D exp(j theta)), 2X and 3X lines with
random phases, white noise ``snr_db`` below the signal power, int16 counts scaled to use +-30000.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_protocol import AccelBlock

__all__ = ["synthetic_block", "solver_blocks"]


def synthetic_block(
    rng: np.random.Generator,
    speed_rad_s: float,
    disp_um: np.ndarray,
    *,
    fs: float = 5120.0,
    n: int = 4096,
    drift: float = 0.005,
    harmonics: tuple[float, ...] = (0.5, 0.3),
    snr_db: float = 30.0,
    keyphasor: bool = True,
    seq: int = 0,
    reported_speed: float | None = None,
    timestamp_us: int = 0,
) -> tuple[AccelBlock, float]:
    """(block, true mean speed rad/s) for 1X displacement ``disp_um`` (C,) complex, micrometres 0-peak.

    ``reported_speed`` (rad/s) is what the block's speed field says (default: the true mean speed).
    """
    disp_um = np.asarray(disp_um, dtype=complex)
    t = np.arange(n) / fs
    T = n / fs
    omega = speed_rad_s * (1.0 + drift * (2.0 * t / T - 1.0))
    theta = rng.uniform(0, 2 * math.pi) + speed_rad_s * (t + drift * (t**2 / T - t))  # integral of omega
    acc = np.zeros((n, disp_um.size))
    for c, d in enumerate(disp_um):
        a1 = np.abs(d) * 1e-6 * omega**2
        acc[:, c] = a1 * np.cos(theta + np.angle(d) + math.pi)
        for h, r in enumerate(harmonics, start=2):
            acc[:, c] += r * a1 * np.cos(h * theta + rng.uniform(0, 2 * math.pi))
        p_sig = float(np.mean(acc[:, c] ** 2))
        acc[:, c] += rng.normal(0.0, math.sqrt(p_sig / 10 ** (snr_db / 10)), n)
    scale = np.maximum(np.abs(acc).max(axis=0), 1e-12) / 30000.0
    samples = np.clip(np.rint(acc / scale), -32768, 32767).astype(np.int16)
    edges = None
    if keyphasor:
        k = np.arange(math.ceil(theta[0] / (2 * math.pi)), math.floor(theta[-1] / (2 * math.pi)) + 1)
        edges = np.unique(np.rint(np.interp(2 * math.pi * k, theta, t) * 1e9).astype(np.uint32))
    true_speed = (theta[-1] - theta[0]) / (t[-1] - t[0])
    block = AccelBlock(
        seq=seq,
        timestamp_us=timestamp_us,
        sample_rate_hz=fs,
        scale=scale.astype(np.float32),
        samples=samples,
        speed_rad_s=true_speed if reported_speed is None else reported_speed,
        keyphasor_ns=edges,
    )
    return block, true_speed


def solver_blocks(solver, params: np.ndarray, speeds: np.ndarray, rng: np.random.Generator, **kw) -> list[AccelBlock]:
    """One block per speed (rad/s) at parameters (4,) [kg m, m, m, m], 1X from the exact solver's probes."""
    disp = solver.response(np.asarray(params)[None, :], np.asarray(speeds)).complex_m[0] * 1e6  # (s, probes) um
    return [synthetic_block(rng, float(w), disp[i], seq=i, timestamp_us=int(i * 8e5), **kw)[0]
            for i, w in enumerate(speeds)]
