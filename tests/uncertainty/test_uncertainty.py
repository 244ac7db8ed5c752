"""Variance-validation metrics and calibrators (seed Algorithms 3-6, Eqs. 5.10-5.16)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from edge_runtime.variance_scaling import BinwiseVarianceScaler, CalibrationFormatError
from offline_tools.uncertainty.calibrators import GlobalScaler, IsotonicScaler, choose_bin_count
from offline_tools.uncertainty.metrics import ence, error_moments, zve


def calibrated(n, rng, factor=1.0):
    """Data whose true error variance is `factor` times the predicted variance."""
    var = rng.uniform(0.2, 5.0, n)
    y_pred = rng.normal(size=n)
    y_true = y_pred + rng.normal(size=n) * np.sqrt(factor * var)
    return y_true, y_pred, var


def test_perfect_calibration_gives_finite_sample_floor():
    rng = np.random.default_rng(0)
    k, m = 250, 40
    e = [ence(*calibrated(k * m, rng), m) for _ in range(30)]
    z = [zve(*calibrated(k * m, rng), m) for _ in range(30)]
    assert np.mean(e) == pytest.approx(1 / np.sqrt(np.pi * k), rel=0.1)
    assert np.mean(z) == pytest.approx(np.exp(2 / np.sqrt(np.pi * k)), rel=0.02)
    assert np.mean(e) > 0.01 and np.mean(z) > 1.05  # not 0 and 1


def test_known_variance_factor_is_detected():
    rng = np.random.default_rng(1)
    y, mu, var = calibrated(40_000, rng, factor=0.25)  # predicted variance 4x too large
    assert ence(y, mu, var, 40) == pytest.approx(0.5, abs=0.02)
    assert zve(y, mu, var, 40) == pytest.approx(4.0, rel=0.05)
    s = GlobalScaler("nll").fit(y, mu, var)
    assert s.factor == pytest.approx(0.25, rel=0.03)
    assert GlobalScaler("uce").fit(y, mu, var).factor == pytest.approx(0.25, rel=0.05)


def test_metrics_agree_with_an_independent_computation():
    rng = np.random.default_rng(2)
    y, mu, var = calibrated(1000, rng, factor=2.0)
    m = 8
    # written differently: sort everything once, then reshape into equal bins (1000 / 8 = 125)
    order = np.argsort(var)
    e = (y - mu)[order].reshape(m, -1)
    v = var[order].reshape(m, -1)
    rmse = np.sqrt((e**2).mean(axis=1))
    rmv = np.sqrt(v.mean(axis=1))
    zz = e / np.sqrt(v)
    varz = ((zz - zz.mean(axis=1, keepdims=True)) ** 2).sum(axis=1) / (zz.shape[1] - 1)
    assert ence(y, mu, var, m) == pytest.approx(np.mean(np.abs(rmse - rmv) / rmv), rel=1e-12)
    assert zve(y, mu, var, m) == pytest.approx(np.exp(np.mean(np.abs(np.log(varz)))), rel=1e-12)
    mom = error_moments(y, mu, var, m)
    c = e - e.mean(axis=1, keepdims=True)
    sd = np.sqrt((c**2).mean(axis=1))
    assert mom["skewness"] == pytest.approx(np.mean((c**3).mean(axis=1) / sd**3), rel=1e-10)
    assert mom["kurtosis"] == pytest.approx(np.mean((c**4).mean(axis=1) / sd**4 - 3), rel=1e-10)
    assert mom["normalised_bias"] == pytest.approx(np.mean(np.abs(e.mean(axis=1)) / sd), rel=1e-10)


def test_bvs_makes_every_fitting_bin_exactly_calibrated():
    rng = np.random.default_rng(3)
    var = rng.uniform(0.2, 5.0, 5000)
    y_pred = np.zeros_like(var)
    y = rng.normal(size=var.size) * np.sqrt(var**1.5)  # miscalibration that grows with variance
    bvs = BinwiseVarianceScaler(n_bins=12, output="q1").fit(y, y_pred, var)
    corrected = bvs.transform(var)
    order = np.argsort(var, kind="stable")
    for b in np.array_split(order, 12):
        assert np.mean(y[b] ** 2 / corrected[b]) == pytest.approx(1.0, rel=1e-12)
    # and ENCE on the fitting set drops well below its raw value
    assert ence(y, y_pred, corrected, 12) < 0.2 * ence(y, y_pred, var, 12)


def test_bvs_apply_rule_and_json_round_trip():
    bvs = BinwiseVarianceScaler(
        n_bins=3, output="q2", bin_max_var=np.array([1.0, 2.0, 3.0]), factors=np.array([0.5, 0.7, 0.9])
    )
    np.testing.assert_allclose(
        bvs.transform(np.array([0.1, 1.0, 1.5, 2.0, 2.5, 99.0])), [0.05, 0.5, 1.05, 1.4, 2.25, 89.1]
    )
    back = BinwiseVarianceScaler.from_json(bvs.to_json())
    np.testing.assert_array_equal(back.factors, bvs.factors)
    assert back.output == "q2" and json.loads(bvs.to_json())["n_bins"] == 3
    with pytest.raises(CalibrationFormatError, match="non-decreasing"):
        BinwiseVarianceScaler.from_dict({**bvs.to_dict(), "bin_max_var": [3, 2, 1]})
    with pytest.raises(CalibrationFormatError, match="not JSON"):
        BinwiseVarianceScaler.from_json("{nope")


def test_uce_factor_minimises_uce():
    rng = np.random.default_rng(4)
    var = rng.uniform(0.2, 5.0, 4000)
    y = rng.normal(size=var.size) * np.sqrt(var**1.3)
    mu = np.zeros_like(y)
    s = GlobalScaler("uce", n_bins=20).fit(y, mu, var).factor
    bins = np.array_split(np.argsort(var, kind="stable"), 20)

    def uce(f):
        return sum(b.size * abs(np.mean(y[b] ** 2) - f * np.mean(var[b])) for b in bins) / var.size

    grid = np.linspace(0.2 * s, 3 * s, 4001)
    assert uce(s) <= min(uce(g) for g in grid) + 1e-12


def test_isotonic_and_bin_sweep_improve_a_miscalibrated_model():
    rng = np.random.default_rng(5)

    def draw(n):
        var = rng.uniform(0.2, 5.0, n)
        return rng.normal(size=n) * np.sqrt(0.3 * var**2), np.zeros(n), var

    corr, test = draw(10_000), draw(10_000)
    raw = ence(*test, 40)
    iso = IsotonicScaler().fit(*corr)
    assert ence(test[0], test[1], iso.transform(test[2]), 40) < 0.5 * raw
    sweep = choose_bin_count(corr, max_bins=20)  # cross-validated inside corr only
    assert sweep.chosen > 3  # variance-dependent miscalibration needs several bins
    bvs = BinwiseVarianceScaler(n_bins=sweep.chosen).fit(*corr)
    assert ence(test[0], test[1], bvs.transform(test[2]), 40) < 0.5 * raw

    # a constant miscalibration is fixed by one bin
    def const(n):
        var = rng.uniform(0.2, 5.0, n)
        return rng.normal(size=n) * np.sqrt(0.3 * var), np.zeros(n), var

    assert choose_bin_count(const(10_000), max_bins=10).chosen <= 2


def test_bvs_factors_equal_netcal_variance_scaling_per_bin():
    """Independent reference: netcal's VarianceScaling fitted on each bin; weight^2 = S_j."""
    netcal = pytest.importorskip("netcal.regression", reason="netcal (dev extra) is the cross-check")
    rng = np.random.default_rng(6)
    var = rng.uniform(0.2, 5.0, 3000)
    mu = rng.normal(size=var.size)
    y = mu + rng.normal(size=var.size) * np.sqrt(0.4 * var**1.4)
    bvs = BinwiseVarianceScaler(n_bins=7).fit(y, mu, var)
    for j, b in enumerate(np.array_split(np.argsort(var, kind="stable"), 7)):
        vs = netcal.VarianceScaling().fit((mu[b], np.sqrt(var[b])), y[b])
        assert float(np.ravel(vs._weight)[0]) ** 2 == pytest.approx(bvs.factors[j], rel=1e-10)
