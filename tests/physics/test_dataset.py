"""Design of experiments and datasets: determinism, independence, format, sampling plan."""

from __future__ import annotations

import json

import numpy as np
import pytest

from offline_tools.physics.dataset import build_dataset, load_dataset, save_dataset
from offline_tools.physics.design_of_experiments import DesignSettings, location_vector, sample_design, speed_density

CRIT = np.array([474.0, 2144.0])


def test_same_seed_same_data_other_key_other_data(spec, solver):
    a = build_dataset(spec, solver, 1000, seed=11, spawn_key=3, criticals=CRIT)
    b = build_dataset(spec, solver, 1000, seed=11, spawn_key=3, criticals=CRIT)
    c = build_dataset(spec, solver, 1000, seed=11, spawn_key=4, criticals=CRIT)
    np.testing.assert_array_equal(a.X, b.X)
    np.testing.assert_array_equal(a.Y, b.Y)
    assert not np.array_equal(a.X, c.X)


def test_round_trip_and_metadata(tmp_path, spec, solver):
    ds = build_dataset(spec, solver, 500, seed=1, spawn_key=0, name="t", criticals=CRIT)
    path = save_dataset(ds, tmp_path / "t.npz")
    back = load_dataset(path)
    np.testing.assert_array_equal(back.X, ds.X)
    np.testing.assert_array_equal(back.Yc, ds.Yc)
    np.testing.assert_allclose(back.Y, np.abs(back.Yc), rtol=1e-15)
    m = back.meta
    assert m["inputs"] == ["magnitude", "location", "c_left", "c_right", "speed"]
    assert m["outputs"] == ["q1", "q2"]
    assert m["model"]["sha256"] == spec.source_sha256
    assert m["seed"] == {"entropy": 1, "spawn_key": [0]}
    assert m["solver_version"] and m["ranges"]["speed"] == [0.0, 4000.0]
    # the file is plain npz: readable without pickle
    with np.load(path, allow_pickle=False) as z:
        assert json.loads(str(z["meta"]))["n_points"] == 500


def test_values_equal_the_solver(spec, solver):
    ds = build_dataset(spec, solver, 100, seed=5, spawn_key=1, criticals=CRIT)
    ref = solver.response(ds.X[:, :4], ds.X[:, 4:5]).amplitude_um[:, 0, :]
    # same physics, different call layout (run-ups vs points): agree to round-off of the modal sums
    np.testing.assert_allclose(ds.Y, ref, rtol=1e-9)


def test_design_is_latin_and_uses_the_location_vector(spec):
    s = DesignSettings(speeds_per_query=10)
    params, speeds = sample_design(spec, 400 * 10, CRIT, np.random.default_rng(0), s)
    r = spec.ranges
    for j, name in ((0, "magnitude"), (2, "c_left"), (3, "c_right")):
        u = (params[:, j] - r[name].low) / (r[name].high - r[name].low)
        assert sorted(np.floor(u * 400).astype(int)) == list(range(400))  # one point per stratum
    locs = location_vector(spec, s)
    assert np.isin(params[:, 1], locs).all()
    on_disks = np.isin(params[:, 1], [d.x for d in spec.disks]).mean()
    assert on_disks == pytest.approx(24 / 49, abs=0.03)  # 6 disks x 4 copies among 49 entries
    assert speeds.shape == (400, 10) and speeds.min() >= 0 and speeds.max() <= 4000


def test_speeds_are_denser_near_critical_speeds(spec):
    grid, cdf = speed_density(spec, CRIT, DesignSettings())
    dens = np.gradient(cdf, grid)
    at = np.interp(CRIT, grid, dens)
    away = np.interp([1300.0, 3500.0], grid, dens)
    assert at.min() > 2 * away.max()


def test_points_must_fill_whole_queries(spec):
    with pytest.raises(ValueError, match="multiple of speeds_per_query"):
        sample_design(spec, 1001, CRIT, np.random.default_rng(0))


def test_corrupt_file_is_named(tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="bad.npz"):
        load_dataset(p)
