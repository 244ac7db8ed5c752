"""mode_gap on analytic two-mode and one-mode densities over the calibration prior box."""

from __future__ import annotations

import numpy as np
import pytest

from offline_tools.calibration.likelihood import DEFAULT_CONFIG, load_calibration_config
from offline_tools.calibration.modes import mode_gap


class _Bumps:
    """Gaussian bumps in the unit cube: log density max_k (h_k - |u - c_k|^2 / (2 s^2)), -inf outside."""

    def __init__(self, centres, heights, s=0.03):
        self.priors = load_calibration_config(DEFAULT_CONFIG).priors
        self.c, self.h, self.s = np.asarray(centres), np.asarray(heights), s

    def __call__(self, u):
        u = np.atleast_2d(u)
        r2 = ((u[:, None, :] - self.c[None]) ** 2).sum(axis=2)
        lp = np.max(self.h[None] - r2 / (2 * self.s**2), axis=1)
        return np.where(np.all((u >= 0) & (u <= 1), axis=1), lp, -np.inf)


def test_gap_between_two_modes():
    # location axis (index 1): main mode at 0.636 m (u 0.227), minor at 1.05 m (u 0.917)
    like = _Bumps([[0.25, 0.227, 0.375, 0.875], [0.6, 0.917, 0.5, 0.4]], [0.0, -50.0])
    out = mode_gap(like, np.random.default_rng(0), n_draws=4000)
    assert out["separate_minor_mode"]
    assert out["logp_gap"] == pytest.approx(50.0, abs=1e-3)
    assert out["main"]["optimum"]["location"] == pytest.approx(0.5 + 0.227 * 0.6, abs=1e-5)
    assert out["minor"]["optimum"]["location"] == pytest.approx(0.5 + 0.917 * 0.6, abs=1e-5)


def test_one_mode_is_not_reported_as_two():
    """With no minor mode, the search above the split climbs out of its region: flagged, not a mode."""
    like = _Bumps([[0.25, 0.227, 0.375, 0.875]], [0.0], s=0.3)
    out = mode_gap(like, np.random.default_rng(1), n_draws=2000)
    assert not out["separate_minor_mode"]
    assert not out["minor"]["stayed_in_region"]


def test_split_outside_the_prior_is_refused():
    like = _Bumps([[0.5] * 4], [0.0])
    with pytest.raises(ValueError, match="split_m"):
        mode_gap(like, np.random.default_rng(2), n_draws=10, split_m=1.5)
