"""The mounting offset as a drift in campaign time: a Gaussian process over the conditions' acquisition times.

The cv variant's discrepancy delta (an equivalent unbalance offset per condition, g mm) is not
independent from condition to condition: on training conditions its lag-1 correlation in campaign
order is about 0.7 (docs/rig.md). Model, per disk k, independently and with shared hyperparameters:

    delta_k(t) = f_k(t) + w,    f_k ~ CGP(0, sigma_f^2 exp(-|t - t'| / ell)),    w ~ CN(0, tau_w^2)

(an Ornstein-Uhlenbeck drift plus a white part per condition). The training conditions' offsets
d_ck, estimated with noise of variance n_k (the 3-repeat means through the affine model), give the
GP's hyperparameters by maximum marginal likelihood, and at a new condition's time t* the predictive
mean mu* = k*^H Sigma^-1 d and variance v* = sigma_f^2 - k*^H Sigma^-1 k* (Rasmussen & Williams,
Gaussian Processes for Machine Learning, 2006, eqs. 2.25-2.26), Sigma = K + diag(tau_w^2 + n_k). The
new condition's discrepancy is then delta ~ CN(mu*, v* + tau_w^2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize

__all__ = ["OffsetDrift", "fit_drift", "condition_time_h"]


def condition_time_h(rec, condition: str) -> float:
    """A condition's time in the campaign, hours: the mean acquisition time of its records (the mean
    row index where the file gives no times, so that file order stands for the campaign order)."""
    idx = rec.rows(condition)
    t = rec.acquired_s
    if t is None or np.any(np.isnan(t[idx])):
        return float(np.mean(idx))
    return float(np.mean(t[idx]) / 3600.0)


@dataclass(frozen=True)
class OffsetDrift:
    """A fitted drift: training times t (C,) h, offsets d (C, 2) complex g mm, their noise variance n (2,)
    g mm^2; hyperparameters sigma_f [g mm], ell [h], tau_w [g mm]."""

    t: np.ndarray
    d: np.ndarray
    n: np.ndarray
    sigma_f: float
    ell: float
    tau_w: float

    def _kernel(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return self.sigma_f**2 * np.exp(-np.abs(a[:, None] - b[None, :]) / self.ell)

    def predict(self, t_new: float) -> tuple[np.ndarray, np.ndarray]:
        """(mu* (2,) complex g mm, v* (2,) g mm^2): the drift's predictive mean and variance at t_new [h]."""
        k = self._kernel(np.array([t_new]), self.t)[0]  # (C,)
        mu, v = np.empty(2, dtype=complex), np.empty(2)
        for j in range(2):
            cf = sla.cho_factor(self._kernel(self.t, self.t) + np.eye(self.t.size) * (self.tau_w**2 + self.n[j]),
                                lower=True)
            mu[j] = k @ sla.cho_solve(cf, self.d[:, j])
            v[j] = max(self.sigma_f**2 - k @ sla.cho_solve(cf, k), 0.0)
        return mu, v


def _neg_log_marginal(z: np.ndarray, t: np.ndarray, d: np.ndarray, n: np.ndarray) -> float:
    sigma_f2, ell, tau_w2 = np.exp(z)
    K = sigma_f2 * np.exp(-np.abs(t[:, None] - t[None, :]) / ell)
    out = 0.0
    for j in range(d.shape[1]):  # circular complex Gaussian: log p = -C log pi - log det S - d^H S^-1 d
        cf = sla.cho_factor(K + np.eye(t.size) * (tau_w2 + n[j]), lower=True)
        out += 2 * np.sum(np.log(np.diag(cf[0]))) + float(np.real(np.vdot(d[:, j], sla.cho_solve(cf, d[:, j]))))
    return out


def fit_drift(t_h: np.ndarray, offsets: np.ndarray, noise_gmm2: np.ndarray) -> OffsetDrift:
    """Maximum marginal likelihood of (sigma_f, ell, tau_w) for the offsets (C, 2) complex g mm at times
    t_h (C,) hours, with their estimation noise variance noise_gmm2 (2,) g mm^2 per disk."""
    t, d, n = np.asarray(t_h, dtype=float), np.asarray(offsets, dtype=complex), np.asarray(noise_gmm2, dtype=float)
    if t.ndim != 1 or d.shape != (t.size, 2) or n.shape != (2,) or t.size < 3:
        raise ValueError(f"fit_drift needs times (C >= 3,), offsets (C, 2), noise (2,); got {t.shape}, {d.shape}, "
                         f"{n.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(d)) and np.all(np.isfinite(n))):
        raise ValueError("fit_drift needs finite times, offsets and noise variances")
    v = float(np.mean(np.abs(d) ** 2))
    span = max(float(np.ptp(t)), 1e-6)
    gaps = np.diff(np.sort(t))
    step = float(np.median(gaps[gaps > 0])) if np.any(gaps > 0) else span
    # start: half the offsets' variance each in the drift and the white part, ell ten typical steps;
    # bounds keep ell between a tenth of a step and ten spans (beyond them the kernel is white or constant)
    z0 = np.log([v / 2 + 1e-6, 10 * step, v / 2 + 1e-6])
    var_bounds = (np.log(1e-4), np.log(10 * v + 1))
    bounds = [var_bounds, (np.log(step / 10), np.log(10 * span)), var_bounds]
    res = minimize(_neg_log_marginal, z0, args=(t, d, n), method="L-BFGS-B", bounds=bounds)
    sigma_f2, ell, tau_w2 = np.exp(res.x)
    return OffsetDrift(t, d, n, float(np.sqrt(sigma_f2)), float(ell), float(np.sqrt(tau_w2)))
