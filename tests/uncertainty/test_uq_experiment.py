"""The uncertainty experiment on synthetic predictions: BVS beats raw, calibrators round-trip."""

from __future__ import annotations

import numpy as np

from offline_tools.uncertainty.experiment import evaluate, load_calibrators, save_calibrators, write_figures


def _draw(n, rng):
    var = np.column_stack([rng.uniform(0.01, 1.0, n), rng.uniform(0.01, 1.0, n)])
    mu = rng.normal(size=(n, 2))
    # output 0: variance-dependent miscalibration; output 1: a constant factor
    err = rng.normal(size=(n, 2)) * np.sqrt(np.column_stack([0.5 * var[:, 0] ** 1.5, 0.3 * var[:, 1]]))
    return mu + err, mu, var


def test_evaluate_writes_calibrators_and_figures(tmp_path):
    rng = np.random.default_rng(0)
    corr, test = _draw(8000, rng), _draw(8000, rng)
    report, cals, sweeps = evaluate(corr, test, ["q1", "q2"], eval_bins=40, max_bins=15)
    for name in ("q1", "q2"):
        r = report["outputs"][name]
        assert r["ence"]["bvs"] < r["ence"]["raw"] and r["zve"]["bvs"] < r["zve"]["raw"]
    # the variance-dependent miscalibration needs several bins (the 1-SE rule may still give
    # the constant one a few, by chance: then BVS must stay as good as one global factor)
    assert report["outputs"]["q1"]["bins"] >= 3
    r2 = report["outputs"]["q2"]
    assert r2["ence"]["bvs"] <= r2["ence"]["s_nll"] + report["floor_gaussian"]["ence"]
    path = save_calibrators(tmp_path / "bvs.json", cals, {"surrogate": "synthetic"})
    back = load_calibrators(path)
    np.testing.assert_array_equal(back[0].factors, cals[0].factors)
    speeds = np.linspace(0, 4000, 20)
    figs = write_figures(
        tmp_path,
        corr,
        test,
        report,
        cals,
        sweeps,
        ["q1", "q2"],
        runup=(speeds, test[0][:20], test[1][:20], test[2][:20]),
    )
    assert all(p.stat().st_size > 1000 for p in figs)
