"""The few distribution functions the runtime needs, in numpy/math only (no scipy on the edge).

chi2_ppf inverts the chi-square CDF, P(k/2, x/2) (regularised lower incomplete gamma, by its
power series, Abramowitz & Stegun 6.5.29), by bisection; normal_cdf uses math.erf.
"""

from __future__ import annotations

import functools
import math

__all__ = ["normal_cdf", "chi2_cdf", "chi2_ppf", "truncated_normal_sf", "Z95"]

Z95 = 1.959963984540054
"""Standard-normal quantile of 0.975: the half-width of a 95 % interval in standard deviations."""


def normal_cdf(z: float) -> float:
    """Standard-normal CDF at z."""
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


def _lower_gamma_regularised(a: float, x: float) -> float:
    """P(a, x) = gamma(a, x) / Gamma(a) for a > 0, x >= 0 (series; converges for all x)."""
    if x <= 0.0:
        return 0.0
    term = total = 1.0 / a
    n = 0
    while abs(term) > 1e-16 * abs(total) and n < 100_000:
        n += 1
        term *= x / (a + n)
        total += term
    return min(1.0, math.exp(-x + a * math.log(x) - math.lgamma(a)) * total)


def chi2_cdf(x: float, k: int) -> float:
    """Chi-square CDF with k degrees of freedom at x."""
    if k < 1:
        raise ValueError(f"k={k} degrees of freedom must be >= 1")
    return _lower_gamma_regularised(k / 2.0, x / 2.0)


@functools.lru_cache(maxsize=128)
def chi2_ppf(p: float, k: int) -> float:
    """Chi-square quantile: the x with chi2_cdf(x, k) = p, 0 < p < 1 (bisection to 1e-12 relative).

    Cached: the filter asks for the same few quantiles (its gates) on many frames."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p={p} must be in (0, 1)")
    lo, hi = 0.0, max(1.0, 2.0 * k)
    while chi2_cdf(hi, k) < p:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_cdf(mid, k) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


def truncated_normal_sf(threshold: float, mean: float, std: float, low: float, high: float) -> float:
    """P(X > threshold) for X ~ N(mean, std^2) truncated to [low, high] (the state's domain)."""
    if std <= 0.0:
        return float(mean > threshold)
    a, b = normal_cdf((low - mean) / std), normal_cdf((high - mean) / std)
    t = normal_cdf((min(max(threshold, low), high) - mean) / std)
    mass = b - a
    if mass <= 1e-300:  # the mean is far outside the domain: the nearer bound holds all the mass
        return float((high if mean > high else low) > threshold)
    return max(0.0, min(1.0, (b - t) / mass))
