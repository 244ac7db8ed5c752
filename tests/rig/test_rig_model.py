"""The rig's physics forward model, the stage-2 likelihood and the estimators on small fixtures."""

from __future__ import annotations

import numpy as np
import pytest
from rig_fixtures import synthetic_rig, write_csv

from offline_tools.rig.calibration import CAL_NAMES, TrialLikelihood, calibrate, sensor_noise_um
from offline_tools.rig.dataset import SPEEDS, load_rig_data
from offline_tools.rig.estimators import affine_influence, diagnose_conditions
from offline_tools.rig.forward import THETA_NAMES, RigForward

W = np.array([105.2, 126.3])  # rad/s, the campaign's dwell speeds


@pytest.fixture(scope="module")
def forward():
    return RigForward(W)


def test_influence_is_the_solver_transfer_in_the_probe_convention(forward):
    theta = forward.nominal_theta()
    H = forward.influence(theta)[0]  # (S, 4, 2) um per g mm
    assert H.shape == (2, 4, 2)
    # probes on nodes, no rotation, no lag: conj of the solver's node response, 1e6 um/m x 1e-6 kg m per g mm
    T = forward.solver.unbalance_transfer(forward.locations, W, forward.supports(theta))[0]
    node = int(np.argmin(np.abs(forward.nodes_x - 0.12)))
    np.testing.assert_allclose(H[:, 0], np.conj(T[:, 2 * node]), rtol=1e-12)
    np.testing.assert_allclose(H[:, 1], np.conj(T[:, 2 * node + 1]), rtol=1e-12)
    # the phase lag rotates every coefficient; a 90 deg pair angle turns the x probe into the y probe
    lag = theta.copy()
    lag[THETA_NAMES.index("phase_lag_deg")] = 30.0
    np.testing.assert_allclose(forward.influence(lag)[0], H * np.exp(1j * np.radians(30.0)), rtol=1e-12)
    turned = theta.copy()
    turned[THETA_NAMES.index("probe_angle_deg")] = 90.0
    np.testing.assert_allclose(forward.influence(turned)[0][:, 0], H[:, 1], atol=1e-12 * np.abs(H).max())
    # between nodes the plane is interpolated, so the response is continuous in its position
    a, b = theta.copy(), theta.copy()
    a[THETA_NAMES.index("probe1_x_m")], b[THETA_NAMES.index("probe1_x_m")] = 0.1249999, 0.1250001
    assert np.abs(forward.influence(a) - forward.influence(b)).max() < 1e-5 * np.abs(H).max()
    with pytest.raises(ValueError, match="theta must be finite"):
        forward.influence(np.full(9, np.nan))


def _physics_rig_file(tmp_path, forward, theta, rng, offset=0.0, noise=0.02):
    """A synthetic campaign whose influence matrices are the physics model's at theta."""
    A, V0, conds, _, _ = synthetic_rig(rng, offset_gmm=offset, noise_um=noise)
    H = forward.influence(theta)[0]
    return load_rig_data(
        write_csv(tmp_path / "f.csv", ({s: H[k] for k, s in enumerate(SPEEDS)}, V0, conds, offset, noise), rng)
    )


def test_trial_likelihood_prefers_the_true_parameters(tmp_path, forward):
    rng = np.random.default_rng(5)
    theta = forward.nominal_theta()
    theta[THETA_NAMES.index("log10_kx_out")] = 5.0
    rec = _physics_rig_file(tmp_path, forward, theta, rng)
    sigma = sensor_noise_um(rec, ["BASE", "A007", "A015"])
    assert 0.01 < sigma < 0.04  # the fixture's noise is 0.02 um per part: E|e|^2 = 2 * 0.02^2
    lik = TrialLikelihood(forward, rec, sigma)
    z_true = np.append(np.delete(theta, THETA_NAMES.index("log10_c")), [0.0, -1.5])
    z_off = z_true.copy()
    z_off[CAL_NAMES.index("log10_kx_out")] = 6.0
    lp = lik.log_likelihood(np.stack([z_true, z_off]))
    assert lp[0] > lp[1] + 10


def test_a_short_calibration_runs_and_reports(tmp_path, forward):
    from offline_tools.calibration.dram import DramSettings

    rng = np.random.default_rng(6)
    rec = _physics_rig_file(tmp_path, forward, forward.nominal_theta(), rng)
    cal = calibrate(forward, rec, rng, DramSettings(n_burn=40, n_keep=40), chains=2, n_starts=2, maxfev=60)
    assert cal.draws.shape == (2, 40, len(CAL_NAMES)) and np.all(np.isfinite(cal.draws))
    assert set(cal.summary()) == set(CAL_NAMES) and cal.theta_median.shape == (len(THETA_NAMES),)


def test_affine_influence_recovers_the_rig_and_its_mounting_scatter(tmp_path):
    rng = np.random.default_rng(7)
    rig = synthetic_rig(rng, offset_gmm=4.0, noise_um=0.01)
    rec = load_rig_data(write_csv(tmp_path / "f.csv", rig, rng))
    train = rec.conditions(labelled=True)
    model = affine_influence(rec, train)
    A = rig[0]
    for s in SPEEDS:
        assert np.abs(model.A[s] - A[s]).max() < 0.3 * np.abs(A[s]).max()
    # the fixture's offsets are 4 (N(0,1) + i N(0,1)) g mm: E|delta|^2 = 32, tau ~ 5.7 (7 conditions: rough)
    assert 2.0 < model.prior.tau_gmm < 10.0
    posts = diagnose_conditions(model, rec, ["A008", "A012"], rng)
    assert posts[0].p_loaded[0] > 0.9 and posts[1].p_loaded[1] > 0.9


def test_bench_rig_prints_the_issue_keys_and_writes_blind_predictions(tmp_path, capsys):
    import csv
    import json

    from offline_tools.cli import main

    rng = np.random.default_rng(8)
    A, V0, conds, _, _ = synthetic_rig(rng, offset_gmm=2.0, noise_um=0.02)
    extra = {f"X{k:03d}": (np.array([12.0 * (k % 3), 24j * (k % 2)]), "B_phase") for k in range(1, 9)}
    path = write_csv(tmp_path / "f.csv", (A, V0, {**conds, **extra}, 2.0, 0.02), rng, blind=2)
    blind = tmp_path / "blind.csv"
    argv = [
        "bench",
        "rig",
        "--rig-data",
        str(path),
        "--rig-burn",
        "30",
        "--rig-keep",
        "30",
        "--rig-chains",
        "2",
        "--rig-starts",
        "2",
        "--rig-maxfev",
        "40",
        "--blind-out",
        str(blind),
        "--blind-edge-out",
        str(tmp_path / "blind_edge.csv"),
    ]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("n_conditions", "icm_mae_gmm", "icm_crosstalk_gmm", "icm_localisation", "cv_extrapolating_r2pred"):
        assert key in out
    for variant in ("primary", "cv"):
        assert {"mae_gmm", "crosstalk_gmm", "localisation", "phase_err_deg_hi", "coverage_95"} <= set(out[variant])
    assert out["n_conditions"] == len(conds) + len(extra) - 3
    sel = out["cv_selection"]  # the inner-CV choice per fold, among the candidates all scored beside it
    assert len(sel["folds"]) == 5 and all(f["selected"] in sel["candidates"] for f in sel["folds"])
    assert sel["deploy_selected"] in sel["candidates"] and "mae_gmm" in out["primary_logscale_median"]
    edge = out["edge"]  # stage 3: edge-diag on the replays, against the static posterior, and the stream
    assert edge["edge_diag"]["diagnosed"] == 6 * (out["n_conditions"] + 2) and edge["agreement_scored"]["conditions"]
    assert {"mae_gmm", "crosstalk_gmm", "coverage_95"} <= set(edge["scored"]) and "bootstrap_95" in edge
    assert edge["tracking"]["changes"] == out["n_conditions"] - 1
    edge_rows = list(csv.DictReader((tmp_path / "blind_edge.csv").open()))
    assert [r["condition_id"] for r in edge_rows] == ["BLND01", "BLND01", "BLND02", "BLND02"]
    rows = list(csv.DictReader(blind.open()))
    assert [(r["condition_id"], r["disk"]) for r in rows] == [
        ("BLND01", "1"),
        ("BLND01", "2"),
        ("BLND02", "1"),
        ("BLND02", "2"),
    ]
    for r in rows:
        assert float(r["magnitude_q025_gmm"]) <= float(r["magnitude_q975_gmm"]) and 0 <= float(r["p_loaded_6gmm"]) <= 1


def test_least_squares_reference_is_exact_on_a_noiseless_linear_rig(tmp_path):
    from offline_tools.rig.estimators import least_squares_estimates

    rng = np.random.default_rng(9)
    rec = load_rig_data(write_csv(tmp_path / "f.csv", synthetic_rig(rng), rng))
    model = affine_influence(rec, rec.conditions(labelled=True))
    conds = ["A003", "B030", "B044"]
    np.testing.assert_allclose(least_squares_estimates(model, rec, conds), rec.condition_unbalance(conds), atol=1e-8)
