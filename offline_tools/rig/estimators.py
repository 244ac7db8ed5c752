"""Condition-level Bayesian estimators on the rig: the physics-calibrated one and the data-driven variant.

Both give each condition the exact static posterior of `posterior.condition_posterior`; they differ
in where the influence matrices A_s, the baseline m_s and the discrepancy come from:

- primary (`linear_discrepancy_influence`): A_s = H_s(theta) + E_s, the physics model's influence
  matrices at a stage-2 draw plus a discrepancy linear in the unbalance, E_s drawn from its posterior
  given the trial runs (stage 2's response-space term d_js = E_s u_j: docs/rig/primary_discrepancy_protocol.md);
  m_s the mean BASE 1X, tau from the same calibration (BASE + A007 + A015 only).
- primary as it was (`physics_influence`): A_s = H_s(theta), and the response-space discrepancy
  sigma_d added to every condition's response, shared by its repeats at one speed.
- cv (`affine_influence`): per speed, an affine least-squares fit y = m_s + A_s U over all records
  of the training conditions (the data-driven estimators' information); tau by moments of the
  training conditions' residual offsets in unbalance units (minus the sensor-noise share); optionally
  growing with the disk's unbalance and with a response-space term (`DISCREPANCIES`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg as sla
from scipy.linalg import solve_triangular
from scipy.optimize import nnls

from .calibration import same_speed_block, sensor_noise_um
from .dataset import SPEEDS, RigRecords
from .drift import OffsetDrift, condition_time_h, fit_drift
from .icm import TRIAL_RUNS
from .posterior import Posterior, PriorSettings, condition_posterior, to_real_design

__all__ = [
    "DISCREPANCIES",
    "InfluenceModel",
    "physics_influence",
    "linear_discrepancy_influence",
    "affine_influence",
    "diagnose_conditions",
    "least_squares_estimates",
    "tail_classes",
]


@dataclass(frozen=True)
class InfluenceModel:
    """A: {speed: (4, 2) complex um per g mm}; m: {speed: (4,) complex um}; prior settings;
    sigma_d_um: response-space discrepancy shared by a condition's repeats at one speed (0: none); drift: the
    discrepancy's drift in campaign time (None: none), whose prediction shifts each condition's offset."""

    A: dict
    m: dict
    prior: PriorSettings
    sigma_d_um: float = 0.0
    drift: OffsetDrift | None = None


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


def linear_discrepancy_influence(
    H: np.ndarray, rec: RigRecords, tau_gmm: float, sigma_d_um: float, rng: np.random.Generator, k: int, **prior
) -> list[InfluenceModel]:
    """Primary: k models A_s = H_s + E_s, E_s drawn from its posterior given the trial runs (H (speeds, 4, 2)
    complex um per g mm at one stage-2 draw of theta; tau [g mm], sigma_d [um] from the same draw).

    Stage 2's likelihood for trial run j (u_j loading disk j only) is y_r - V0_s = H_s (u_j + delta_j) + d_js + e_r;
    d_js = E_s u_j makes the response-space term a column of a discrepancy linear in the unbalance,
    E_s[:, j] ~ CN(0, sigma_d^2 / |u_j|^2 I_4). Conditioning d_j (both speeds) on the trial's records, with
    delta_j and e_r integrated out, gives its Gaussian posterior exactly (in interleaved real coordinates);
    the directions of the data that delta_j can explain stay uncertain there. As in stage 2, delta_j enters
    through H (not H + E: second order, but with E at 35 % of H the pooled coverage of E fell to 0.90 in
    tests/rig/test_linear_discrepancy.py's setting) and V0_s is taken as known (its noise, sigma_e^2 / 3 per
    channel, is shared by the records at one speed as d is, against sigma_d^2 ~ 2 um^2). The models carry delta's tau
    and no separate response-space term (sigma_d_um 0): E_s U is the discrepancy of every condition."""
    sigma_e = sensor_noise_um(rec, ["BASE", *TRIAL_RUNS])
    v0 = {s: rec.mean_x1("BASE", s) for s in SPEEDS}
    n_s, n_p = H.shape[0], H.shape[1]
    E = np.zeros((k, n_s, n_p, 2), dtype=complex)
    for j, t in enumerate(TRIAL_RUNS):
        u = rec.condition_unbalance([t])[0]  # (2,) complex g mm, disk j loaded only (icm.fit_icm checks it)
        idx = rec.rows(t)
        s_idx = np.array([SPEEDS.index(s) for s in rec.speed[idx]])
        G = to_real_design(H[s_idx].reshape(-1, 2))  # (2 R P, 4): delta_j through H at each record's speed
        resid = np.concatenate([rec.x1[i] - v0[rec.speed[i]] - H[s_idx[m]] @ u for m, i in enumerate(idx)])
        r = np.column_stack([resid.real, resid.imag]).ravel()
        # M maps d_j = (d_j,s per speed, 2 P reals each) to the records' coordinates
        M = np.zeros((r.size, 2 * n_p * n_s))
        for m, si in enumerate(s_idx):
            M[2 * n_p * m : 2 * n_p * (m + 1), 2 * n_p * si : 2 * n_p * (si + 1)] = np.eye(2 * n_p)
        var_d = 0.5 * sigma_d_um**2  # per real coordinate
        S = 0.5 * sigma_e**2 * np.eye(r.size) + 0.5 * tau_gmm**2 * G @ G.T + var_d * M @ M.T
        cf = sla.cho_factor(S, lower=True)
        K = var_d * sla.cho_solve(cf, M).T  # Sigma_d M^T S^-1
        mean = K @ r
        cov = var_d * np.eye(M.shape[1]) - K @ M * var_d
        L = np.linalg.cholesky(0.5 * (cov + cov.T) + 1e-12 * var_d * np.eye(cov.shape[0]))
        d = mean + rng.standard_normal((k, mean.size)) @ L.T  # (k, 2 P S) real
        E[:, :, :, j] = (d[:, 0::2] + 1j * d[:, 1::2]).reshape(k, n_s, n_p) / u[j]
    settings = PriorSettings(sigma_e_um=sigma_e, tau_gmm=tau_gmm, **prior)
    return [InfluenceModel({s: H[i] + E[m, i] for i, s in enumerate(SPEEDS)}, v0, settings, 0.0) for m in range(k)]


DISCREPANCIES = ("const", "slope", "const+d", "slope+d", "tails", "slope+tails", "drift")
"""Discrepancy forms of the affine model: delta's sd constant or growing with the disk's unbalance, with or
without a response-space term d per speed, heavy-tailed (a two-class scale mixture per condition), or a
drift in campaign time (drift.py) (docs/rig/cv_selection_protocol.md)."""


def affine_influence(
    rec: RigRecords, train: list[str], discrepancy: str = "const", prior: dict | None = None
) -> InfluenceModel:
    """Data-driven: per-speed affine least squares on the training conditions' records, the discrepancy
    (form `discrepancy`, DISCREPANCIES) by moments of their residuals; prior: further PriorSettings fields
    (prior scales, weights, point rule)."""
    if discrepancy not in DISCREPANCIES:
        raise ValueError(f"discrepancy must be one of {DISCREPANCIES}, got {discrepancy!r}")
    A, m = {}, {}
    u_true = rec.condition_unbalance(train)  # (C, 2) complex g mm
    u_of = dict(zip(train, u_true, strict=True))
    for s in SPEEDS:
        rows = np.concatenate([rec.rows(c, s) for c in train])
        X = np.column_stack([np.ones(rows.size), np.array([u_of[str(rec.condition[r])] for r in rows])])
        coef, *_ = np.linalg.lstsq(X, rec.x1[rows], rcond=None)  # (3, 4)
        m[s], A[s] = coef[0], coef[1:].T
    # residual of each training condition's 3-repeat means (both speeds stacked, (8,) complex um): its part in
    # A's span as an offset in unbalance units (least squares through G), the rest outside it
    G = np.concatenate([A[s] for s in SPEEDS])
    sigma_e = sensor_noise_um(rec, train)
    res = np.array([np.concatenate([rec.mean_x1(c, s) - m[s] - A[s] @ u_of[c] for s in SPEEDS]) for c in train])
    offsets = np.linalg.lstsq(G, res.T, rcond=None)[0].T  # (C, 2) complex g mm
    outside = res - offsets @ G.T
    # the noise in the 3-repeat means, sigma_e^2 / 3 per complex channel, plus d's sigma_d^2 where modelled;
    # outside A's span it has 8 - 2 complex dimensions, inside it E|offset_k|^2 = v [(G^H G)^-1]_kk
    sigma_d = 0.0
    if discrepancy.endswith("+d"):
        sigma_d = np.sqrt(max(float(np.mean(np.sum(np.abs(outside) ** 2, axis=1))) / 6 - sigma_e**2 / 3, 0.0))
    # diag (G^H G)^-1 = row norms^2 of R^-1 for G = Q R (a triangular solve, no explicit inverse)
    r_inv = solve_triangular(np.linalg.qr(G, mode="r"), np.eye(2))
    gram_inv = np.sum(np.abs(r_inv) ** 2, axis=1)  # (2,) (g mm / um)^2
    noise_share = (sigma_e**2 / 3 + sigma_d**2) * gram_inv  # (2,) g mm^2 per disk
    excess = np.abs(offsets) ** 2 - noise_share  # (C, 2) g mm^2
    tau_slope, tails, bulk = 0.0, {}, np.ones(len(train))
    if discrepancy.endswith("tails"):
        # the outlier class first (with the noise share alone besides tau_j^2), so that it does not set the rest
        eps, tau2, tau_o2, bulk = tail_classes(np.abs(offsets) ** 2, np.broadcast_to(noise_share, offsets.shape))
        tails = {"p_out": eps, "tau_out_gmm": float(np.sqrt(tau_o2))}
    if discrepancy.startswith("slope"):
        # E excess = tau0^2 + b^2 |U|^2 per disk-point, both coefficients >= 0 (weighted by the bulk class)
        w = np.sqrt(np.repeat(bulk, 2))
        X = np.column_stack([np.ones(excess.size), np.abs(u_true).ravel() ** 2])
        (t0, b2), _ = nnls(X * w[:, None], excess.ravel() * w)
        tau2, tau_slope = max(t0, 1e-6), float(np.sqrt(b2))
    elif not tails:
        # (as before: the mean over disks of the noise share, identical in the mean over disk-points)
        tau2 = max(float(np.mean(excess)), 1e-6)
    drift = None
    if discrepancy == "drift":
        drift = fit_drift(np.array([condition_time_h(rec, c) for c in train]), offsets, noise_share)
        tau2 = drift.tau_w**2  # the white part; diagnose_conditions adds the drift's predictive variance
    settings = PriorSettings(sigma_e_um=sigma_e, tau_gmm=float(np.sqrt(tau2)), tau_slope=tau_slope, **tails,
                             **(prior or {}))
    return InfluenceModel(A, m, settings, float(sigma_d), drift)


def tail_classes(d2: np.ndarray, known: np.ndarray, iterations: int = 300) -> tuple[float, float, float, np.ndarray]:
    """EM for a two-class scale mixture of the conditions' offsets: offset_ck ~ CN(0, tau_j^2 + known_ck) for
    the condition's class j (bulk b with probability 1 - eps, outlier o with eps). d2, known: (C, 2) g mm^2,
    the squared offsets and their variance besides tau_j^2. Returns (eps, tau_b^2, tau_o^2, (C,) each
    condition's probability of the bulk class), tau_o >= tau_b; tau_j^2 by the responsibility-weighted moment
    step (exact where `known` is constant)."""
    d2, known = np.asarray(d2, dtype=float), np.asarray(known, dtype=float)
    if d2.shape != known.shape or d2.ndim != 2 or d2.shape[0] < 2:
        raise ValueError(f"tail_classes needs (C >= 2, K) squared offsets and variances, got {d2.shape}, {known.shape}")
    floor = 1e-2
    t = np.maximum(np.array([np.median(d2 - known), np.mean(d2 - known) * 4]), floor)  # (bulk, outlier) start
    eps = 0.1
    for _ in range(iterations):
        v = t[None, None, :] + known[:, :, None]  # (C, K, 2)
        ll = np.sum(-np.log(np.pi * v) - d2[:, :, None] / v, axis=1) + np.log([1 - eps, eps])[None, :]  # (C, 2)
        r = np.exp(ll - ll.max(axis=1, keepdims=True))
        r /= r.sum(axis=1, keepdims=True)
        eps = float(np.clip(r[:, 1].mean(), 1e-3, 0.5))
        t = np.maximum((r.T @ np.sum(d2 - known, axis=1)) / (d2.shape[1] * r.sum(axis=0) + 1e-12), floor)
    if t[1] < t[0]:
        t, eps, r = t[::-1], 1 - eps, r[:, ::-1]
    return eps, float(t[0]), float(t[1]), r[:, 0]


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
        prior = model.prior
        if model.drift is not None:  # the drift's prediction at the condition's time: a known offset and its variance
            mu, v = model.drift.predict(condition_time_h(rec, c))
            offset = offset + design @ mu
            prior = replace(prior, tau_gmm=float(np.sqrt(np.mean(v) + model.drift.tau_w**2)))
        extra = None
        if model.sigma_d_um > 0:
            s_idx = np.array([SPEEDS.index(s) for s in rec.speed[idx]])
            extra = 0.5 * model.sigma_d_um**2 * same_speed_block(s_idx, design.shape[1])
        out.append(condition_posterior(rec.x1[idx], design, offset, prior, rng, n_draws, extra_cov=extra))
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
