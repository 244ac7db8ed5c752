"""Delayed Rejection Adaptive Metropolis (Haario, Laine, Mira, Saksman 2006; seed Algorithm 2).

Vectorised over chains: every chain advances each iteration, and the log densities of all
chains' proposals are evaluated in one batch (the surrogate likes batches). Each chain keeps
its own adaptive covariance, so chains stay independent (R-hat stays meaningful).

One iteration for one chain at x with proposal covariance Sigma = L L^T:
1. y1 = x + L e1; accept with a1(x, y1) = min(1, pi(y1) / pi(x)).
2. Burn-in only, on rejection: y2 = x + g L e2 (g = `dr_scale`), accept with
       a2 = min(1, pi(y2) q1(y2 -> y1) (1 - a1(y2, y1)) / (pi(x) q1(x -> y1) (1 - a1(x, y1)))),
   q1 the first-stage Gaussian density; the second-stage proposal is symmetric in x, y2 and
   cancels. This keeps detailed balance (Mira 2001; Haario et al. 2006, eq. 4).
3. Burn-in only, every `adapt_interval` iterations: Sigma = s_d Cov(chain) + s_d eps I,
   s_d = 2.4^2 / d (Haario et al. 2001), from running sums (O(d^2) per iteration). Cov is taken
   over the most recent `adapt_window` share of the burn-in so far (1.0: the whole history as in
   Haario et al.; the default 0.5 forgets the first half). Why: from dispersed starts the chain's
   early history is a transient across the prior box, and a covariance that keeps it stays far
   wider than the posterior, so acceptance collapses once the chain has found its mode.
After burn-in: plain random-walk Metropolis with each chain's final Sigma.

The sampler works in whatever coordinates the log density takes; give it coordinates of
comparable scale (the calibration maps the prior box to the unit cube) so eps means something.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

__all__ = ["DramSettings", "DramState", "StepInfo", "DramResult", "init", "step", "log_alpha2", "sample"]

LogDensity = Callable[[np.ndarray], np.ndarray]  # (n, d) -> (n,), -inf outside the support


@dataclass(frozen=True)
class DramSettings:
    n_burn: int = 100_000
    n_keep: int = 100_000
    adapt_interval: int = 100
    dr_scale: float = 0.5
    eps: float = 1e-8  # regularisation of the adapted covariance (in sampler coordinates^2)
    thin: int = 1
    adapt_window: float = 0.5  # share of the burn-in so far that the adapted covariance uses

    def __post_init__(self) -> None:
        if self.n_burn < 0 or self.n_keep < 0 or self.adapt_interval < 1 or self.thin < 1:
            raise ValueError(f"DRAM lengths must be >= 0 and adapt_interval, thin >= 1: {self}")
        if not 0.0 < self.adapt_window <= 1.0:
            raise ValueError(f"adapt_window must be in (0, 1], got {self.adapt_window}")
        if not 0.0 <= self.dr_scale < 1.0:
            raise ValueError(f"dr_scale must be in [0, 1), got {self.dr_scale}")


class DramState(NamedTuple):
    """Per-chain state: position x (c, d), log density (c,), running sums, proposal factor."""

    x: np.ndarray
    logp: np.ndarray
    n: int  # samples in the running sums
    sum_x: np.ndarray  # (c, d)
    sum_xx: np.ndarray  # (c, d, d)
    chol: np.ndarray  # (c, d, d) lower Cholesky factor of the proposal covariance
    marks: tuple = ()  # (n, sum_x, sum_xx) at past adaptations: window sums are differences


class StepInfo(NamedTuple):
    accepted1: np.ndarray  # (c,) bool, first stage
    accepted2: np.ndarray  # (c,) bool, second (delayed-rejection) stage
    tried2: np.ndarray  # (c,) bool


def init(x0: np.ndarray, logdensity: LogDensity, cov0: np.ndarray) -> DramState:
    """State at starting points x0 (c, d) with initial proposal covariance cov0 (d, d) or (c, d, d)."""
    x0 = np.atleast_2d(np.asarray(x0, dtype=float))
    c, d = x0.shape
    logp = np.asarray(logdensity(x0), dtype=float)
    if not np.all(np.isfinite(logp)):
        bad = np.flatnonzero(~np.isfinite(logp))
        raise ValueError(f"starting points {bad.tolist()} have zero density (outside the prior support?)")
    cov0 = np.broadcast_to(np.asarray(cov0, dtype=float), (c, d, d))
    sxx = np.einsum("ci,cj->cij", x0, x0)
    return DramState(x0, logp, 1, x0.copy(), sxx, np.linalg.cholesky(cov0), ((0, np.zeros_like(x0), 0 * sxx),))


def _cholesky_or_keep(cov: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """Cholesky factors of (c, d, d) covariances; a chain whose covariance is not positive definite
    (it has not moved yet) keeps its previous factor, the others still adapt."""
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        out = previous.copy()
        for k in range(cov.shape[0]):
            try:
                out[k] = np.linalg.cholesky(cov[k])
            except np.linalg.LinAlgError:
                pass
        return out


def _log_q(a: np.ndarray, b: np.ndarray, chol: np.ndarray) -> np.ndarray:
    """log N(b - a; 0, L L^T) for each chain (the first-stage proposal density a -> b)."""
    d = a.shape[1]
    u = np.linalg.solve(chol, (b - a)[..., None])[..., 0]
    logdet = 2 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
    return -0.5 * (np.sum(u * u, axis=1) + logdet + d * np.log(2 * np.pi))


def _log1m_alpha(logp_from: np.ndarray, logp_to: np.ndarray) -> np.ndarray:
    """log(1 - min(1, exp(logp_to - logp_from))), -inf where the move would be sure."""
    with np.errstate(divide="ignore", invalid="ignore"):  # -inf - -inf: both outside, nan -> rejected later
        r = np.minimum(logp_to - logp_from, 0.0)
        return np.log(-np.expm1(r))


def log_alpha2(x, y1, y2, logp_x, logp_y1, logp_y2, chol) -> np.ndarray:
    """Log second-stage acceptance probability of DRAM, per chain (see module docstring)."""
    num = logp_y2 + _log_q(y2, y1, chol) + _log1m_alpha(logp_y2, logp_y1)
    den = logp_x + _log_q(x, y1, chol) + _log1m_alpha(logp_x, logp_y1)
    with np.errstate(invalid="ignore"):
        out = np.minimum(0.0, num - den)
    return np.where(np.isfinite(num), out, -np.inf)


def step(
    state: DramState,
    logdensity: LogDensity,
    rng: np.random.Generator,
    settings: DramSettings,
    burn_in: bool,
    iteration: int,
) -> tuple[DramState, StepInfo]:
    """One DRAM iteration for all chains: returns (new state, info)."""
    x, logp, chol = state.x, state.logp, state.chol
    c, d = x.shape
    y1 = x + np.einsum("cij,cj->ci", chol, rng.standard_normal((c, d)))
    lp1 = logdensity(y1)
    acc1 = np.log(rng.random(c)) < lp1 - logp
    x_new = np.where(acc1[:, None], y1, x)
    lp_new = np.where(acc1, lp1, logp)
    acc2 = np.zeros(c, dtype=bool)
    tried2 = np.zeros(c, dtype=bool)
    if burn_in and settings.dr_scale > 0:
        tried2 = ~acc1
        if tried2.any():
            idx = np.flatnonzero(tried2)
            y2 = x[idx] + settings.dr_scale * np.einsum("cij,cj->ci", chol[idx], rng.standard_normal((idx.size, d)))
            lp2 = logdensity(y2)
            la2 = log_alpha2(x[idx], y1[idx], y2, logp[idx], lp1[idx], lp2, chol[idx])
            ok = np.log(rng.random(idx.size)) < la2
            acc2[idx] = ok
            x_new[idx[ok]] = y2[ok]
            lp_new[idx[ok]] = lp2[ok]
    n = state.n + 1
    sum_x = state.sum_x + x_new
    sum_xx = state.sum_xx + np.einsum("ci,cj->cij", x_new, x_new)
    marks = state.marks
    if burn_in and (iteration + 1) % settings.adapt_interval == 0:
        marks = (*marks, (n, sum_x, sum_xx))
        # the window starts at the latest mark at or before (1 - adapt_window) n
        start = max(k for k, m in enumerate(marks) if m[0] <= (1.0 - settings.adapt_window) * n)
        n0, sx0, sxx0 = marks[start]
        nw = n - n0
        if nw > d + 1:
            mean = (sum_x - sx0) / nw
            cov = (sum_xx - sxx0 - nw * np.einsum("ci,cj->cij", mean, mean)) / (nw - 1)
            sd = 2.4**2 / d
            prop = sd * cov + sd * settings.eps * np.eye(d)
            chol = _cholesky_or_keep(prop, chol)
        if start > 0:
            marks = marks[start:]  # older marks can never start a window again (n only grows)
    return DramState(x_new, lp_new, n, sum_x, sum_xx, chol, marks), StepInfo(acc1, acc2, tried2)


@dataclass
class DramResult:
    """Kept samples (chains, draws, d), acceptance rates and timing; `complete` False if interrupted."""

    samples: np.ndarray
    accept_burn: np.ndarray  # (c,) total acceptance (stage 1 or 2) during burn-in
    accept_dr: np.ndarray  # (c,) share of second-stage tries accepted during burn-in
    accept_keep: np.ndarray  # (c,) acceptance after burn-in
    dr_tries: np.ndarray  # (c,) second-stage tries during burn-in, i.e. its extra log-density evaluations
    final_cov: np.ndarray  # (c, d, d)
    wall_s: float
    iterations: int
    complete: bool = True
    meta: dict = field(default_factory=dict)

    @property
    def iterations_per_s(self) -> float:
        return self.iterations / self.wall_s if self.wall_s > 0 else float("nan")


def sample(
    logdensity: LogDensity,
    x0: np.ndarray,
    cov0: np.ndarray,
    rng: np.random.Generator,
    settings: DramSettings = DramSettings(),  # noqa: B008 - frozen dataclass, safe default
    progress: Callable[[int, dict], None] | None = None,
) -> DramResult:
    """Run burn-in then keep `n_keep` draws (every `thin`-th). Ctrl-C returns the draws so far.

    `progress(iterations_done, {"acc": per-chain acceptance so far})` is called every 1000 iterations.
    """
    state = init(x0, logdensity, cov0)
    c, d = state.x.shape
    kept = np.empty((c, settings.n_keep // settings.thin, d))
    a_burn = np.zeros(c)
    a_dr = np.zeros(c)
    t_dr = np.zeros(c)
    a_keep = np.zeros(c)
    n_kept = 0
    it = 0
    total = settings.n_burn + settings.n_keep
    t0 = time.perf_counter()
    complete = True
    try:
        for it in range(total):
            burn = it < settings.n_burn
            state, info = step(state, logdensity, rng, settings, burn, it)
            if burn:
                a_burn += info.accepted1 | info.accepted2
                a_dr += info.accepted2
                t_dr += info.tried2
            else:
                a_keep += info.accepted1
                k = it - settings.n_burn
                if k % settings.thin == 0 and n_kept < kept.shape[1]:
                    kept[:, n_kept] = state.x
                    n_kept += 1
            if progress is not None and (it + 1) % 1000 == 0:
                done = it + 1
                acc = a_burn / max(min(done, settings.n_burn), 1) if burn else a_keep / max(done - settings.n_burn, 1)
                progress(1000, {"acc": acc})
        it = total
    except KeyboardInterrupt:
        complete = False
    wall = time.perf_counter() - t0
    n_b = min(it, settings.n_burn)
    n_k = max(it - settings.n_burn, 0)
    return DramResult(
        samples=kept[:, :n_kept],
        accept_burn=a_burn / max(n_b, 1),
        accept_dr=np.divide(a_dr, t_dr, out=np.zeros(c), where=t_dr > 0),
        accept_keep=a_keep / max(n_k, 1),
        dr_tries=t_dr,
        final_cov=np.einsum("cij,ckj->cik", state.chol, state.chol),
        wall_s=wall,
        iterations=it,
        complete=complete,
    )
