"""Design of experiments for surrogate training data (the seed's sampling plan).

One query is a parameter set (magnitude, location, c_left, c_right) evaluated at a run-up
of `speeds_per_query` speeds; one data point is one (parameters, speed) pair.

- magnitude and the two clearances: a Latin hypercube (scipy.stats.qmc) over their ranges;
- location: a predefined vector that puts `disk_weight` copies of every disk position in
  range next to `n_uniform` evenly spaced positions (imbalance mostly sits on impellers, but
  the surrogate must also interpolate between them); queries take its entries in a seeded
  random order, cycling, so every entry is used equally often;
- speed: a density over the speed range that is uniform plus a Gaussian bump of relative
  width `peak_width` at every critical speed of the model (computed, not typed in); each
  query draws one speed in each of `speeds_per_query` equal-probability strata of it
  (stratified sampling), so data are denser near the criticals yet cover every speed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.stats import qmc

from .rotor_model import RotorSpec

__all__ = ["DesignSettings", "location_vector", "speed_density", "sample_design"]


@dataclass(frozen=True)
class DesignSettings:
    """Knobs of the sampling plan (defaults reproduce the documented datasets)."""

    speeds_per_query: int = 50
    disk_weight: int = 4
    n_uniform: int = 25
    peak_width: float = 0.10  # Gaussian sigma relative to each critical speed
    peak_mass: float = 0.5  # share of the speed density in the critical-speed bumps

    def to_dict(self) -> dict:
        return asdict(self)


def location_vector(spec: RotorSpec, settings: DesignSettings) -> np.ndarray:
    """The predefined location vector, m (disk positions repeated, plus a uniform grid)."""
    r = spec.ranges["location"]
    disks = [d.x for d in spec.disks if r.low <= d.x <= r.high]
    grid = np.linspace(r.low, r.high, settings.n_uniform) if settings.n_uniform > 0 else np.array([])
    vec = np.concatenate([np.repeat(disks, settings.disk_weight), grid])
    if vec.size == 0:
        raise ValueError("location vector is empty: no disks in range and n_uniform = 0")
    return np.sort(vec)


def speed_density(spec: RotorSpec, criticals: np.ndarray, settings: DesignSettings, n_grid: int = 20001):
    """Tabulated speed density: (grid [rad/s], cumulative distribution) for inverse sampling."""
    r = spec.ranges["speed"]
    w = np.linspace(r.low, r.high, n_grid)
    dens = np.full_like(w, 1.0 / (r.high - r.low))
    crit = [c for c in np.atleast_1d(criticals) if r.low <= c <= r.high]
    if crit and settings.peak_mass > 0:
        bumps = np.zeros_like(w)
        for c in crit:
            sig = settings.peak_width * c
            bumps += np.exp(-0.5 * ((w - c) / sig) ** 2) / (sig * np.sqrt(2 * np.pi))
        bumps /= bumps.sum() * (w[1] - w[0])
        dens = (1 - settings.peak_mass) * dens + settings.peak_mass * bumps
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(w))])
    return w, cdf / cdf[-1]


def sample_design(
    spec: RotorSpec,
    n_points: int,
    criticals: np.ndarray,
    rng: np.random.Generator,
    settings: DesignSettings | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw a design of `n_points` points.

    Returns (params (q, 4) [kg m, m, m, m], speeds (q, speeds_per_query) rad/s) with
    q = n_points / speeds_per_query queries; `n_points` must be a multiple of it.
    """
    settings = settings or DesignSettings()
    s = settings.speeds_per_query
    if n_points <= 0 or n_points % s:
        raise ValueError(f"n_points = {n_points} must be a positive multiple of speeds_per_query = {s}")
    q = n_points // s
    r = spec.ranges
    lhs = qmc.LatinHypercube(d=3, seed=rng).random(q)
    lows = np.array([r["magnitude"].low, r["c_left"].low, r["c_right"].low])
    highs = np.array([r["magnitude"].high, r["c_left"].high, r["c_right"].high])
    mcc = qmc.scale(lhs, lows, highs)
    locs = location_vector(spec, settings)
    reps = -(-q // locs.size)
    order = np.concatenate([rng.permutation(locs.size) for _ in range(reps)])[:q]
    params = np.column_stack([mcc[:, 0], locs[order], mcc[:, 1], mcc[:, 2]])
    grid, cdf = speed_density(spec, criticals, settings)
    u = (np.arange(s)[None, :] + rng.random((q, s))) / s  # one draw per stratum
    speeds = np.interp(u, cdf, grid)
    return params, np.clip(speeds, r["speed"].low, r["speed"].high)
