"""Accelerometer blocks at the probes from the exact solver: the physics of the simulated sensor node.

For block k, starting at t_k with N samples at f_s, on every probe channel c:

    w(t)     = w_profile(t) (1 + d_k (2 (t - t_k) / T - 1)),   d_k ~ U(-drift, drift)   speed drift within the block
    theta(t) = theta(t_k) + int_{t_k}^t w dt                     rotor angle, 0 mod 2 pi at each keyphasor edge
    q_c(t)   = U(t) e^{j phi} Q_c(z, w(t); c_L, c_R)               complex 1X displacement, m (solver, unit imbalance)
    a_1(t)   = Re[(-w^2 + j dw/dt) q_c(t) e^{j theta}]             the second derivative of Re[q e^{j theta}] for slowly
                                                                 varying q (quasi-static response)
    a(t)     = a_1 + sum_h r_h |w^2 q_c| cos(h theta + psi_{c,h}) + n(t)     2X, 3X, ... and white noise

with U the imbalance magnitude (kg m), z its location, phi its angular position, Q_c the exact
solver's response per kg m (offline_tools.physics.solver), evaluated at ``SPEED_NODES`` speeds
across the block and interpolated (the response is linear in U, so a step in U is exact to the
sample). Harmonics above 0.45 f_s are left out (the node's anti-alias filter). The ADC rounds to
its step and saturates at full scale; a saturated sample sets CLIPPED. Phase convention: the 1X
of a channel is A cos(theta + arg X), the convention of edge_runtime/protocol.py, so the
displacement the edge recovers, X / (-w^2), is the solver's q.

A node that computes 1X itself (payload 'summaries') runs ``node_one_x``: the order-1 Fourier
coefficient over whole revolutions between the first and last keyphasor edge, the angle
interpolated linearly between edges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_protocol import AccelBlock, Flag, Summary1X

from ..physics.solver import ImbalanceSolver
from .scenario import Scenario

__all__ = ["SPEED_NODES", "BlockTruth", "BlockSynthesizer", "NodeOneX", "node_one_x", "summary_frame"]

SPEED_NODES = 9
"""Speeds per block at which the solver is evaluated (the response is interpolated between them)."""


@dataclass(frozen=True)
class BlockTruth:
    """What was true during one block (the edge's estimates are compared with it)."""

    index: int
    t_start_s: float
    """Scenario time of the first sample, s."""
    duration_s: float
    speed_rad_s: float
    """Mean speed over the block, rad/s (what the node reports)."""
    magnitude: float
    """Imbalance magnitude at the block's middle, kg m."""
    magnitude_range: tuple[float, float]
    """Smallest and largest magnitude within the block, kg m (differ across a step or growth)."""
    location: float
    """Imbalance location at the block's middle, m."""
    displacement_um: np.ndarray
    """(channels,) complex, 1X displacement at the block's middle, micrometres 0-peak."""
    clipped: bool

    def record(self) -> dict:
        """JSON-able form."""
        return {
            "index": self.index,
            "t_start_s": self.t_start_s,
            "duration_s": self.duration_s,
            "speed_rad_s": self.speed_rad_s,
            "magnitude": self.magnitude,
            "magnitude_min": self.magnitude_range[0],
            "magnitude_max": self.magnitude_range[1],
            "location": self.location,
            "amplitude_um": [float(abs(d)) for d in self.displacement_um],
            "phase_deg": [float(np.degrees(np.angle(d))) for d in self.displacement_um],
            "clipped": self.clipped,
        }


class BlockSynthesizer:
    """Makes the scenario's blocks in order (the rotor angle carries over from one block to the next)."""

    def __init__(self, scenario: Scenario, solver: ImbalanceSolver, rng: np.random.Generator) -> None:
        self.sc, self.solver, self.rng = scenario, solver, rng
        self.channels = solver.n_probes
        n_h = len(scenario.signal.harmonics)
        self.harmonic_phase = rng.uniform(0.0, 2.0 * math.pi, (self.channels, n_h))  # fixed per machine
        self._theta = rng.uniform(0.0, 2.0 * math.pi)  # rotor angle at self._t
        self._t = 0.0
        node = scenario.node
        self.n = node.samples_per_channel
        self.fs = node.sample_rate_hz
        counts_max = 2 ** (scenario.adc.bits - 1) - 1
        self._lsb = scenario.adc.full_scale_m_s2 / counts_max  # m/s^2 per ADC step
        self._widen = 2 ** (16 - scenario.adc.bits)  # ADC steps -> int16 counts on the wire
        self._counts_max = counts_max
        self.scale = np.full(self.channels, self._lsb / self._widen, dtype=np.float32)

    @property
    def block_count(self) -> int:
        node = self.sc.node
        return int(math.floor((self.sc.duration_s - self.n / self.fs) / node.block_period_s + 1e-9)) + 1

    def _advance_to(self, t: float) -> None:
        """Carry the rotor angle across a gap between blocks at the profile speed (trapezoid, 1 ms steps)."""
        if t <= self._t:
            return
        grid = np.linspace(self._t, t, max(2, int(math.ceil((t - self._t) / 1e-3)) + 1))
        w, _ = self.sc.speed_at(grid)
        self._theta += float(np.sum(0.5 * (w[1:] + w[:-1]) * np.diff(grid)))
        self._t = t

    def block(self, k: int) -> tuple[np.ndarray, np.ndarray | None, float, BlockTruth]:
        """Block ``k``: (int16 counts (N, C), keyphasor edges ns or None, mean speed rad/s, truth).

        Blocks must be made in increasing k.
        """
        sc, n, fs = self.sc, self.n, self.fs
        t0 = k * sc.node.block_period_s
        self._advance_to(t0)
        T = n / fs
        tau = np.arange(n) / fs
        t = t0 + tau
        w_prof, dw_prof = sc.speed_at(t)
        d = self.rng.uniform(-sc.signal.speed_drift, sc.signal.speed_drift)
        ramp = 1.0 + d * (2.0 * tau / T - 1.0)
        w = w_prof * ramp
        dw = dw_prof * ramp + w_prof * 2.0 * d / T
        theta = self._theta + np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) / fs)])
        self._theta = float(theta[-1] + w[-1] / fs)
        self._t = t0 + T

        q = self._displacement(t, w)  # (N, C) complex, m
        rot = np.exp(1j * theta)[:, None]
        acc = np.real((-(w**2) + 1j * dw)[:, None] * q * rot)
        amp1 = (w**2)[:, None] * np.abs(q)
        for h, r in enumerate(sc.signal.harmonics, start=2):
            if r > 0 and h * w.max() / (2 * math.pi) < 0.45 * fs:
                acc += r * amp1 * np.cos(h * theta[:, None] + self.harmonic_phase[None, :, h - 2])
        if sc.signal.snr_db is not None:
            sigma = np.sqrt(np.mean(acc**2, axis=0) / 10 ** (sc.signal.snr_db / 10))
        else:
            sigma = np.full(self.channels, sc.signal.noise_rms_m_s2)
        acc += self.rng.standard_normal(acc.shape) * sigma
        steps = np.rint(acc / self._lsb)
        self._clipped_channels = np.any(np.abs(steps) > self._counts_max, axis=0)
        clipped = bool(self._clipped_channels.any())
        steps = np.clip(steps, -self._counts_max - 1, self._counts_max)
        counts = (steps * self._widen).astype(np.int16)

        edges = None
        if sc.node.keyphasor:  # every edge in [t_k, t_k + T): the node's timer sees edges between samples too
            th = np.append(theta, self._theta)
            ta = np.append(tau, T)
            ks = np.arange(math.ceil(th[0] / (2 * math.pi)), math.ceil(th[-1] / (2 * math.pi)))
            ns = np.rint(np.interp(2 * math.pi * ks, th, ta) * 1e9)
            edges = np.unique(np.minimum(ns, T * 1e9 - 1).astype(np.uint32))
        speed = float((theta[-1] - theta[0]) / tau[-1])
        mag, loc, _ = sc.imbalance_at(t)
        mid = n // 2
        truth = BlockTruth(k, t0, T, speed, float(mag[mid]), (float(mag.min()), float(mag.max())), float(loc[mid]),
                           q[mid] * 1e6, clipped)
        return counts, edges, speed, truth

    def _displacement(self, t: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(N, C) complex 1X displacement, m, at sample times t (s) and speeds w (rad/s)."""
        sc = self.sc
        mag, loc, ang = sc.imbalance_at(t)
        seg = sc.imbalance_segment_index(t)
        q = np.zeros((t.size, self.channels), dtype=complex)
        nodes = np.linspace(0, t.size - 1, SPEED_NODES).round().astype(int)
        for s in np.unique(seg):
            rows = seg == s
            params = np.array([[1.0, loc[rows][0], *sc.clearances]])  # unit imbalance: the response is linear in U
            unit = self.solver.response(params, w[nodes], check=False).complex_m[0]  # (SPEED_NODES, C)
            for c in range(self.channels):
                q[rows, c] = np.interp(t[rows], t[nodes], unit[:, c].real) + 1j * np.interp(
                    t[rows], t[nodes], unit[:, c].imag)
        return q * (mag * np.exp(1j * ang))[:, None]

    def accel_block(self, k: int, seq: int, timestamp_us: int, *, boot_id: int = 0) -> tuple[AccelBlock, BlockTruth]:
        """Block ``k`` as a protocol frame of the node's protocol version (boot_id: version 2's, non-zero)."""
        counts, edges, speed, truth = self.block(k)
        node = self.sc.node
        if node.protocol_version == 1:
            extra = {"flags": int(Flag.CLIPPED) if truth.clipped else 0, "version": 1}
        else:  # version 2 says which channel saturated, who sent it and since which boot
            extra = {"clipped": self._clipped_channels, "version": 2, "boot_id": boot_id, "node": node.node_id}
        frame = AccelBlock(seq=seq, timestamp_us=timestamp_us, sample_rate_hz=self.fs, scale=self.scale,
                           samples=counts, speed_rad_s=speed, keyphasor_ns=edges, **extra)
        return frame, truth


@dataclass(frozen=True)
class NodeOneX:
    """The 1X a node computing it itself reports."""

    amplitude: np.ndarray
    """(C,) m/s^2 0-peak."""
    phase_rad: np.ndarray
    """(C,) rad in [0, 2 pi), relative to the keyphasor edge."""
    speed_rad_s: float
    window_start_s: float
    """First edge, s after the block's first sample."""
    window_s: float
    """First to last edge, s."""
    revolutions: int
    quality_pct: np.ndarray
    """(C,) 100 (1 - s / |m|) of the per-revolution phasors, floored at 0 (PROTOCOL.md 3.2)."""


def node_one_x(block: AccelBlock) -> NodeOneX | None:
    """What a node computing 1X itself sends; None below 2 keyphasor edges.

    X = 1 / (pi R) sum_i a(t_i) exp(-j theta_i) d theta_i over the R whole revolutions between the first
    and last keyphasor edge, theta interpolated linearly between edges (2 pi k at edge k); the same sum
    per revolution gives the phasors p_r whose scatter is the quality.
    """
    if block.keyphasor_ns is None:
        return None
    t = np.arange(block.samples_per_channel) / block.sample_rate_hz
    te = block.keyphasor_ns.astype(np.float64) * 1e-9
    te = te[te <= t[-1]]  # an edge after the last sample closes no revolution that has samples
    if te.size < 2:
        return None
    inside = (t >= te[0]) & (t <= te[-1])
    theta = np.interp(t[inside], te, 2 * math.pi * np.arange(te.size))
    a = block.acceleration().astype(np.float64)[inside]
    terms = a * (np.exp(-1j * theta) * np.gradient(theta))[:, None]
    rev = te.size - 1
    x = terms.sum(axis=0) / (math.pi * rev)
    which = np.minimum((theta // (2 * math.pi)).astype(int), rev - 1)
    p = np.stack([terms[which == r].sum(axis=0) / math.pi for r in range(rev)])  # (R, C)
    m = p.mean(axis=0)
    s = np.sqrt(np.mean(np.abs(p - m) ** 2, axis=0))
    quality = np.where((rev >= 2) & (np.abs(m) > 0), np.rint(100 * np.maximum(0.0, 1 - s / np.abs(m))), 0)
    return NodeOneX(np.abs(x), np.mod(np.angle(x), 2 * math.pi), float(2 * math.pi * rev / (te[-1] - te[0])),
                    float(te[0]), float(te[-1] - te[0]), rev, quality.astype(np.uint8))


def summary_frame(block: AccelBlock, seq: int) -> Summary1X | None:
    """The 1X summary a node sends instead of ``block``, in the block's version (None when it cannot compute one)."""
    r = node_one_x(block)
    if r is None:
        return None
    ts = block.timestamp_us + int(round(r.window_start_s * 1e6))  # the start of the analysed window
    common = {"seq": seq, "timestamp_us": ts, "amplitude": r.amplitude, "phase_rad": r.phase_rad,
              "speed_rad_s": r.speed_rad_s}
    if block.version == 1:
        return Summary1X(**common, flags=block.flags & int(Flag.CLIPPED), version=1)
    return Summary1X(**common, version=2, boot_id=block.boot_id, node=block.node, clipped=block.clipped,
                     window_s=r.window_s, revolutions=r.revolutions, quality_pct=r.quality_pct)
