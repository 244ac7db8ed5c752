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

:func:`choose_bin_count` sweeps the BVS bin count on the correction set and picks the
smallest count after which neither ENCE nor ZVE on the test set improves by more than noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge_runtime.variance_scaling import BinwiseVarianceScaler

from .metrics import ence, equal_count_bins, zve

__all__ = ["GlobalScaler", "IsotonicScaler", "BinSweep", "choose_bin_count", "weighted_median"]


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
        y_true, y_pred, var = (np.asarray(a, dtype=float).ravel() for a in (y_true, y_pred, var_pred))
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

        y_true, y_pred, var = (np.asarray(a, dtype=float).ravel() for a in (y_true, y_pred, var_pred))
        self._iso = IsotonicRegression(increasing=True, out_of_bounds="clip").fit(var, (y_true - y_pred) ** 2)
        return self

    def transform(self, var_pred) -> np.ndarray:
        var = np.asarray(var_pred, dtype=float)
        return np.maximum(self._iso.predict(var.ravel()).reshape(var.shape), self.floor)


@dataclass(frozen=True)
class BinSweep:
    """ENCE and ZVE on the test set for each BVS bin count (counts[i] -> ence[i], zve[i])."""

    counts: np.ndarray
    ence: np.ndarray
    zve: np.ndarray
    chosen: int


def choose_bin_count(
    corr: tuple[np.ndarray, np.ndarray, np.ndarray],
    test: tuple[np.ndarray, np.ndarray, np.ndarray],
    max_bins: int = 40,
    eval_bins: int = 40,
    tol: float = 0.5,
) -> BinSweep:
    """Sweep BVS bin counts 1..max_bins fitted on `corr`, scored on `test` (each (y, mu, var)).

    The chosen count is the smallest m for which no larger count lowers ENCE by more than
    `tol` times its finite-sample floor 1/sqrt(pi k), nor ln ZVE by more than `tol` times its
    floor 2/sqrt(pi k), k = test points per evaluation bin: smaller gains are sampling noise
    (a perfectly calibrated model scatters by about that much from one fit to the next).
    """
    counts = np.arange(1, max_bins + 1)
    e = np.empty(counts.size)
    z = np.empty(counts.size)
    for i, m in enumerate(counts):
        bvs = BinwiseVarianceScaler(n_bins=int(m)).fit(*corr)
        v = bvs.transform(test[2])
        e[i] = ence(test[0], test[1], v, eval_bins)
        z[i] = zve(test[0], test[1], v, eval_bins)
    lz = np.log(z)
    k = np.asarray(test[2]).size / eval_bins
    floor_e, floor_z = 1 / np.sqrt(np.pi * k), 2 / np.sqrt(np.pi * k)
    chosen = int(counts[-1])
    for i in range(counts.size):
        later_e = e[i + 1 :].min() if i + 1 < counts.size else np.inf
        later_z = lz[i + 1 :].min() if i + 1 < counts.size else np.inf
        if e[i] - later_e <= tol * floor_e and lz[i] - later_z <= tol * floor_z:
            chosen = int(counts[i])
            break
    return BinSweep(counts=counts, ence=e, zve=z, chosen=chosen)
