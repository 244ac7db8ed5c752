"""From the filter state to what the engineer reads: per-parameter intervals, P(exceed), alarm.

Intervals: mean +- 1.96 std of the Gaussian posterior, cut to the state's training domain.
P(magnitude > U_per) with U_per the bundle's ISO 21940-11 permissible unbalance:

- a scalar magnitude state (the default: the bundle's first state, or ``filter.alarm.quantity``
  = {"state": NAME}): the Gaussian truncated to the domain (the filter keeps the mean in it);
- complex unbalances at several planes (``filter.alarm.quantity`` = {"planes": [[RE, IM], ...]}):
  P(max over planes of |U_k| > U_per), by a fixed set of standard-normal draws (drawn once
  from the generator passed in) pushed through the posterior's Cholesky factor.

Alarm with hysteresis: it rises when P >= ``p_on`` and falls only when P <= ``p_off``.

An ``ambiguous`` frame (acquire.py: the grid posterior has real mass outside the filter's mode)
is summarised by the grid's Gaussian mixture instead (``mixture_summary``,
``mixture_exceed_probability``): the interval is the mixture marginal's 2.5 % and 97.5 %
quantiles (cut to the domain), P(exceed) the mixture's, and the alarm steps on that P, so it
rises only when the modes together make exceedance likely (>= ``p_on``) and falls only when
they together make it unlikely (<= ``p_off``); modes that disagree leave it as it was.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .acquire import Mixture
from .errors import ConfigError
from .stats import Z95, truncated_normal_sf

__all__ = ["AlarmConfig", "AlarmState", "alarm_config", "exceed_probability", "alarm_step", "parameter_summary",
           "mixture_summary", "mixture_exceed_probability", "MIN_WEIGHT", "KG_M_IN"]

MIN_WEIGHT = 1e-9
"""Mixture components lighter than this are left out of quantiles and P(exceed) (their total is < 1e-6)."""

KG_M_IN = {"kg m": 1.0, "g mm": 1e6}
"""One kg m in each unit an unbalance state may have: the alarm threshold is compared in the state's unit."""


@dataclass(frozen=True)
class AlarmConfig:
    """Alarm settings."""

    threshold: float
    """Permissible unbalance in the magnitude state's unit (the bundle's kg m converted, ``KG_M_IN``)."""
    index: int | None
    """State index of a scalar magnitude, or None when ``planes`` is used."""
    planes: tuple[tuple[int, int], ...]
    """(real, imaginary) state indices per plane; empty for a scalar magnitude."""
    draws: np.ndarray | None
    """(D, n) standard-normal draws for the planes' probability; None for a scalar magnitude."""
    p_on: float = 0.95
    p_off: float = 0.5


class AlarmState(NamedTuple):
    """Whether the alarm is raised, and since which frame seq (None while not raised)."""

    active: bool = False
    since_seq: int | None = None


def alarm_config(
    bundle_config: dict, state_names: list[str], rng: np.random.Generator, *, p_on: float = 0.95,
    p_off: float = 0.5, n_draws: int = 4096,
) -> AlarmConfig:
    """The alarm of a bundle; ConfigError when its quantity names unknown states or p_off >= p_on."""
    if not 0.0 < p_off < p_on < 1.0:
        raise ConfigError(f"alarm probabilities need 0 < p_off < p_on < 1, got p_off={p_off}, p_on={p_on}")
    alarm = bundle_config["filter"]["alarm"]
    q = alarm.get("quantity", {"state": state_names[0]})
    try:
        first = q["planes"][0][0] if "planes" in q else q["state"]
        unit = {i["name"]: i["unit"] for i in bundle_config["inputs"]}[first]
    except (KeyError, IndexError, TypeError) as err:
        raise ConfigError(f"filter.alarm.quantity {q!r} does not name states of {state_names}") from err
    if unit not in KG_M_IN:
        raise ConfigError(f"alarm state {first!r} has unit {unit!r}; the threshold converts to {sorted(KG_M_IN)}")
    # the bundle gives the threshold in kg m; the filter compares it in the state's own unit
    thr = float(alarm["permissible_unbalance_kg_m"]) * KG_M_IN[unit]
    try:
        if "planes" in q:
            planes = tuple((state_names.index(re), state_names.index(im)) for re, im in q["planes"])
            draws = rng.standard_normal((n_draws, len(state_names)))
            return AlarmConfig(thr, None, planes, draws, p_on, p_off)
        return AlarmConfig(thr, state_names.index(q["state"]), (), None, p_on, p_off)
    except (ValueError, KeyError, TypeError) as err:
        raise ConfigError(f"filter.alarm.quantity {q!r} does not name states of {state_names}") from err


def exceed_probability(x: np.ndarray, P: np.ndarray, low: np.ndarray, high: np.ndarray, cfg: AlarmConfig) -> float:
    """P(magnitude > threshold) under the posterior N(x, P) (x (n,), P (n, n)), see the module docstring."""
    if cfg.index is not None:
        i = cfg.index
        return truncated_normal_sf(cfg.threshold, float(x[i]), math.sqrt(max(float(P[i, i]), 0.0)),
                                   float(low[i]), float(high[i]))
    L = np.linalg.cholesky(P + 1e-30 * np.eye(x.size))
    samples = x + cfg.draws @ L.T
    mags = np.stack([np.hypot(samples[:, r], samples[:, m]) for r, m in cfg.planes], axis=1)
    return float(np.mean(mags.max(axis=1) > cfg.threshold))


def alarm_step(state: AlarmState, p: float, seq: int, cfg: AlarmConfig) -> AlarmState:
    """The alarm after a frame with exceedance probability p (hysteresis between p_off and p_on)."""
    if not state.active and p >= cfg.p_on:
        return AlarmState(True, seq)
    if state.active and p <= cfg.p_off:
        return AlarmState(False, None)
    return state


def parameter_summary(
    names: list[str], units: list[str], x: np.ndarray, P: np.ndarray, low: np.ndarray, high: np.ndarray
) -> dict[str, dict[str, float | str]]:
    """{name: {mean, std, lo95, hi95, unit}}: Gaussian 95 % interval cut to the domain [low, high]."""
    std = np.sqrt(np.clip(np.diag(P), 0.0, None))
    return {
        name: {
            "mean": float(x[i]),
            "std": float(std[i]),
            "lo95": float(max(x[i] - Z95 * std[i], low[i])),
            "hi95": float(min(x[i] + Z95 * std[i], high[i])),
            "unit": units[i],
        }
        for i, name in enumerate(names)
    }


def _heavy(mix: Mixture) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(weights (K,), means (K, n), covariances (K, n, n)) of the components that carry mass, renormalised."""
    keep = mix.weights > MIN_WEIGHT
    w = mix.weights[keep]
    return w / w.sum(), mix.means[keep], mix.covs[keep]


ERF_SATURATES = 6.0
"""math.erf(z) is +-1.0 exactly for |z| >= this (1 - erf(6) = 2e-17, below half an ulp of 1; tested)."""


def _mixture_quantiles(qs: list[float], w: np.ndarray, mu: np.ndarray, sd: np.ndarray, low: list[float],
                       high: list[float]) -> list[float]:
    """The q_j quantile of sum_k w_k N(mu_jk, sd_jk^2) cut to [low_j, high_j] for each problem j, by bisection
    (to 1e-9 of the range): qs (J,), w (K,), mu and sd (J, K).

    The J bisections run side by side, each as it would alone (its own steps, its own end), so that
    each step costs one pass over all J x K components: a problem's cdf is the same sum (w @ its own
    row) of the same math.erf values as when it is bisected alone.
    """
    scale = np.sqrt(2.0) * np.maximum(sd, 1e-300)  # (J, K): the same for every t, computed once
    J, K = mu.shape
    erf = math.erf

    def cdfs(ts: list[float]) -> list[float]:
        z = ((np.array(ts)[:, None] - mu) / scale).ravel()
        # math.erf on Python floats (numpy has none) where it is not +-1: for |z| >= ERF_SATURATES it
        # is +-1.0 exactly in float64, so most components (far from t) cost no call
        e = np.sign(z)
        near = np.flatnonzero(np.abs(z) < ERF_SATURATES)
        e[near] = [erf(v) for v in z[near].tolist()]
        v = 0.5 * (1.0 + e.reshape(J, K))
        return [float(w @ v[j]) for j in range(J)]

    out: list[float | None] = [None] * J
    at_low, at_high = cdfs(low), cdfs(high)
    lo, hi = list(low), list(high)
    for j in range(J):
        if at_low[j] >= qs[j]:
            out[j] = low[j]
        elif at_high[j] <= qs[j]:
            out[j] = high[j]
    todo = [j for j in range(J) if out[j] is None and hi[j] - lo[j] > 1e-9 * (high[j] - low[j])]
    while todo:
        mids = [0.5 * (a + b) for a, b in zip(lo, hi, strict=True)]
        c = cdfs(mids)
        for j in todo:
            if c[j] < qs[j]:
                lo[j] = mids[j]
            else:
                hi[j] = mids[j]
        todo = [j for j in todo if hi[j] - lo[j] > 1e-9 * (high[j] - low[j])]
    return [0.5 * (lo[j] + hi[j]) if out[j] is None else out[j] for j in range(J)]


def mixture_summary(
    names: list[str], units: list[str], mix: Mixture, x: np.ndarray, P: np.ndarray, low: np.ndarray,
    high: np.ndarray,
) -> dict[str, dict[str, float | str]]:
    """{name: {mean, std, lo95, hi95, unit}} of a grid mixture: x (n,), P (n, n) its moments; the
    interval between the marginal's 2.5 % and 97.5 % quantiles, cut to the domain [low, high]."""
    w, mu, cov = _heavy(mix)
    n = len(names)
    # the 2n quantiles (2.5 % and 97.5 % of each state's marginal) bisected side by side
    sd = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None)).T  # (n, K)
    mu_t = np.ascontiguousarray(mu.T)  # (n, K)
    lows, highs = [float(v) for v in low[:n]], [float(v) for v in high[:n]]
    qs = _mixture_quantiles([0.025] * n + [0.975] * n, w, np.concatenate((mu_t, mu_t)), np.concatenate((sd, sd)),
                            lows * 2, highs * 2)
    return {name: {"mean": float(x[i]), "std": float(np.sqrt(max(P[i, i], 0.0))), "lo95": qs[i],
                   "hi95": qs[n + i], "unit": units[i]} for i, name in enumerate(names)}


def mixture_exceed_probability(mix: Mixture, low: np.ndarray, high: np.ndarray, cfg: AlarmConfig) -> float:
    """P(magnitude > threshold) under a grid mixture: the weighted sum of its components' probabilities.

    Planes: each of the fixed draws is given to one component (systematic assignment on the
    cumulative weights, no new random numbers) and pushed through that component's Cholesky factor.
    """
    w, mu, cov = _heavy(mix)
    if cfg.index is not None:
        i = cfg.index
        sf = [truncated_normal_sf(cfg.threshold, float(m), float(np.sqrt(max(c, 0.0))), float(low[i]), float(high[i]))
              for m, c in zip(mu[:, i], cov[:, i, i], strict=True)]
        return float(np.clip(w @ np.asarray(sf), 0.0, 1.0))
    d = cfg.draws.shape[0]
    comp = np.minimum(np.searchsorted(np.cumsum(w), (np.arange(d) + 0.5) / d), w.size - 1)
    L = np.linalg.cholesky(cov + 1e-30 * np.eye(mu.shape[1]))
    samples = mu[comp] + np.einsum("dij,dj->di", L[comp], cfg.draws)
    mags = np.stack([np.hypot(samples[:, r], samples[:, m]) for r, m in cfg.planes], axis=1)
    return float(np.mean(mags.max(axis=1) > cfg.threshold))
