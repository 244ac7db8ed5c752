"""Run-up likelihood (seed Eq. 5.4), its variance configurations, and the calibration config."""

from __future__ import annotations

import numpy as np
import pytest

from edge_runtime.variance_scaling import BinwiseVarianceScaler
from offline_tools.calibration.likelihood import DEFAULT_CONFIG, Priors, RunupLikelihood, load_calibration_config

CONFIG = DEFAULT_CONFIG


def fake_predict(X):
    """A surrogate with a known mean and a parameter-dependent variance (um, um^2)."""
    mu = np.column_stack([1e3 * X[:, 0] * X[:, 4] / 1000, 2e3 * X[:, 0] * (1 + X[:, 2] * 1e4)])
    var = np.column_stack([1e-4 * (1 + X[:, 1]), 4e-4 * (1 + X[:, 3] * 1e4)])
    return mu, var


def test_config_is_read_with_seed_values():
    cfg = load_calibration_config(CONFIG)
    np.testing.assert_allclose(cfg.priors.low, [1e-4, 0.5, 6e-5, 6e-5])
    np.testing.assert_allclose(cfg.priors.high, [9e-4, 1.1, 1.4e-4, 1.4e-4])
    np.testing.assert_allclose(cfg.truth, [3e-4, 0.636, 9e-5, 1.3e-4])
    assert cfg.speeds.size == 50 and cfg.noise_levels_um == (0.01, 0.05)
    assert (cfg.chains, cfg.n_burn, cfg.n_keep, cfg.adapt_interval, cfg.dr_scale) == (4, 100_000, 100_000, 100, 0.5)


def test_bad_config_is_named(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(CONFIG.read_text().replace("c_left = [6.0e-5, 1.4e-4]", "c_left = [1.4e-4, 6.0e-5]"))
    with pytest.raises(ValueError, match="low < high"):
        load_calibration_config(p)
    p.write_text("[priors]\n")
    with pytest.raises(ValueError, match="c.toml"):
        load_calibration_config(p)


@pytest.mark.parametrize("mode", ["noise", "raw", "bvs"])
def test_log_likelihood_equals_direct_formula(mode):
    rng = np.random.default_rng(0)
    pri = Priors(np.array([1e-4, 0.5, 6e-5, 6e-5]), np.array([9e-4, 1.1, 1.4e-4, 1.4e-4]))
    speeds = np.linspace(100, 4000, 7)
    y = rng.normal(size=(7, 2))
    bvs = [
        BinwiseVarianceScaler(2, "q1", np.array([1e-4, 1e-3]), np.array([2.0, 3.0])),
        BinwiseVarianceScaler(1, "q2", np.array([1.0]), np.array([0.5])),
    ]
    like = RunupLikelihood(fake_predict, speeds, y, 0.03, pri, mode, bvs)
    u = rng.uniform(0, 1, (3, 4))
    got = like(u)
    for i in range(3):
        th = pri.from_unit(u[i])
        X = np.column_stack([np.tile(th, (7, 1)), speeds])
        mu, var = fake_predict(X)
        if mode == "noise":
            var = np.zeros_like(var)
        elif mode == "bvs":
            var = np.column_stack([bvs[0].transform(var[:, 0]), bvs[1].transform(var[:, 1])])
        v = 0.03**2 + var
        expected = -0.5 * np.sum(np.log(2 * np.pi * v) + (y - mu) ** 2 / v)
        assert got[i] == pytest.approx(expected, rel=1e-12)
    assert like(np.array([[0.5, 0.5, 1.2, 0.5]]))[0] == -np.inf  # outside the prior box


def test_bvs_mode_needs_calibrators():
    pri = Priors(np.zeros(4), np.ones(4))
    with pytest.raises(ValueError, match="BVS"):
        RunupLikelihood(fake_predict, np.ones(3), np.ones((3, 2)), 0.01, pri, "bvs", None)
    with pytest.raises(ValueError, match="variance mode"):
        RunupLikelihood(fake_predict, np.ones(3), np.ones((3, 2)), 0.01, pri, "exact")


def test_starts_avoid_a_minor_mode():
    """Best-of-N starts: a minor mode 1000 log units down whose basin is half the box catches
    uniform starts, never the best of 1000 candidates; the chains' starts still differ."""
    from offline_tools.calibration.experiment import dispersed_starts

    def like(u):
        u = np.atleast_2d(u)
        main = -0.5 * np.sum(((u - 0.3) / 0.05) ** 2, axis=1)
        minor = -1000.0 - 0.5 * np.sum(((u - 0.75) / 0.05) ** 2, axis=1)
        return np.where(u[:, 0] < 0.5, main, minor)

    rng = np.random.default_rng(0)
    plain = dispersed_starts(like, 50, rng, candidates=1)
    assert np.mean(like(plain) < -900) > 0.3  # about half the uniform starts land in the minor basin
    best = dispersed_starts(like, 8, rng, candidates=1000)
    assert np.all(like(best) > -900)
    assert len({tuple(r) for r in best.round(6)}) == 8
    with pytest.raises(ValueError, match="candidates"):
        dispersed_starts(like, 2, rng, candidates=0)
