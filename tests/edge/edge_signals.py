"""Synthetic accelerometer blocks for the edge runtime's tests (numpy only, seeded)."""

from __future__ import annotations

import math

import numpy as np

from firmware_protocol import AccelBlock


def synthetic_block(
    rng: np.random.Generator,
    speed_rad_s: float,
    disp_um: np.ndarray,
    *,
    fs: float = 5120.0,
    n: int = 4096,
    drift: float = 0.005,
    harmonics: tuple[float, float] = (0.5, 0.3),
    snr_db: float = 30.0,
    keyphasor: bool = True,
    seq: int = 0,
    reported_speed: float | None = None,
    timestamp_us: int = 0,
) -> tuple[AccelBlock, float]:
    """(block, true mean speed rad/s): 1X displacement ``disp_um`` (C,) complex um 0-peak.

    Speed ramps linearly by +-``drift`` across the block; 2X and 3X at ``harmonics`` times the 1X
    acceleration amplitude; white noise at ``snr_db`` below the total signal power; int16 counts.
    """
    disp_um = np.asarray(disp_um, dtype=complex)
    t = np.arange(n) / fs
    T = n / fs
    omega = speed_rad_s * (1.0 + drift * (2.0 * t / T - 1.0))
    theta0 = rng.uniform(0, 2 * math.pi)
    theta = theta0 + speed_rad_s * (t + drift * (t**2 / T - t))  # integral of omega
    # 1X acceleration is -omega^2 x: amplitude omega(t)^2 |D|, phase of D + pi
    ang = theta  # the keyphasor mark is at theta = 0 mod 2 pi
    acc = np.zeros((n, disp_um.size))
    for c, d in enumerate(disp_um):
        a1 = np.abs(d) * 1e-6 * omega**2
        acc[:, c] = a1 * np.cos(ang + np.angle(d) + math.pi)
        for h, r in enumerate(harmonics, start=2):
            acc[:, c] += r * a1 * np.cos(h * ang + rng.uniform(0, 2 * math.pi))
        p_sig = float(np.mean(acc[:, c] ** 2))
        acc[:, c] += rng.normal(0.0, math.sqrt(p_sig / 10 ** (snr_db / 10)), n)
    scale = np.abs(acc).max(axis=0) / 30000.0
    samples = np.clip(np.rint(acc / scale), -32768, 32767).astype(np.int16)
    edges = None
    if keyphasor:
        k = np.arange(math.ceil(theta[0] / (2 * math.pi)), math.floor(theta[-1] / (2 * math.pi)) + 1)
        edges = np.rint(np.interp(2 * math.pi * k, theta, t) * 1e9).astype(np.uint32)
        edges = np.unique(edges)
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


def blocks_for_truth(model, truth: np.ndarray, count: int, rng: np.random.Generator, *, start_seq: int = 0,
                     speeds: tuple[float, float] = (1000.0, 3500.0), **kw) -> list[AccelBlock]:
    """``count`` blocks whose 1X amplitudes are the bundle's prediction at ``truth`` (random phases)."""
    out = []
    for k in range(count):
        w = rng.uniform(*speeds)
        amp, _ = model.predict(truth, w)
        d = amp * np.exp(1j * rng.uniform(-math.pi, math.pi, amp.size))
        block, _ = synthetic_block(rng, w, d, seq=start_seq + k, timestamp_us=int((start_seq + k) * 8e5), **kw)
        out.append(block)
    return out
