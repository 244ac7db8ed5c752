"""DRAM on analytic targets, the two-stage acceptance formula, and diagnostics."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from offline_tools.calibration.diagnostics import diagnose
from offline_tools.calibration.dram import DramSettings, log_alpha2, sample


def test_log_alpha2_equals_the_formula():
    rng = np.random.default_rng(0)
    d = 3
    A = rng.normal(size=(d, d))
    cov = A @ A.T + d * np.eye(d)
    L = np.linalg.cholesky(cov)
    target = multivariate_normal(mean=np.ones(d), cov=np.diag([1.0, 2.0, 0.5]))
    for _ in range(50):
        x, y1, y2 = rng.normal(size=(3, d)) * 1.5
        px, p1, p2 = target.pdf(x), target.pdf(y1), target.pdf(y2)
        if p1 >= px:
            continue  # stage 2 happens only after a rejection, so pi(y1) < pi(x)
        q = multivariate_normal(mean=np.zeros(d), cov=cov)
        a1_y2 = min(1.0, p1 / p2)
        a1_x = min(1.0, p1 / px)
        expected = min(1.0, p2 * q.pdf(y1 - y2) * (1 - a1_y2) / (px * q.pdf(y1 - x) * (1 - a1_x)))
        got = np.exp(log_alpha2(x[None], y1[None], y2[None], np.log([px]), np.log([p1]), np.log([p2]), L[None]))[0]
        assert got == pytest.approx(expected, rel=1e-10, abs=1e-300)


def _check_moments(res, mean, cov, names):
    """Means and covariances within Monte Carlo error, each from the ESS of its own series.

    The error of a second moment is sd(z) / sqrt(ESS(z)) for z = (x_i - m_i)(x_j - m_j): for a
    heavy-tailed marginal (the banana's x2) that is several times sqrt(2 / ESS(x)) sigma^2.
    """
    import arviz as az

    conv = diagnose(res.samples, names, ess_min=200)
    assert conv.converged, conv.problems()
    x = res.samples  # (chains, draws, d)
    d = x.shape[-1]
    se_mean = np.sqrt(np.diag(cov) / conv.ess_bulk)
    assert np.all(np.abs(x.reshape(-1, d).mean(axis=0) - mean) < 4.5 * se_mean)
    for i in range(d):
        for j in range(i, d):
            z = (x[..., i] - mean[i]) * (x[..., j] - mean[j])
            se = z.std() / np.sqrt(float(az.ess(z, method="mean")))
            assert abs(z.mean() - cov[i, j]) < 4.5 * se, (names[i], names[j], z.mean(), cov[i, j], se)


def test_correlated_gaussian():
    mean = np.array([1.0, -2.0, 0.5])
    sd = np.array([1.0, 0.1, 3.0])
    corr = np.array([[1, 0.9, -0.5], [0.9, 1, -0.3], [-0.5, -0.3, 1]])
    cov = corr * np.outer(sd, sd)
    P = np.linalg.inv(cov)

    def logp(x):
        r = x - mean
        return -0.5 * np.einsum("ni,ij,nj->n", r, P, r)

    rng = np.random.default_rng(1)
    x0 = mean + rng.normal(size=(4, 3)) * 3 * sd  # dispersed starts
    res = sample(logp, x0, np.eye(3), rng, DramSettings(n_burn=5000, n_keep=20000))
    assert res.complete and res.samples.shape == (4, 20000, 3)
    assert np.all((res.accept_keep > 0.1) & (res.accept_keep < 0.6))
    assert np.all(res.accept_dr > 0)
    _check_moments(res, mean, cov, ("a", "b", "c"))


def test_banana():
    """Haario's twisted Gaussian: x1 ~ N(0, a^2), x2 | x1 ~ N(b (x1^2 - a^2), 1)."""
    a, b = 1.0, 1.0

    def logp(x):
        return -0.5 * x[:, 0] ** 2 / a**2 - 0.5 * (x[:, 1] - b * (x[:, 0] ** 2 - a**2)) ** 2

    mean = np.zeros(2)
    cov = np.diag([a**2, 2 * b**2 * a**4 + 1])
    rng = np.random.default_rng(2)
    res = sample(logp, rng.normal(size=(4, 2)) * 2, np.eye(2), rng, DramSettings(n_burn=5000, n_keep=40000))
    _check_moments(res, mean, cov, ("x1", "x2"))


def test_bounded_support_and_bad_start():
    def logp(x):
        inside = np.all((x >= 0) & (x <= 1), axis=1)
        return np.where(inside, 0.0, -np.inf)

    rng = np.random.default_rng(3)
    res = sample(logp, np.full((2, 2), 0.5), 0.1 * np.eye(2), rng, DramSettings(n_burn=500, n_keep=3000))
    assert res.samples.min() >= 0 and res.samples.max() <= 1
    with pytest.raises(ValueError, match="zero density"):
        sample(logp, np.array([[0.5, 0.5], [2.0, 0.5]]), np.eye(2), rng, DramSettings(n_burn=10, n_keep=10))


def test_unconverged_run_is_flagged():
    rng = np.random.default_rng(4)
    stuck = np.stack([rng.normal(size=(500, 1)), 5 + rng.normal(size=(500, 1))])  # two chains apart
    conv = diagnose(stuck, ("p",))
    assert not conv.converged
    assert "R-hat" in conv.problems()[0]


def test_adaptation_window_forgets_the_transient():
    """From a far start the early history is a transient; the windowed covariance ends near the
    optimal 2.4^2/d Sigma, the whole-history one (adapt_window=1, Haario 2001) far wider."""
    sd = 0.01

    def logp(x):
        return -0.5 * np.sum((x / sd) ** 2, axis=1)

    final = {}
    for w in (0.5, 1.0):
        rng = np.random.default_rng(5)
        res = sample(
            logp, np.full((2, 2), 0.5), 0.01 * np.eye(2), rng, DramSettings(n_burn=3000, n_keep=10, adapt_window=w)
        )
        final[w] = np.sqrt(np.diagonal(res.final_cov, axis1=1, axis2=2) / (2.4**2 / 2)) / sd  # in target sds
    assert np.all((final[0.5] > 0.7) & (final[0.5] < 1.4)), final
    assert np.all(final[1.0] > 1.5 * final[0.5]), final


def test_settings_are_checked():
    with pytest.raises(ValueError, match="adapt_window"):
        DramSettings(adapt_window=0.0)
    with pytest.raises(ValueError, match="dr_scale"):
        DramSettings(dr_scale=1.5)
