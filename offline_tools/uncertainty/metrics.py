"""Validation metrics for a surrogate's predicted variance (numpy only).

All metrics bin the test set the same way: sort by predicted variance and cut into `m`
equal-count bins (seed Algorithm 3). Errors e = y_true - y_pred, z = e / predicted std.

- ENCE (Levi et al. 2022; seed Alg. 3): mean_j |RMSE_j - RMV_j| / RMV_j, with RMSE_j the
  root mean squared error and RMV_j the root mean predicted variance of bin j. 0 is ideal,
  but a perfectly calibrated finite sample does not reach it (floors below).
- ZVE (seed Alg. 4): exp(mean_j |ln Var(z in bin j)|). 1 is ideal; finite samples stay above.
- Error moments per bin (seed Eqs. 5.14-5.16): bias, normalised bias |mean e| / std e,
  skewness E[(e - mean)^3] / std^3 and Fisher kurtosis E[(e - mean)^4] / std^4 - 3, each
  averaged over bins.

Floors of a perfectly calibrated model, k points per bin:
- Gaussian errors, exact (:func:`gaussian_floors`): E|sqrt(chi2_k / k) - 1| for ENCE and
  exp(E|ln(chi2_{k-1} / (k-1))|) for ZVE (the expectation of ln ZVE), by quadrature. The
  familiar approximations 1/sqrt(pi k) and exp(2/sqrt(pi k)) hold for ENCE at any k >= 5
  (0.3 %) but for ZVE only from about k = 100 (1.119 vs 1.121 exact; 1.656 vs 1.894 at k = 5).
- The data's own error shape (:func:`resampled_floors`): errors with the data's standardised
  shape (heavy tails included) drawn exactly calibrated, by resampling.

Every metric refuses, with a ValueError naming the problem, non-finite values, variances <= 0
and (ZVE) bins of fewer than 2 points, instead of returning NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "BinStats",
    "equal_count_bins",
    "check_predictions",
    "bin_stats",
    "ence",
    "zve",
    "error_moments",
    "zvar_band",
    "gaussian_floors",
    "resampled_floors",
]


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


def check_predictions(y_true, y_pred, var_pred) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(y_true, y_pred, var_pred) as equal-length float vectors; ValueError naming what is wrong.

    Values must be finite, variances > 0 (a zero or NaN variance would turn a metric into NaN
    or inf without saying why).
    """
    y_true, y_pred, var = (np.asarray(a, dtype=float).ravel() for a in (y_true, y_pred, var_pred))
    if not (y_true.size == y_pred.size == var.size):
        raise ValueError(f"length mismatch: y_true {y_true.size}, y_pred {y_pred.size}, var_pred {var.size}")
    for name, a in (("y_true", y_true), ("y_pred", y_pred), ("var_pred", var)):
        bad = ~np.isfinite(a)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{name} has {int(bad.sum())} non-finite value(s), first at index {i}: {float(a[i])!r}")
    if np.any(var <= 0):
        i = int(np.argmax(var <= 0))
        raise ValueError(
            f"var_pred must be > 0, got {int(np.sum(var <= 0))} value(s) <= 0, first at index {i}: {float(var[i])!r}"
        )
    return y_true, y_pred, var


def bin_stats(y_true, y_pred, var_pred, n_bins: int) -> BinStats:
    """RMSE_j, RMV_j and Var(z)_j over equal-count variance bins (Var(z)_j NaN for a 1-point bin)."""
    y_true, y_pred, var = check_predictions(y_true, y_pred, var_pred)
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
    """Z-score variance error (dimensionless, 1 ideal). Needs >= 2 points in every bin."""
    n = np.asarray(var_pred).size
    if n < 2 * n_bins:
        raise ValueError(f"ZVE needs at least 2 points per bin (a sample variance), got {n} points in {n_bins} bins")
    s = bin_stats(y_true, y_pred, var_pred, n_bins)
    if np.any(s.var_z <= 0):
        raise ValueError("ZVE is undefined: a bin has identical z-scores (Var(z) = 0)")
    return float(np.exp(np.mean(np.abs(np.log(s.var_z)))))


def error_moments(y_true, y_pred, var_pred, n_bins: int) -> dict[str, float]:
    """Bin-averaged bias (output unit), normalised bias, skewness and Fisher kurtosis of errors."""
    y_true, y_pred, var = check_predictions(y_true, y_pred, var_pred)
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


def gaussian_floors(k: int) -> tuple[float, float]:
    """Expected (ENCE, ZVE) of a perfectly calibrated model with Gaussian errors, k points per bin.

    Exact for equal variances within a bin: ENCE_j = |sqrt(chi2_k / k) - 1| and
    ln ZVE_j = |ln(chi2_{k-1} / (k-1))|; returns E[ENCE_j] and exp(E[ln ZVE_j]) by quadrature.
    """
    from scipy import integrate, stats  # offline only

    if k < 2:
        raise ValueError(f"need k >= 2 points per bin, got {k}")

    def expect(fn, dof: int, centre: float) -> float:
        f = lambda x: fn(x) * stats.chi2.pdf(x, dof)  # noqa: E731
        return integrate.quad(f, 0, centre, limit=200)[0] + integrate.quad(f, centre, np.inf, limit=200)[0]

    e = expect(lambda x: abs(np.sqrt(x / k) - 1.0), k, k)
    z = expect(lambda x: abs(np.log(x / (k - 1))), k - 1, k - 1)
    return e, float(np.exp(z))


def resampled_floors(
    y_true, y_pred, var_pred, n_bins: int, rng: np.random.Generator, n_draws: int = 200, groups=None
) -> dict[str, float]:
    """ENCE and ZVE of a perfectly calibrated model whose errors have this data's shape.

    The errors are standardised per variance bin (zero mean, unit variance in every bin, so
    the data's miscalibration is removed and its shape -- tails, skewness -- is kept) into u.
    Without `groups`, u is pooled and resampled with replacement independently of the
    variances: e*_i = u*_i sqrt(var_i), independent errors, calibrated by construction. With
    `groups` (n,) (e.g. the run-up of each row), whole groups of rows (u_i, var_i) are
    resampled with replacement instead (a block bootstrap), which keeps the dependence of
    errors within a run-up: the scatter a calibrated model with such errors shows.
    Returns the mean and the 95th percentile over `n_draws` draws of each metric, the
    2.5-97.5 % range of the per-bin Var(z) over all bins and draws (`zvar_band`: the band a
    calibrated model with these errors stays in), and the pooled shape's Fisher kurtosis.
    """
    y_true, y_pred, var = check_predictions(y_true, y_pred, var_pred)
    err = y_true - y_pred
    u = np.empty_like(err)
    for b in equal_count_bins(var, n_bins):
        c = err[b] - err[b].mean()
        if not c.std() > 0:
            raise ValueError("cannot standardise the errors: a variance bin has identical errors")
        u[b] = c / c.std()
    sd = np.sqrt(var)
    if groups is not None:
        groups = np.asarray(groups).ravel()
        if groups.size != var.size:
            raise ValueError(f"groups has {groups.size} entries for {var.size} rows")
        _, inv = np.unique(groups, return_inverse=True)
        rows_of = np.split(np.argsort(inv, kind="stable"), np.cumsum(np.bincount(inv))[:-1])
    e = np.empty(n_draws)
    z = np.empty(n_draws)
    vz = []
    for i in range(n_draws):
        if groups is None:
            v, e_star = var, rng.choice(u, size=u.size, replace=True) * sd
        else:
            rows = np.concatenate([rows_of[g] for g in rng.integers(0, len(rows_of), len(rows_of))])
            v, e_star = var[rows], u[rows] * sd[rows]
        zero = np.zeros_like(v)
        e[i] = ence(e_star, zero, v, n_bins)
        z[i] = zve(e_star, zero, v, n_bins)
        vz.append(bin_stats(e_star, zero, v, n_bins).var_z)
    lo, hi = np.quantile(np.concatenate(vz), [0.025, 0.975])
    return {
        "ence_mean": float(e.mean()),
        "ence_q95": float(np.quantile(e, 0.95)),
        "zve_mean": float(z.mean()),
        "zve_q95": float(np.quantile(z, 0.95)),
        "zvar_band": [float(lo), float(hi)],
        "shape_kurtosis": float(np.mean(u**4) - 3.0),
        "n_draws": n_draws,
    }
