"""Condition-level scores of two-plane unbalance estimates, as the data's source reports them.

Conventions (they reproduce the source's published ICM figures to the printed digits, see docs/rig.md):
- a disk-point is one disk of one condition; U_true, U_est are complex g mm;
- magnitude MAE / RMSE of |U_est| - |U_true| over loaded disk-points (|U_true| > 0);
- phase error |angle(U_est / U_true)| in degrees over disk-points with |U_true| >= 24 g mm;
- cross-talk: mean |U_est| over unloaded disk-points (U_true = 0);
- localisation: share of conditions whose two loaded/unloaded calls (|U| >= 6 g mm) are both right.
  (The file's `diskN_loaded` column uses > 6 g mm; the published 51.2 % uses >= 6, as here);
- ROC-AUC of a per-disk-point score (|U_est| or P(loaded)) for the label |U_true| >= 6;
- R2pred: R^2 of the magnitudes over loaded disk-points (the source's extrapolation score);
- coverage: share of disk-points whose true U lies in the estimate's 95 % region.
Cluster-bootstrap intervals resample conditions (the independent unit), never disk-points or records.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from sklearn.metrics import r2_score, roc_auc_score

__all__ = [
    "LOADED_GMM",
    "HIGH_GMM",
    "magnitude_errors",
    "phase_error_deg",
    "crosstalk",
    "localisation",
    "roc_auc",
    "r2pred",
    "score",
    "cluster_bootstrap",
]

LOADED_GMM = 6.0
"""Loaded/unloaded threshold, g mm (|U| >= 6 is loaded)."""
HIGH_GMM = 24.0
"""Phase errors are scored where |U_true| >= 24 g mm (below it the angle is noise-dominated)."""


def _check(u_true: np.ndarray, u_est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    u_true, u_est = np.asarray(u_true, dtype=complex), np.asarray(u_est, dtype=complex)
    if u_true.shape != u_est.shape or u_true.ndim != 2 or u_true.shape[1] != 2:
        raise ValueError(f"need U_true and U_est of shape (conditions, 2), got {u_true.shape}, {u_est.shape}")
    if not (np.all(np.isfinite(u_true)) and np.all(np.isfinite(u_est))):
        raise ValueError("U_true and U_est must be finite (blind conditions cannot be scored)")
    return u_true, u_est


def magnitude_errors(u_true: np.ndarray, u_est: np.ndarray) -> tuple[float, float]:
    """(MAE, RMSE) of the magnitude, g mm, over loaded disk-points. Inputs (m, 2) complex g mm."""
    u_true, u_est = _check(u_true, u_est)
    m = np.abs(u_true) > 0
    e = np.abs(u_est[m]) - np.abs(u_true[m])
    return float(np.mean(np.abs(e))), float(np.sqrt(np.mean(e**2)))


def phase_error_deg(u_true: np.ndarray, u_est: np.ndarray, min_gmm: float = HIGH_GMM) -> float:
    """Mean absolute phase error, degrees, over disk-points with |U_true| >= min_gmm."""
    u_true, u_est = _check(u_true, u_est)
    m = np.abs(u_true) >= min_gmm
    return float(np.mean(np.degrees(np.abs(np.angle(u_est[m] / u_true[m]))))) if m.any() else float("nan")


def crosstalk(u_true: np.ndarray, u_est: np.ndarray) -> float:
    """Mean |U_est|, g mm, over unloaded disk-points (U_true = 0)."""
    u_true, u_est = _check(u_true, u_est)
    m = u_true == 0
    return float(np.mean(np.abs(u_est[m]))) if m.any() else float("nan")


def localisation(u_true: np.ndarray, loaded_call: np.ndarray) -> float:
    """Share of conditions with both disks' loaded calls right. loaded_call: (m, 2) bool."""
    truth = np.abs(np.asarray(u_true)) >= LOADED_GMM
    return float(np.mean(np.all(truth == np.asarray(loaded_call, dtype=bool), axis=1)))


def roc_auc(u_true: np.ndarray, score_loaded: np.ndarray) -> float:
    """ROC-AUC of a per-disk-point score (m, 2) for the label |U_true| >= 6 g mm."""
    truth = (np.abs(np.asarray(u_true)) >= LOADED_GMM).ravel()
    if truth.all() or not truth.any():
        return float("nan")
    return float(roc_auc_score(truth, np.asarray(score_loaded, dtype=float).ravel()))


def r2pred(u_true: np.ndarray, u_est: np.ndarray) -> float:
    """R^2 of |U_est| against |U_true| over loaded disk-points."""
    u_true, u_est = _check(u_true, u_est)
    m = np.abs(u_true) > 0
    return float(r2_score(np.abs(u_true[m]), np.abs(u_est[m])))


def score(
    u_true: np.ndarray,
    u_est: np.ndarray,
    p_loaded: np.ndarray | None = None,
    covered: np.ndarray | None = None,
) -> dict:
    """All condition-level scores. u_true, u_est: (m, 2) complex g mm. p_loaded: (m, 2) P(|U| >= 6)
    (None: the loaded call is |U_est| >= 6 and the ROC score |U_est|). covered: (m, 2) bool, the
    true U inside the 95 % region (None: no coverage reported)."""
    u_true, u_est = _check(u_true, u_est)
    mae, rmse = magnitude_errors(u_true, u_est)
    if p_loaded is None:
        call, auc_score = np.abs(u_est) >= LOADED_GMM, np.abs(u_est)
    else:
        call, auc_score = np.asarray(p_loaded) >= 0.5, np.asarray(p_loaded)
    out = {
        "n_conditions": int(u_true.shape[0]),
        "mae_gmm": mae,
        "rmse_gmm": rmse,
        "phase_err_deg_hi": phase_error_deg(u_true, u_est),
        "crosstalk_gmm": crosstalk(u_true, u_est),
        "localisation": localisation(u_true, call),
        "roc_auc": roc_auc(u_true, auc_score),
    }
    if covered is not None:
        out["coverage_95"] = float(np.mean(covered))
    return out


def cluster_bootstrap(
    statistic: Callable[[np.ndarray], float],
    n_conditions: int,
    rng: np.random.Generator,
    n_boot: int = 2000,
    level: float = 0.95,
) -> tuple[float, float, float]:
    """Percentile cluster-bootstrap interval of `statistic(index array of conditions)`.

    Resamples whole conditions with replacement; returns (value on all conditions, low, high).
    For a difference between two methods let the statistic compute both on the same indices.
    """
    if n_conditions < 2 or n_boot < 10:
        raise ValueError(f"cluster bootstrap needs >= 2 conditions and >= 10 resamples, got {n_conditions}, {n_boot}")
    full = float(statistic(np.arange(n_conditions)))
    draws = np.array([statistic(rng.integers(0, n_conditions, n_conditions)) for _ in range(n_boot)], dtype=float)
    draws = draws[np.isfinite(draws)]
    a = (1.0 - level) / 2
    return full, float(np.quantile(draws, a)), float(np.quantile(draws, 1 - a))
