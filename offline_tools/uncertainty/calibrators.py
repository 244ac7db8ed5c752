"""Variance calibrators compared with BVS, and the choice of the BVS bin count.

All are fit/transform objects on (y_true, y_pred, var_pred) of one output:

- :class:`GlobalScaler` with method "nll": one factor S_NLL = mean(z^2) (seed Eq. 5.10; the
  maximum-likelihood factor of a Gaussian);
- :class:`GlobalScaler` with method "uce": the factor minimising the uncertainty calibration
  error UCE(s) = sum_j (n_j / n) |MSE_j - s MV_j| over equal-count bins (seed Eq. 5.12). UCE
  is piecewise linear in s, so its minimiser is the weighted median of MSE_j / MV_j with
  weights n_j MV_j -- exact, no optimiser needed;
- :class:`IsotonicScaler`: a monotone map from predicted variance to squared error
  (scikit-learn's IsotonicRegression);
- BVS itself lives in ``edge_runtime.variance_scaling`` because the device applies it.

:func:`choose_bin_count` sweeps the BVS bin count by K-fold cross-validation inside the
correction set and picks the smallest count after which neither ENCE nor ZVE improves by
more than noise. The test set plays no part in the choice, so scores on it are unbiased.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge_runtime.variance_scaling import BinwiseVarianceScaler

from .metrics import check_predictions, ence, equal_count_bins, zve

__all__ = ["GlobalScaler", "IsotonicScaler", "BinSweep", "choose_bin_count", "sweep_on_test", "weighted_median"]


def weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    """Smallest value at which the cumulative weight reaches half the total."""
    order = np.argsort(values)
    v, w = np.asarray(values, float)[order], np.asarray(weights, float)[order]
    cw = np.cumsum(w)
    return float(v[np.searchsorted(cw, 0.5 * cw[-1])])


@dataclass
class GlobalScaler:
    """One variance factor for all predictions: method "nll" (Eq. 5.10) or "uce" (Eq. 5.12)."""

    method: str = "nll"
    n_bins: int = 40  # UCE's bins
    factor: float = float("nan")

    def fit(self, y_true, y_pred, var_pred) -> GlobalScaler:
        y_true, y_pred, var = check_predictions(y_true, y_pred, var_pred)
        err2 = (y_true - y_pred) ** 2
        if self.method == "nll":
            self.factor = float(np.mean(err2 / var))
        elif self.method == "uce":
            bins = equal_count_bins(var, min(self.n_bins, var.size))
            mse = np.array([err2[b].mean() for b in bins])
            mv = np.array([var[b].mean() for b in bins])
            n = np.array([b.size for b in bins])
            self.factor = weighted_median(mse / mv, n * mv)
        else:
            raise ValueError(f"method must be 'nll' or 'uce', got {self.method!r}")
        return self

    def transform(self, var_pred) -> np.ndarray:
        return np.asarray(var_pred, dtype=float) * self.factor


@dataclass
class IsotonicScaler:
    """Monotone recalibration: corrected variance = isotonic fit of e^2 against predicted variance."""

    floor: float = 1e-12  # keeps corrected variances > 0 where the isotonic fit is 0
    _iso: object = None

    def fit(self, y_true, y_pred, var_pred) -> IsotonicScaler:
        from sklearn.isotonic import IsotonicRegression

        y_true, y_pred, var = check_predictions(y_true, y_pred, var_pred)
        self._iso = IsotonicRegression(increasing=True, out_of_bounds="clip").fit(var, (y_true - y_pred) ** 2)
        return self

    def transform(self, var_pred) -> np.ndarray:
        var = np.asarray(var_pred, dtype=float)
        return np.maximum(self._iso.predict(var.ravel()).reshape(var.shape), self.floor)


@dataclass(frozen=True)
class BinSweep:
    """Cross-validated ENCE and ZVE for each BVS bin count (counts[i] -> ence[i], zve[i]).

    ence_se / zve_se: standard errors over the folds of the mean ENCE and of the mean ln ZVE.

    ence: mean over folds; zve: exp of the mean ln ZVE over folds; both on held-out folds of
    the correction set, `eval_bins` validation bins per fold. `test_ence`/`test_zve`, when
    set, are the same curves on the test set, for display only (never used to choose).
    """

    counts: np.ndarray
    ence: np.ndarray
    zve: np.ndarray
    chosen: int
    n_folds: int
    eval_bins: int
    ence_se: np.ndarray | None = None
    zve_se: np.ndarray | None = None
    test_ence: np.ndarray | None = None
    test_zve: np.ndarray | None = None


def _folds(n: int, n_folds: int, groups: np.ndarray | None, rng: np.random.Generator) -> list[np.ndarray]:
    """Held-out row indices of each fold; whole groups (e.g. run-ups) stay in one fold."""
    if groups is None:
        return np.array_split(rng.permutation(n), n_folds)
    groups = np.asarray(groups).ravel()
    if groups.size != n:
        raise ValueError(f"groups has {groups.size} entries for {n} rows")
    uniq, inv = np.unique(groups, return_inverse=True)
    if uniq.size < n_folds:
        raise ValueError(f"need at least {n_folds} groups for {n_folds} folds, got {uniq.size}")
    fold_of_group = np.empty(uniq.size, dtype=int)
    fold_of_group[rng.permutation(uniq.size)] = np.arange(uniq.size) % n_folds
    return [np.flatnonzero(fold_of_group[inv] == f) for f in range(n_folds)]


def choose_bin_count(
    corr: tuple[np.ndarray, np.ndarray, np.ndarray],
    max_bins: int = 40,
    points_per_eval_bin: int = 250,
    n_folds: int = 5,
    groups: np.ndarray | None = None,
    tol: float = 1.0,
    rng: np.random.Generator | None = None,
) -> BinSweep:
    """Choose the BVS bin count by K-fold cross-validation on the correction set `corr` = (y, mu, var).

    For each count m = 1..max_bins, BVS is fitted on K-1 folds and ENCE and ln ZVE are taken
    on the held-out fold with validation bins of `points_per_eval_bin` points, then averaged
    over the folds. `groups` (e.g. the run-up id of each row) keeps correlated rows in one
    fold. The chosen count follows the one-standard-error rule (Breiman et al. 1984; Hastie,
    Tibshirani and Friedman 2009, sec. 7.10): the smallest m whose CV ENCE is within `tol`
    standard errors (over folds) of the best CV ENCE and whose CV ln ZVE is within `tol`
    standard errors of the best ln ZVE (if no m meets both: the best-ENCE count). Smaller
    gains are sampling noise. `rng` (default seed 0) draws the folds.
    """
    y, mu, var = check_predictions(*corr)
    rng = np.random.default_rng(0) if rng is None else rng
    folds = _folds(y.size, n_folds, groups, rng)
    held_min = min(f.size for f in folds)
    eval_bins = max(1, held_min // points_per_eval_bin)
    if y.size - max(f.size for f in folds) < max_bins or held_min < 2:
        raise ValueError(f"{y.size} correction points are too few for {n_folds} folds and {max_bins} bins")
    counts = np.arange(1, max_bins + 1)
    e_f = np.empty((n_folds, counts.size))  # per fold: ENCE and ln ZVE on the held-out rows
    lz_f = np.empty((n_folds, counts.size))
    for f, held in enumerate(folds):
        fit = np.setdiff1d(np.arange(y.size), held, assume_unique=True)
        for i, m in enumerate(counts):
            bvs = BinwiseVarianceScaler(n_bins=int(m)).fit(y[fit], mu[fit], var[fit])
            v = bvs.transform(var[held])
            e_f[f, i] = ence(y[held], mu[held], v, eval_bins)
            lz_f[f, i] = np.log(zve(y[held], mu[held], v, eval_bins))
    e, lz = e_f.mean(axis=0), lz_f.mean(axis=0)
    # One-standard-error rule: the standard error of a fold mean measures the scatter that
    # correlated rows (a run-up's errors move together) really give, which the i.i.d. floors
    # of `metrics.gaussian_floors` understate several times.
    se_e = e_f.std(axis=0, ddof=1) / np.sqrt(n_folds)
    se_z = lz_f.std(axis=0, ddof=1) / np.sqrt(n_folds)
    be, bz = int(np.argmin(e)), int(np.argmin(lz))
    ok = (e <= e[be] + tol * se_e[be]) & (lz <= lz[bz] + tol * se_z[bz])
    chosen = int(counts[np.argmax(ok)]) if ok.any() else int(counts[be])
    return BinSweep(
        counts=counts,
        ence=e,
        zve=np.exp(lz),
        chosen=chosen,
        n_folds=n_folds,
        eval_bins=eval_bins,
        ence_se=se_e,
        zve_se=se_z,
    )


def sweep_on_test(
    corr: tuple[np.ndarray, np.ndarray, np.ndarray],
    test: tuple[np.ndarray, np.ndarray, np.ndarray],
    counts: np.ndarray,
    eval_bins: int,
) -> tuple[np.ndarray, np.ndarray]:
    """ENCE and ZVE on `test` of BVS fitted on all of `corr`, per bin count: for display only."""
    e, z = np.empty(len(counts)), np.empty(len(counts))
    for i, m in enumerate(counts):
        v = BinwiseVarianceScaler(n_bins=int(m)).fit(*corr).transform(test[2])
        e[i] = ence(test[0], test[1], v, eval_bins)
        z[i] = zve(test[0], test[1], v, eval_bins)
    return e, z
