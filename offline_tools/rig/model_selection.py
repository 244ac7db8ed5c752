"""The cv variant's candidate models and their selection by an inner cross-validation on training folds only.

The protocol, fixed before any candidate was scored: docs/rig/cv_selection_protocol.md. Every candidate is
the per-speed affine least-squares model of `estimators.affine_influence` with one prior per disk
(`PRIORS`), one discrepancy form (`estimators.DISCREPANCIES`) and one point-estimate rule
(`posterior.POINT_RULES`). `select_candidate` runs an inner grouped k-fold cross-validation by condition
over the given training conditions alone and picks the candidate with the lowest inner magnitude MAE
among those whose inner 95 % coverage is >= 0.90 and inner cross-talk <= 6 g mm (else the one with the
highest coverage). The outer test conditions never enter it.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np

from .dataset import RigRecords, grouped_folds
from .estimators import DISCREPANCIES, InfluenceModel, affine_influence, diagnose_conditions
from .icm import CALIBRATION_CONDITIONS
from .posterior import POINT_RULES, Posterior
from .scoring import score

__all__ = [
    "EB_SCALES_GMM",
    "PRIORS",
    "Candidate",
    "CANDIDATES",
    "eb_weights",
    "fit_candidate",
    "posterior_scores",
    "select_candidate",
]

EB_SCALES_GMM = (3.0, 6.0, 12.0, 24.0, 48.0, 96.0)
"""Scales of the scale-mixture priors, g mm: the smallest trial mass, then octaves past the campaign's 60."""
PRIORS = {
    "two": {},  # 0.5 CN(0, 3^2) + 0.5 CN(0, 30^2), PriorSettings' defaults
    "logscale": {"scales_gmm": EB_SCALES_GMM, "weights": (0.5, 0.1, 0.1, 0.1, 0.1, 0.1)},
    "eb": None,  # EB_SCALES_GMM with weights fitted to the training conditions' unbalance (eb_weights)
}
MIN_COVERAGE = 0.90
MAX_CROSSTALK_GMM = 6.0


@dataclass(frozen=True)
class Candidate:
    """One model form: prior (PRIORS key), discrepancy (DISCREPANCIES), point rule (POINT_RULES)."""

    prior: str
    discrepancy: str
    point: str

    @property
    def name(self) -> str:
        return f"{self.prior}/{self.discrepancy}/{self.point}"


CANDIDATES = tuple(Candidate(*c) for c in product(PRIORS, DISCREPANCIES, POINT_RULES))


def eb_weights(u_true: np.ndarray, scales_gmm=EB_SCALES_GMM, iterations: int = 200) -> tuple[float, ...]:
    """Empirical-Bayes weights of the circular scale mixture sum_k w_k CN(0, s_k^2) for the disk-points'
    unbalance u_true (any shape, complex g mm): EM for the MAP with one pseudo-count per scale (a
    Dirichlet(2) prior), so no scale gets weight 0."""
    u2 = np.abs(np.asarray(u_true, dtype=complex)).ravel() ** 2
    s2 = np.asarray(scales_gmm, dtype=float) ** 2
    if u2.size == 0 or not np.all(np.isfinite(u2)):
        raise ValueError("eb_weights needs finite unbalances of at least one disk-point")
    log_dens = -np.log(np.pi * s2)[None, :] - u2[:, None] / s2[None, :]  # (n, K), log CN(u; 0, s^2)
    w = np.full(s2.size, 1.0 / s2.size)
    for _ in range(iterations):
        lr = np.log(w)[None, :] + log_dens
        r = np.exp(lr - lr.max(axis=1, keepdims=True))
        r /= r.sum(axis=1, keepdims=True)
        w = (r.sum(axis=0) + 1.0) / (u2.size + s2.size)
    return tuple(float(x) for x in w)


def fit_candidate(rec: RigRecords, train: list[str], cand: Candidate) -> InfluenceModel:
    """The candidate's affine model fitted on the training conditions alone."""
    prior = PRIORS[cand.prior]
    if prior is None:
        prior = {"scales_gmm": EB_SCALES_GMM, "weights": eb_weights(rec.condition_unbalance(train))}
    return affine_influence(rec, train, cand.discrepancy, {**prior, "point": cand.point})


def posterior_scores(posts: list[Posterior], u_true: np.ndarray) -> dict:
    """`scoring.score` of posteriors: their point estimates, P(loaded) calls, 95 % regions' coverage."""
    return score(
        u_true,
        np.array([p.estimate for p in posts]),
        np.array([p.p_loaded for p in posts]),
        np.array([p.covers(u) for p, u in zip(posts, u_true, strict=True)]),
    )


def _qualifies(s: dict) -> bool:
    # no unloaded disk-point among the inner test conditions (cross-talk nan): no cross-talk to keep down
    return s["coverage_95"] >= MIN_COVERAGE and not s["crosstalk_gmm"] > MAX_CROSSTALK_GMM


def select_candidate(
    rec: RigRecords,
    train: list[str],
    fold_rng: np.random.Generator,
    rng: np.random.Generator,
    k: int = 5,
    n_draws: int = 2000,
    candidates: tuple[Candidate, ...] = CANDIDATES,
) -> tuple[Candidate, dict]:
    """Inner grouped k-fold cross-validation over `train` only (folds from fold_rng, posterior draws from
    rng): returns the selected candidate and {candidate name: inner scores}."""
    folds = grouped_folds(train, min(k, len(train)), fold_rng)
    posts: dict = {c.name: {} for c in candidates}
    for f in folds:
        inner_train = [c for c in train if c not in f]
        test = [c for c in f if c not in CALIBRATION_CONDITIONS]
        if not test:
            continue
        for cand in candidates:
            model = fit_candidate(rec, inner_train, cand)
            posts[cand.name].update(zip(test, diagnose_conditions(model, rec, test, rng, n_draws), strict=True))
    scored = sorted(posts[candidates[0].name])
    u_true = rec.condition_unbalance(scored)
    table = {c.name: posterior_scores([posts[c.name][x] for x in scored], u_true) for c in candidates}
    ok = [c for c in candidates if _qualifies(table[c.name])]
    if ok:
        best = min(ok, key=lambda c: table[c.name]["mae_gmm"])
    else:
        best = max(candidates, key=lambda c: table[c.name]["coverage_95"])
    return best, table
