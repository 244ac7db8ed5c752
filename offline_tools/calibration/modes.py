"""Local modes of the run-up posterior: how far below the main mode the minor one lies.

The run-up likelihood has a minor local mode with the imbalance near the last impeller
(location ~1.05 m; the main one is at the true 0.636 m). A random walk that starts in the minor
basin does not leave it, so `dispersed_starts` takes each chain's start as the best of many draws;
that is safe only if the minor mode holds no posterior mass, i.e. if its log density is far below
the main mode's. `mode_gap` measures it: in each region of the location axis (below and above
`split_m`) the best of `n_draws` uniform prior draws, then a local maximisation (Nelder-Mead in the
unit cube) from there. The optimum's location says whether that region really holds a separate
mode (an optimum that climbs out of its region has found the other mode's slope, not a mode).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from ..physics.rotor_model import PARAMETER_NAMES
from .likelihood import RunupLikelihood

__all__ = ["SPLIT_LOCATION_M", "best_draw", "local_max", "mode_gap"]

SPLIT_LOCATION_M = 0.926
"""Location (m) between the basins: midway between impellers 4 (0.868 m) and 5 (0.984 m)."""

_LOC = PARAMETER_NAMES.index("location")


def best_draw(
    logdensity, lo: np.ndarray, hi: np.ndarray, n_draws: int, rng: np.random.Generator, batch: int = 500
) -> tuple[np.ndarray, float]:
    """Best of `n_draws` uniform draws in the box [lo, hi] (unit-cube coordinates, (d,) each)."""
    if n_draws < 1:
        raise ValueError(f"n_draws must be >= 1, got {n_draws}")
    best, best_lp = None, -np.inf
    for k in range(0, n_draws, batch):
        u = rng.uniform(lo, hi, size=(min(batch, n_draws - k), lo.size))
        lp = logdensity(u)
        i = int(np.argmax(lp))
        if best is None or lp[i] > best_lp:
            best, best_lp = u[i], float(lp[i])
    return best, best_lp


def local_max(logdensity, u0: np.ndarray) -> tuple[np.ndarray, float]:
    """Local maximum of the log density from u0 (unit cube; -inf outside, which Nelder-Mead avoids)."""

    def f(u: np.ndarray) -> float:
        v = float(logdensity(u[None])[0])
        return -v if np.isfinite(v) else np.inf

    res = minimize(f, u0, method="Nelder-Mead", options={"xatol": 1e-9, "fatol": 1e-6, "maxfev": 20_000})
    return res.x, -float(res.fun)


def mode_gap(
    like: RunupLikelihood, rng: np.random.Generator, n_draws: int = 20_000, split_m: float = SPLIT_LOCATION_M
) -> dict:
    """Main and minor basin optima (SI) and the log-density gap main - minor (see module docstring)."""
    pri = like.priors
    split_u = float((split_m - pri.low[_LOC]) / (pri.high[_LOC] - pri.low[_LOC]))
    if not 0.0 < split_u < 1.0:
        raise ValueError(f"split_m {split_m} m is outside the location prior [{pri.low[_LOC]}, {pri.high[_LOC]}]")
    d = len(PARAMETER_NAMES)
    out = {}
    for name, (a, b) in {"main": (0.0, split_u), "minor": (split_u, 1.0)}.items():
        lo, hi = np.zeros(d), np.ones(d)
        lo[_LOC], hi[_LOC] = a, b
        u0, lp0 = best_draw(like, lo, hi, n_draws, rng)
        u, lp = local_max(like, u0)
        theta = pri.from_unit(u)
        out[name] = {
            "best_draw": dict(zip(PARAMETER_NAMES, pri.from_unit(u0).tolist(), strict=True)),
            "best_draw_logp": lp0,
            "optimum": dict(zip(PARAMETER_NAMES, theta.tolist(), strict=True)),
            "optimum_logp": lp,
            "stayed_in_region": bool(a <= u[_LOC] <= b),
        }
    return {
        "split_location_m": split_m,
        "n_draws_per_region": n_draws,
        **out,
        "logp_gap": out["main"]["optimum_logp"] - out["minor"]["optimum_logp"],
        "separate_minor_mode": out["minor"]["stayed_in_region"] and out["main"]["stayed_in_region"],
    }
