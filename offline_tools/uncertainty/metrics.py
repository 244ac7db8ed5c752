"""Validation metrics for a surrogate's predicted variance (numpy only).

All metrics bin the test set the same way: sort by predicted variance and cut into `m`
equal-count bins (seed Algorithm 3). Errors e = y_true - y_pred, z = e / predicted std.

- ENCE (Levi et al. 2022; seed Alg. 3): mean_j |RMSE_j - RMV_j| / RMV_j, with RMSE_j the
  root mean squared error and RMV_j the root mean predicted variance of bin j. 0 is ideal,
  but a perfectly calibrated finite sample gives about 1/sqrt(pi k) with k points per bin.
- ZVE (seed Alg. 4): exp(mean_j |ln Var(z in bin j)|). 1 is ideal; finite samples give about
  exp(2 / sqrt(pi k)).
- Error moments per bin (seed Eqs. 5.14-5.16): bias, normalised bias |mean e| / std e,
  skewness E[(e - mean)^3] / std^3 and Fisher kurtosis E[(e - mean)^4] / std^4 - 3, each
  averaged over bins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BinStats", "equal_count_bins", "bin_stats", "ence", "zve", "error_moments", "zvar_band"]


def equal_count_bins(var_pred: np.ndarray, n_bins: int) -> list[np.ndarray]:
    """Indices of `n_bins` equal-count bins of ascending predicted variance."""
    var_pred = np.asarray(var_pred, dtype=float).ravel()
    if not 1 <= n_bins <= var_pred.size:
        raise ValueError(f"need 1 <= n_bins <= {var_pred.size}, got {n_bins}")
    return np.array_split(np.argsort(var_pred, kind="stable"), n_bins)


@dataclass(frozen=True)
class BinStats:
    """Per-bin statistics, each (n_bins,): RMSE and RMV in the output unit, Var(z), counts."""

    rmse: np.ndarray
    rmv: np.ndarray
    var_z: np.ndarray
    count: np.ndarray


def bin_stats(y_true, y_pred, var_pred, n_bins: int) -> BinStats:
    """RMSE_j, RMV_j and Var(z)_j over equal-count variance bins."""
    y_true, y_pred, var = (np.asarray(a, dtype=float).ravel() for a in (y_true, y_pred, var_pred))
    err = y_true - y_pred
    z = err / np.sqrt(var)
    bins = equal_count_bins(var, n_bins)
    return BinStats(
        rmse=np.array([np.sqrt(np.mean(err[b] ** 2)) for b in bins]),
        rmv=np.array([np.sqrt(np.mean(var[b])) for b in bins]),
        var_z=np.array([np.var(z[b], ddof=1) if b.size > 1 else np.nan for b in bins]),
        count=np.array([b.size for b in bins]),
    )


def ence(y_true, y_pred, var_pred, n_bins: int) -> float:
    """Expected normalised calibration error (dimensionless, 0 ideal)."""
    s = bin_stats(y_true, y_pred, var_pred, n_bins)
    return float(np.mean(np.abs(s.rmse - s.rmv) / s.rmv))


def zve(y_true, y_pred, var_pred, n_bins: int) -> float:
    """Z-score variance error (dimensionless, 1 ideal)."""
    s = bin_stats(y_true, y_pred, var_pred, n_bins)
    return float(np.exp(np.mean(np.abs(np.log(s.var_z)))))


def error_moments(y_true, y_pred, var_pred, n_bins: int) -> dict[str, float]:
    """Bin-averaged bias (output unit), normalised bias, skewness and Fisher kurtosis of errors."""
    y_true, y_pred, var = (np.asarray(a, dtype=float).ravel() for a in (y_true, y_pred, var_pred))
    err = y_true - y_pred
    rows = []
    for b in equal_count_bins(var, n_bins):
        e = err[b]
        mu = e.mean()
        sd = e.std()
        c = e - mu
        rows.append((mu, abs(mu) / sd, np.mean(c**3) / sd**3, np.mean(c**4) / sd**4 - 3.0))
    a = np.array(rows)
    return {
        "bias": float(a[:, 0].mean()),
        "normalised_bias": float(a[:, 1].mean()),
        "skewness": float(a[:, 2].mean()),
        "kurtosis": float(a[:, 3].mean()),
    }


def zvar_band(k: int, level: float = 0.95) -> tuple[float, float]:
    """Chi-square confidence band of the sample variance of k standard-normal values."""
    from scipy.stats import chi2  # offline only: the band is for plots

    a = (1 - level) / 2
    return float(chi2.ppf(a, k - 1) / (k - 1)), float(chi2.ppf(1 - a, k - 1) / (k - 1))
