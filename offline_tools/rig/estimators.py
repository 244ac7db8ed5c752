"""Condition-level Bayesian estimators on the rig: the physics-calibrated one and the data-driven variant.

Both give each condition the exact static posterior of `posterior.condition_posterior`; they differ
in where the influence matrices A_s, the baseline m_s and the discrepancy come from:

- primary (`physics_influence`): A_s = H_s(theta) of the physics model at the DRAM posterior median,
  m_s the mean BASE 1X, tau and sigma_d from the same calibration (BASE + A007 + A015 only). The
  response-space discrepancy sigma_d is shared by the repeats at one speed.
- cv (`affine_influence`): per speed, an affine least-squares fit y = m_s + A_s U over all records
  of the training conditions (the data-driven estimators' information); tau by moments of the
  training conditions' residual offsets in unbalance units (minus the sensor-noise share).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .calibration import same_speed_block, sensor_noise_um
from .dataset import SPEEDS, RigRecords
from .posterior import Posterior, PriorSettings, condition_posterior

__all__ = ["InfluenceModel", "physics_influence", "affine_influence", "diagnose_conditions", "least_squares_estimates"]


@dataclass(frozen=True)
class InfluenceModel:
    """A: {speed: (4, 2) complex um per g mm}; m: {speed: (4,) complex um}; prior settings;
    sigma_d_um: response-space discrepancy shared by a condition's repeats at one speed (0: none)."""

    A: dict
    m: dict
    prior: PriorSettings
    sigma_d_um: float = 0.0


def physics_influence(H: np.ndarray, rec: RigRecords, tau_gmm: float, sigma_d_um: float, **prior) -> InfluenceModel:
    """Primary: H (speeds, 4, 2) from the calibrated physics model; baseline BASE; sensor noise from the
    repeats of BASE, A007, A015."""
    sigma_e = sensor_noise_um(rec, ["BASE", "A007", "A015"])
    return InfluenceModel(
        {s: H[k] for k, s in enumerate(SPEEDS)},
        {s: rec.mean_x1("BASE", s) for s in SPEEDS},
        PriorSettings(sigma_e_um=sigma_e, tau_gmm=tau_gmm, **prior),
        sigma_d_um,
    )


def affine_influence(rec: RigRecords, train: list[str], **prior) -> InfluenceModel:
    """Data-driven: per-speed affine least squares on the training conditions' records."""
    A, m, offsets = {}, {}, []
    u_of = dict(zip(train, rec.condition_unbalance(train), strict=True))
    for s in SPEEDS:
        rows = np.concatenate([rec.rows(c, s) for c in train])
        X = np.column_stack([np.ones(rows.size), np.array([u_of[str(rec.condition[r])] for r in rows])])
        coef, *_ = np.linalg.lstsq(X, rec.x1[rows], rcond=None)  # (3, 4)
        m[s], A[s] = coef[0], coef[1:].T
    # residual offsets per condition in unbalance units (both speeds stacked), by least squares through A
    G = np.concatenate([A[s] for s in SPEEDS])
    sigma_e = sensor_noise_um(rec, train)
    for c in train:
        r = np.concatenate([rec.mean_x1(c, s) - m[s] - A[s] @ u_of[c] for s in SPEEDS])
        d, *_ = np.linalg.lstsq(G, r, rcond=None)
        offsets.append(d)
    # noise in a least-squares offset from 3-repeat means: E|d_k|^2 = sigma_e^2 / 3 [(G^H G)^-1]_kk, and
    # trace (G^H G)^-1 = sum 1 / s_i^2 over G's singular values; per disk, the mean of the two
    noise_share = sigma_e**2 / 3 * float(np.sum(np.linalg.svd(G, compute_uv=False) ** -2.0)) / 2
    tau2 = max(float(np.mean(np.abs(np.array(offsets)) ** 2)) - noise_share, 1e-6)
    return InfluenceModel(A, m, PriorSettings(sigma_e_um=sigma_e, tau_gmm=float(np.sqrt(tau2)), **prior))


def diagnose_conditions(
    model: InfluenceModel | list[InfluenceModel],
    rec: RigRecords,
    conditions: list[str],
    rng: np.random.Generator,
    n_draws: int = 4000,
) -> list[Posterior]:
    """The static posterior of every condition from all of its records. A list of models (one per
    posterior draw of calibrated parameters) gives each condition their equal-weight mixture, so the
    calibration's uncertainty reaches the unbalance (the calibration data alone set the parameters)."""
    if isinstance(model, list):
        per = max(n_draws // len(model), 1)
        parts = [diagnose_conditions(m, rec, conditions, rng, per) for m in model]
        return [Posterior.pool([p[k] for p in parts]) for k in range(len(conditions))]
    out = []
    for c in conditions:
        idx = rec.rows(c)
        design = np.stack([model.A[s] for s in rec.speed[idx]])
        offset = np.stack([model.m[s] for s in rec.speed[idx]])
        extra = None
        if model.sigma_d_um > 0:
            s_idx = np.array([SPEEDS.index(s) for s in rec.speed[idx]])
            extra = 0.5 * model.sigma_d_um**2 * same_speed_block(s_idx, design.shape[1])
        out.append(condition_posterior(rec.x1[idx], design, offset, model.prior, rng, n_draws, extra_cov=extra))
    return out


def least_squares_estimates(model: InfluenceModel, rec: RigRecords, conditions: list[str]) -> np.ndarray:
    """Reference without prior or discrepancy: per condition, least squares of all its records through the
    model's A_s and m_s, (len(conditions), 2) complex g mm (the affine model's plain point estimate)."""
    out = np.empty((len(conditions), 2), dtype=complex)
    for k, c in enumerate(conditions):
        idx = rec.rows(c)
        G = np.concatenate([model.A[s] for s in rec.speed[idx]])
        r = np.concatenate([rec.x1[i] - model.m[rec.speed[i]] for i in idx])
        out[k] = np.linalg.lstsq(G, r, rcond=None)[0]
    return out
