"""The influence-coefficient method (ICM), as the data's source defines it: the comparator.

Per dwell speed s, from the balanced baseline V0 and one trial run per balancing plane (A007: 48 g mm
at 0 deg on disk 1; A015: 48 g mm at 0 deg on disk 2), each the complex mean of its repeats:

    A_s[:, j] = (V_j,s - V0_s) / W_j            (4 probes x 2 planes, um per g mm)

For each record r at speed s the added unbalance solves A_s U_r = V_r - V0_s in least squares
(numpy lstsq, no regularisation); a condition's estimate is the complex mean of its records' U_r
over both speeds and all repeats. Source: M-Nouioua/rk4-rotor-unbalance-estimation, estimation/icm.py
and its README (condition-level ICM figures: RMSE 8.81 g mm, MAE 6.46 g mm, localisation 51.2 %).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dataset import SPEEDS, RigRecords

__all__ = ["CALIBRATION_CONDITIONS", "TRIAL_RUNS", "InfluenceMatrices", "fit_icm", "icm_estimates"]

TRIAL_RUNS = ("A007", "A015")
"""The trial-mass conditions on disk 1 and disk 2 (one per balancing plane)."""
CALIBRATION_CONDITIONS = ("BASE", *TRIAL_RUNS)
"""What the ICM (and the primary calibration) may use; the other labelled conditions are scored."""


@dataclass(frozen=True)
class InfluenceMatrices:
    """Per-speed ICM model. A: {speed: (4, 2) complex um per g mm}; V0: {speed: (4,) complex um}."""

    A: dict
    V0: dict

    def condition_number(self, speed: str) -> float:
        """2-norm condition number of A at one speed (how ill-posed the two-plane inverse is)."""
        return float(np.linalg.cond(self.A[speed]))


def fit_icm(rec: RigRecords, baseline: str = "BASE", trials: tuple[str, ...] = TRIAL_RUNS) -> InfluenceMatrices:
    """Influence matrices from the baseline and trial conditions (their applied unbalance is the trial mass)."""
    A, V0 = {}, {}
    trial_u = rec.condition_unbalance(list(trials))  # (planes, 2) complex g mm
    for j, t in enumerate(trials):
        others = np.delete(trial_u[j], j)
        if trial_u[j, j] == 0 or np.any(others != 0):
            raise ValueError(f"trial run {t!r} must load plane {j + 1} only, got {trial_u[j]} g mm")
    for s in SPEEDS:
        V0[s] = rec.mean_x1(baseline, s)
        A[s] = np.stack([(rec.mean_x1(t, s) - V0[s]) / trial_u[j, j] for j, t in enumerate(trials)], axis=1)
    return InfluenceMatrices(A, V0)


def icm_estimates(model: InfluenceMatrices, rec: RigRecords, conditions: list[str]) -> np.ndarray:
    """Condition-level ICM estimates (len(conditions), 2) complex g mm: per-record least squares,
    complex-averaged over each condition's records (both speeds)."""
    out = np.empty((len(conditions), 2), dtype=complex)
    for k, c in enumerate(conditions):
        per_record = []
        for r in rec.rows(c):
            s = rec.speed[r]
            u, *_ = np.linalg.lstsq(model.A[s], rec.x1[r] - model.V0[s], rcond=None)
            per_record.append(u)
        out[k] = np.mean(per_record, axis=0)
    return out
