"""Exact static posterior of the two complex unbalances of one condition (linear-Gaussian mixture).

Observation model for the records r = 1..R of a condition (speed s_r), complex micrometres:

    y_r = m_{s_r} + A_{s_r} (U + delta) + e_r,     e_r ~ CN(0, sigma_e^2 I_4),   delta ~ CN(0, tau^2 I_2)

A_s (4 x 2, um per g mm) the influence matrix at speed s, m_s the baseline (and offset) response,
sigma_e the sensor noise (record-to-record scatter), delta the model discrepancy: an equivalent
unbalance offset of the mounting, shared by both speeds and all repeats of the condition (the ICM's
error on this rig is such a per-condition term, see docs/rig.md). Prior per disk d, independently:

    U_d ~ (1 - pi) CN(0, s0^2) + pi CN(0, s1^2)       ("unloaded" narrow and "loaded" broad component)

so the posterior is a mixture of 4 Gaussians, each exact by Gaussian conditioning. Everything is
done in real coordinates u = [Re U1, Im U1, Re U2, Im U2] (a circular CN(0, v) has variance v/2 per
part), with Cholesky solves. P(loaded) = P(|U_d| >= 6 g mm | y) and the 95 % region per disk (the
highest-density region of the disk's marginal mixture) come from draws of the exact mixture.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np
import scipy.linalg as sla

from .scoring import LOADED_GMM

__all__ = ["PriorSettings", "Posterior", "to_real_design", "condition_posterior"]


@dataclass(frozen=True)
class PriorSettings:
    """Mixture prior per disk (g mm) and inclusion probability; sigma_e [um], tau [g mm]."""

    sigma_e_um: float
    tau_gmm: float
    s0_gmm: float = 3.0
    s1_gmm: float = 30.0
    p_loaded: float = 0.5

    def __post_init__(self) -> None:
        for k in ("sigma_e_um", "s0_gmm", "s1_gmm"):
            if not np.isfinite(getattr(self, k)) or getattr(self, k) <= 0:
                raise ValueError(f"{k} must be finite and > 0, got {getattr(self, k)}")
        if not np.isfinite(self.tau_gmm) or self.tau_gmm < 0:
            raise ValueError(f"tau_gmm must be finite and >= 0, got {self.tau_gmm}")
        if not 0.0 < self.p_loaded < 1.0:
            raise ValueError(f"p_loaded must be in (0, 1), got {self.p_loaded}")


@dataclass(frozen=True)
class Posterior:
    """Mixture posterior: weights (K,), means (K, 4) and covariances (K, 4, 4) in real coordinates,
    g mm; `mean` (2,) complex g mm; `p_loaded` (2,); `draws` (n, 2) complex g mm."""

    weights: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    draws: np.ndarray

    @property
    def mean(self) -> np.ndarray:
        m = self.weights @ self.means
        return m[0::2] + 1j * m[1::2]

    @property
    def p_loaded(self) -> np.ndarray:
        return np.mean(np.abs(self.draws) >= LOADED_GMM, axis=0)

    @staticmethod
    def pool(parts: list[Posterior]) -> Posterior:
        """Equal-weight mixture of posteriors (e.g. one per draw of calibrated model parameters)."""
        w = np.concatenate([p.weights / len(parts) for p in parts])
        return Posterior(
            w,
            np.concatenate([p.means for p in parts]),
            np.concatenate([p.covs for p in parts]),
            np.concatenate([p.draws for p in parts]),
        )

    def magnitude_interval(self, level: float = 0.95) -> np.ndarray:
        """Equal-tailed interval of |U_d|, (2, 2) g mm [[low, high] per disk]."""
        a = (1 - level) / 2
        return np.quantile(np.abs(self.draws), [a, 1 - a], axis=0).T

    def covers(self, u_true: np.ndarray, level: float = 0.95) -> np.ndarray:
        """(2,) bool: is u_true [complex g mm] inside each disk's highest-density 95 % region?"""
        out = np.zeros(2, dtype=bool)
        for d in range(2):
            dens = self._marginal_density(d, np.column_stack([self.draws[:, d].real, self.draws[:, d].imag]))
            cut = np.quantile(dens, 1 - level)
            out[d] = self._marginal_density(d, np.array([[u_true[d].real, u_true[d].imag]]))[0] >= cut
        return out

    def _marginal_density(self, d: int, pts: np.ndarray) -> np.ndarray:
        sl = slice(2 * d, 2 * d + 2)
        out = np.zeros(pts.shape[0])
        for w, m, c in zip(self.weights, self.means, self.covs, strict=True):
            L = np.linalg.cholesky(c[sl, sl])
            z = sla.solve_triangular(L, (pts - m[sl]).T, lower=True)
            out += w * np.exp(-0.5 * np.sum(z * z, axis=0)) / (2 * np.pi * np.prod(np.diag(L)))
        return out


def to_real_design(A: np.ndarray) -> np.ndarray:
    """Real form of a complex matrix A (m, k): (2m, 2k) acting on interleaved [Re, Im] coordinates."""
    out = np.zeros((2 * A.shape[0], 2 * A.shape[1]))
    out[0::2, 0::2], out[0::2, 1::2] = A.real, -A.imag
    out[1::2, 0::2], out[1::2, 1::2] = A.imag, A.real
    return out


def _real(v: np.ndarray) -> np.ndarray:
    out = np.empty(2 * v.size)
    out[0::2], out[1::2] = v.real, v.imag
    return out


def condition_posterior(
    y: np.ndarray,
    design: np.ndarray,
    offset: np.ndarray,
    prior: PriorSettings,
    rng: np.random.Generator,
    n_draws: int = 4000,
    extra_cov: np.ndarray | None = None,
) -> Posterior:
    """Posterior of (U1, U2) [complex g mm] from one condition's records.

    y: (R, 4) complex um, the records' 1X; design: (R, 4, 2) complex um per g mm, A at each record's
    speed; offset: (R, 4) complex um, the baseline response m at each record's speed; extra_cov:
    (2 R P, 2 R P) real um^2, a further discrepancy covariance in interleaved real coordinates (or None).
    """
    y, design, offset = np.asarray(y), np.asarray(design), np.asarray(offset)
    if y.ndim != 2 or design.shape != (*y.shape, 2) or offset.shape != y.shape:
        raise ValueError(
            f"need y (R, P), design (R, P, 2), offset (R, P); got {y.shape}, {design.shape}, {offset.shape}"
        )
    G = to_real_design(design.reshape(-1, 2))  # (2RP, 4)
    r = _real((y - offset).ravel())
    # noise: sensor scatter per record plus the shared discrepancy delta (through the same A)
    S = 0.5 * prior.sigma_e_um**2 * np.eye(G.shape[0]) + 0.5 * prior.tau_gmm**2 * G @ G.T
    if extra_cov is not None:
        S = S + extra_cov
    logw, means, covs = [], [], []
    for comp in product((0, 1), repeat=2):
        var = np.repeat([prior.s1_gmm**2 if c else prior.s0_gmm**2 for c in comp], 2) * 0.5  # per real part
        P = np.diag(var)
        cf = sla.cho_factor(S + G @ P @ G.T, lower=True)
        alpha = sla.cho_solve(cf, r)
        K = sla.cho_solve(cf, G @ P).T  # P G^T (S + G P G^T)^-1
        means.append(K @ r)
        covs.append(P - K @ G @ P)
        logdet = 2 * np.sum(np.log(np.diag(cf[0])))
        log_prior = sum(np.log(prior.p_loaded if c else 1 - prior.p_loaded) for c in comp)
        logw.append(log_prior - 0.5 * (r @ alpha + logdet))
    logw = np.array(logw)
    w = np.exp(logw - logw.max())
    w /= w.sum()
    means, covs = np.array(means), np.array(covs)
    comp = rng.choice(len(w), size=n_draws, p=w)
    z = rng.standard_normal((n_draws, 4))
    L = np.linalg.cholesky(covs + 1e-12 * np.eye(4))
    u = means[comp] + np.einsum("nij,nj->ni", L[comp], z)
    return Posterior(w, means, covs, u[:, 0::2] + 1j * u[:, 1::2])
