"""Exact static posterior of the two complex unbalances of one condition (linear-Gaussian mixture).

Observation model for the records r = 1..R of a condition (speed s_r), complex micrometres:

    y_r = m_{s_r} + A_{s_r} (U + delta) + e_r,     e_r ~ CN(0, sigma_e^2 I_4),   delta ~ CN(0, diag(tau_1^2, tau_2^2))

A_s (4 x 2, um per g mm) the influence matrix at speed s, m_s the baseline (and offset) response,
sigma_e the sensor noise (record-to-record scatter), delta the model discrepancy: an equivalent
unbalance offset of the mounting, shared by both speeds and all repeats of the condition (the ICM's
error on this rig is such a per-condition term, see docs/rig.md). Prior per disk d, independently, a
scale mixture of K circular Gaussians:

    U_d ~ sum_k w_k CN(0, s_k^2)     (default K = 2: (1 - pi) CN(0, s0^2) + pi CN(0, s1^2), an "unloaded"
                                      narrow and a "loaded" broad component)

and, given disk d's component k, tau_d^2 = tau^2 + b^2 s_k^2 (b = `tau_slope`, default 0: a discrepancy
that grows with the disk's unbalance, as an influence-matrix error does). With `p_out` > 0 the
discrepancy is heavy-tailed: with probability p_out the condition's delta takes tau_out in place of
tau (one class per condition). So the posterior is a mixture of K^2 (or 2 K^2) Gaussians, each exact
by Gaussian conditioning. Everything is
done in real coordinates u = [Re U1, Im U1, Re U2, Im U2] (a circular CN(0, v) has variance v/2 per
part), with Cholesky solves. P(loaded) = P(|U_d| >= 6 g mm | y) and the 95 % region per disk (the
highest-density region of the disk's marginal mixture) come from draws of the exact mixture.
The point estimate (`Posterior.estimate`) is the posterior mean, or with `point = "median"` per disk the
posterior median of |U_d| (the Bayes rule for the absolute magnitude error) at the posterior mean's angle.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np
import scipy.linalg as sla

from .scoring import LOADED_GMM

__all__ = ["POINT_RULES", "PriorSettings", "Posterior", "to_real_design", "condition_posterior"]


POINT_RULES = ("mean", "median")


@dataclass(frozen=True)
class PriorSettings:
    """Mixture prior per disk and discrepancy. sigma_e [um]; tau [g mm]; s0, s1 [g mm] and p_loaded: the
    two-component prior, used unless `scales_gmm` and `weights` give a K-component one (g mm, summing to 1);
    tau_slope [-]: b in tau_k^2 = tau^2 + b^2 s_k^2; p_out, tau_out [g mm]: the discrepancy's outlier class
    (probability and sd, tau_out replacing tau); point: the point-estimate rule (POINT_RULES)."""

    sigma_e_um: float
    tau_gmm: float
    s0_gmm: float = 3.0
    s1_gmm: float = 30.0
    p_loaded: float = 0.5
    scales_gmm: tuple[float, ...] = ()
    weights: tuple[float, ...] = ()
    tau_slope: float = 0.0
    p_out: float = 0.0
    tau_out_gmm: float = 0.0
    point: str = "mean"

    def __post_init__(self) -> None:
        for k in ("sigma_e_um", "s0_gmm", "s1_gmm"):
            if not np.isfinite(getattr(self, k)) or getattr(self, k) <= 0:
                raise ValueError(f"{k} must be finite and > 0, got {getattr(self, k)}")
        for k in ("tau_gmm", "tau_slope", "tau_out_gmm"):
            if not np.isfinite(getattr(self, k)) or getattr(self, k) < 0:
                raise ValueError(f"{k} must be finite and >= 0, got {getattr(self, k)}")
        if not 0.0 < self.p_loaded < 1.0:
            raise ValueError(f"p_loaded must be in (0, 1), got {self.p_loaded}")
        s, w = np.asarray(self.scales_gmm, dtype=float), np.asarray(self.weights, dtype=float)
        if s.shape != w.shape or (s.size and (not np.all(np.isfinite(s)) or np.any(s <= 0))):
            raise ValueError(f"scales_gmm must be finite, > 0 and as many as weights, got {self.scales_gmm}, "
                             f"{self.weights}")
        if w.size and (np.any(w <= 0) or abs(w.sum() - 1.0) > 1e-9):
            raise ValueError(f"weights must be > 0 and sum to 1, got {self.weights}")
        if not 0.0 <= self.p_out < 1.0:
            raise ValueError(f"p_out must be in [0, 1), got {self.p_out}")
        if self.point not in POINT_RULES:
            raise ValueError(f"point must be one of {POINT_RULES}, got {self.point!r}")

    def components(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-disk prior (scales (K,) g mm, weights (K,)): the K-component one if given, else the two-component."""
        if self.scales_gmm:
            return np.asarray(self.scales_gmm, dtype=float), np.asarray(self.weights, dtype=float)
        return np.array([self.s0_gmm, self.s1_gmm]), np.array([1 - self.p_loaded, self.p_loaded])


@dataclass(frozen=True)
class Posterior:
    """Mixture posterior: weights (K,), means (K, 4) and covariances (K, 4, 4) in real coordinates,
    g mm; `mean` (2,) complex g mm; `p_loaded` (2,); `draws` (n, 2) complex g mm; point: the rule of
    `estimate` (POINT_RULES)."""

    weights: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    draws: np.ndarray
    point: str = "mean"

    @property
    def mean(self) -> np.ndarray:
        m = self.weights @ self.means
        return m[0::2] + 1j * m[1::2]

    @property
    def estimate(self) -> np.ndarray:
        """The point estimate (2,) complex g mm: the mean, or (point "median") the median of |U_d| at the
        mean's angle, which minimises the posterior expected absolute magnitude error."""
        if self.point == "mean":
            return self.mean
        return np.median(np.abs(self.draws), axis=0) * np.exp(1j * np.angle(self.mean))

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
            parts[0].point,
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
        """Disk d's marginal mixture density at pts (n, 2) [Re, Im] g mm, per g mm^2 (all components at once:
        each 2 x 2 covariance by its Cholesky factor, l11 l22 its square-root determinant)."""
        sl = slice(2 * d, 2 * d + 2)
        c = self.covs[:, sl, sl]
        l11 = np.sqrt(c[:, 0, 0])
        l21 = c[:, 1, 0] / l11
        l22 = np.sqrt(c[:, 1, 1] - l21**2)
        x = pts[None, :, :] - self.means[:, None, sl]  # (K, n, 2)
        z1 = x[..., 0] / l11[:, None]
        z2 = (x[..., 1] - l21[:, None] * z1) / l22[:, None]
        norm = self.weights / (2 * np.pi * l11 * l22)
        return norm @ np.exp(-0.5 * (z1**2 + z2**2))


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
    # noise: sensor scatter per record (plus a further discrepancy); the shared delta enters per component
    S0 = 0.5 * prior.sigma_e_um**2 * np.eye(G.shape[0])
    if extra_cov is not None:
        S0 = S0 + extra_cov
    scales, weights = prior.components()
    classes = [(1.0 - prior.p_out, prior.tau_gmm)] + ([(prior.p_out, prior.tau_out_gmm)] if prior.p_out > 0 else [])
    logw, means, covs = [], [], []
    for (p_class, tau), *comp in product(classes, range(scales.size), range(scales.size)):
        tau2 = tau**2 + prior.tau_slope**2 * scales[comp] ** 2  # (2,) g mm^2, delta's variance per disk
        P = np.diag(np.repeat(scales[comp] ** 2, 2) * 0.5)  # prior covariance per real part
        T = np.diag(np.repeat(tau2, 2) * 0.5)  # delta's covariance, through the same A
        cf = sla.cho_factor(S0 + G @ (P + T) @ G.T, lower=True)
        alpha = sla.cho_solve(cf, r)
        K = sla.cho_solve(cf, G @ P).T  # P G^T (S + G P G^T)^-1, S = S0 + G T G^T
        means.append(K @ r)
        covs.append(P - K @ G @ P)
        logdet = 2 * np.sum(np.log(np.diag(cf[0])))
        logw.append(np.log(p_class) + np.sum(np.log(weights[comp])) - 0.5 * (r @ alpha + logdet))
    logw = np.array(logw)
    w = np.exp(logw - logw.max())
    w /= w.sum()
    means, covs = np.array(means), np.array(covs)
    comp = rng.choice(len(w), size=n_draws, p=w)
    z = rng.standard_normal((n_draws, 4))
    L = np.linalg.cholesky(covs + 1e-12 * np.eye(4))
    u = means[comp] + np.einsum("nij,nj->ni", L[comp], z)
    return Posterior(w, means, covs, u[:, 0::2] + 1j * u[:, 1::2], prior.point)
