"""Issue 14: metrics and BVS refuse bad input, ties are calibrated, floors are exact or resampled."""

from __future__ import annotations

import numpy as np
import pytest

from edge_runtime.variance_scaling import BinwiseVarianceScaler
from offline_tools.uncertainty.experiment import evaluate
from offline_tools.uncertainty.metrics import ence, zve


def _data(n, rng, shape=None):
    var = rng.uniform(0.2, 5.0, n)
    u = rng.normal(size=n) if shape is None else shape(n)
    mu = rng.normal(size=n)
    return mu + u * np.sqrt(var), mu, var


@pytest.mark.parametrize("metric", [ence, zve])
def test_metrics_refuse_nan_and_zero_variances_and_nan_values(metric):
    y, mu, var = _data(400, np.random.default_rng(0))
    for bad, match in ((0.0, r"var_pred must be > 0.*index 7"), (np.nan, r"var_pred has 1 non-finite.*index 7")):
        v = var.copy()
        v[7] = bad
        with pytest.raises(ValueError, match=match):
            metric(y, mu, v, 10)
    yy = y.copy()
    yy[3] = np.nan
    with pytest.raises(ValueError, match=r"y_true has 1 non-finite value\(s\), first at index 3"):
        metric(yy, mu, var, 10)


def test_zve_refuses_one_point_bins():
    y, mu, var = _data(40, np.random.default_rng(1))
    with pytest.raises(ValueError, match=r"ZVE needs at least 2 points per bin.*40 points in 40 bins"):
        zve(y, mu, var, 40)
    with pytest.raises(ValueError, match=r"at least 2 points per bin"):
        zve(y, mu, var, 21)  # 40 into 21 bins leaves some with one point
    assert np.isfinite(zve(y, mu, var, 20))


def test_bvs_fit_rejects_nan_truth_and_a_zero_factor():
    y, mu, var = _data(300, np.random.default_rng(2))
    yy = y.copy()
    yy[5] = np.nan
    with pytest.raises(ValueError, match=r"y_true must be finite, got nan at index 5"):
        BinwiseVarianceScaler(n_bins=3).fit(yy, mu, var)
    mm = mu.copy()
    mm[9] = np.inf
    with pytest.raises(ValueError, match=r"y_pred must be finite, got inf at index 9"):
        BinwiseVarianceScaler(n_bins=3).fit(y, mm, var)
    # a bin whose errors are all zero (the lowest-variance third predicted exactly)
    exact = y.copy()
    low = np.argsort(var)[:100]
    exact[low] = mu[low]
    with pytest.raises(ValueError, match=r"BVS bin 0 .* zero error on all its points"):
        BinwiseVarianceScaler(n_bins=3).fit(exact, mu, var)


def test_bvs_transform_rejects_negative_and_non_finite_variances():
    bvs = BinwiseVarianceScaler(n_bins=2, bin_max_var=np.array([1.0, 2.0]), factors=np.array([1.5, 2.0]))
    np.testing.assert_allclose(bvs.transform(np.array([0.0, 0.5, 3.0])), [0.0, 0.75, 6.0])
    for bad in (-1e-9, np.inf, np.nan):
        with pytest.raises(ValueError, match=r"predicted variances must be finite and >= 0"):
            bvs.transform(np.array([0.5, bad]))


def test_bvs_ties_across_a_bin_boundary_keep_every_bin_exactly_calibrated():
    """Variances on a coarse grid tie across the equal-count boundaries: every bin of the apply
    rule still has mean corrected z^2 = 1 on the fitting set (on main: 0.97 .. 1.05 here)."""
    rng = np.random.default_rng(3)
    var = np.round(rng.uniform(0.2, 5.0, 6000), 1)  # 49 distinct values, ties everywhere
    y = rng.normal(size=var.size) * np.sqrt(var**1.5)
    bvs = BinwiseVarianceScaler(n_bins=12).fit(y, np.zeros_like(y), var)
    corrected = bvs.transform(var)
    applied = np.searchsorted(bvs.bin_max_var, var, side="left")
    means = [np.mean(y[applied == j] ** 2 / corrected[applied == j]) for j in np.unique(applied)]
    np.testing.assert_allclose(means, 1.0, rtol=1e-12)
    assert bvs.factors.size <= 12


def test_gaussian_floors_are_exact_where_the_approximation_is_not():
    from offline_tools.uncertainty.metrics import gaussian_floors

    e5, z5 = gaussian_floors(5)
    assert z5 == pytest.approx(1.894, abs=1e-3) and np.exp(2 / np.sqrt(5 * np.pi)) == pytest.approx(1.656, abs=1e-3)
    assert e5 == pytest.approx(0.2516, abs=1e-4)
    e250, z250 = gaussian_floors(250)
    assert e250 == pytest.approx(1 / np.sqrt(250 * np.pi), rel=1e-3)
    assert z250 == pytest.approx(np.exp(2 / np.sqrt(250 * np.pi)), rel=1e-3)
    # Monte Carlo with equal variances per bin, k = 5: mean ln ZVE and mean ENCE match
    rng = np.random.default_rng(4)
    m, k = 400, 5
    lz, e = [], []
    for _ in range(20):
        var = np.repeat(rng.uniform(0.5, 2.0, m), k)
        y = rng.normal(size=var.size) * np.sqrt(var)
        lz.append(np.log(zve(y, np.zeros_like(y), var, m)))
        e.append(ence(y, np.zeros_like(y), var, m))
    assert np.exp(np.mean(lz)) == pytest.approx(z5, rel=0.01)
    assert np.mean(e) == pytest.approx(e5, rel=0.02)


def test_resampled_floor_follows_the_error_shape():
    from offline_tools.uncertainty.metrics import gaussian_floors, resampled_floors

    rng = np.random.default_rng(5)
    k, m = 250, 40
    gauss = _data(k * m, rng)
    f_g = resampled_floors(*gauss, m, rng, n_draws=60)
    g_e, g_z = gaussian_floors(k)
    assert f_g["ence_mean"] == pytest.approx(g_e, rel=0.1) and f_g["zve_mean"] == pytest.approx(g_z, rel=0.01)

    def student(n, df=5):  # unit variance, excess kurtosis 6
        return rng.standard_t(df, n) / np.sqrt(df / (df - 2))

    heavy = _data(k * m, rng, shape=student)
    f_t = resampled_floors(*heavy, m, rng, n_draws=60)
    assert f_t["shape_kurtosis"] > 2
    assert f_t["ence_mean"] > 1.2 * g_e and f_t["zve_mean"] > g_z
    assert f_t["zvar_band"][1] > f_g["zvar_band"][1]
    # a calibrated model with those tails scores near that floor, not near the Gaussian one
    e = np.mean([ence(*_data(k * m, rng, shape=student), m) for _ in range(20)])
    assert e == pytest.approx(f_t["ence_mean"], rel=0.15)


def test_folds_keep_groups_whole():
    from offline_tools.uncertainty.calibrators import _folds

    groups = np.repeat(np.arange(30), 7)
    folds = _folds(groups.size, 5, groups, np.random.default_rng(0))
    assert sorted(np.concatenate(folds).tolist()) == list(range(groups.size))
    for f in folds:
        rest = np.setdiff1d(np.arange(groups.size), f)
        assert not set(groups[f]) & set(groups[rest])


def test_bin_count_is_chosen_on_the_correction_set_only():
    """Changing the test set changes the scores but not the chosen count or the factors."""
    rng = np.random.default_rng(6)

    def draw(n, power):
        var = np.column_stack([rng.uniform(0.01, 1.0, n)])
        return rng.normal(size=(n, 1)) * np.sqrt(0.5 * var**power), np.zeros((n, 1)), var

    corr = draw(8000, 1.5)
    r_a, cals_a, _ = evaluate(corr, draw(8000, 1.5), ["q1"], eval_bins=40, max_bins=12)
    r_b, cals_b, _ = evaluate(corr, draw(8000, 1.0), ["q1"], eval_bins=40, max_bins=12)
    assert r_a["outputs"]["q1"]["bins"] == r_b["outputs"]["q1"]["bins"] >= 2
    np.testing.assert_array_equal(cals_a[0].factors, cals_b[0].factors)
    assert r_a["outputs"]["q1"]["ence"]["bvs"] != r_b["outputs"]["q1"]["ence"]["bvs"]


def test_run_up_resampled_floor_sees_dependent_errors():
    """Errors shared within a run-up scatter the metrics more than independent ones: the block
    bootstrap over run-ups reports a higher floor than the row resampling, on the same data."""
    from offline_tools.uncertainty.metrics import resampled_floors

    rng = np.random.default_rng(7)
    groups = np.repeat(np.arange(200), 50)  # 200 run-ups x 50 speeds, as the datasets
    var = rng.uniform(0.2, 5.0, groups.size)
    shared = rng.normal(size=200)[groups]
    u = np.sqrt(0.8) * shared + np.sqrt(0.2) * rng.normal(size=groups.size)  # unit variance, correlated
    y = u * np.sqrt(var)
    rows = resampled_floors(y, np.zeros_like(y), var, 40, rng, n_draws=40)
    runs = resampled_floors(y, np.zeros_like(y), var, 40, rng, n_draws=40, groups=groups)
    assert runs["ence_mean"] > 1.25 * rows["ence_mean"] and runs["zve_mean"] > rows["zve_mean"]
