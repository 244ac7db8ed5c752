"""Stage 3 on the rig: the bundle's table, the replay frames, edge-diag against the static posterior, tracking."""

from __future__ import annotations

import json

import numpy as np
import pytest
from rig_fixtures import synthetic_rig, write_csv

from edge_runtime import tracker
from edge_runtime.bundle import load_bundle
from edge_runtime.protocol import summary_displacement_um
from edge_runtime.surrogate import SurrogateModel
from edge_runtime.tracker import filter_config, prior, track
from firmware_protocol import decode_frame, encode_frame
from offline_tools.bundle.influence_table import InfluenceTable, write_influence_bundle
from offline_tools.rig.calibration import dwell_speeds
from offline_tools.rig.dataset import SPEEDS, load_rig_data
from offline_tools.rig.edge_bundle import STATE, StageTwo, delta_names, rig_table
from offline_tools.rig.edge_comparison import (
    agreement,
    edge_estimates,
    frames_z,
    replay_conditions,
    run_edge_diag,
    static_gaussian,
)
from offline_tools.rig.forward import RigForward
from offline_tools.rig.posterior import to_real_design
from offline_tools.rig.replay import frame_x1_um, stream_frames
from offline_tools.rig.tracking import _first_of_last_run, reconvergence, segments, tracking_stream


def test_rig_table_is_the_calibrated_model_at_the_dwell_speeds():
    rec = load_rig_data()
    fw = RigForward(dwell_speeds(rec))
    theta = fw.nominal_theta()
    st = StageTwo(theta, 6.0, 1.5, 0.05, False, 1.1, 40.0, "test")
    table = rig_table(rec, st, "0" * 64, 1.9, speeds=np.arange(95.0, 136.0, 5.0))
    H = fw.influence(theta)[0]
    for k, s in enumerate(SPEEDS):
        i = int(np.argmin(np.abs(table.speeds - dwell_speeds(rec)[k])))
        np.testing.assert_allclose(table.G[i], to_real_design(H[k]), rtol=1e-9, atol=1e-12)
        v0 = rec.mean_x1("BASE", s)
        np.testing.assert_allclose(table.b[i], np.column_stack([v0.real, v0.imag]).ravel(), atol=1e-9)
        np.testing.assert_array_equal(table.Gc[i, :, :4], table.G[i])  # delta enters like the unbalance
        d = table.Gc[i, :, 4:].reshape(8, 2, 8)  # the response discrepancy of its own dwell speed only
        np.testing.assert_array_equal(d[:, k], np.eye(8))
        np.testing.assert_array_equal(d[:, 1 - k], 0.0)
    cov = np.diag(table.meta["consider_cov"])
    np.testing.assert_allclose(cov, [6.0**2 / 2] * 4 + [1.5**2 / 2] * 16)
    assert table.meta["sensor_noise_um"] == pytest.approx(0.05 / np.sqrt(2))
    assert table.meta["alarm"]["permissible_unbalance_kg_m"] == pytest.approx(6e-6)


def test_replayed_frames_carry_the_records_1x():
    rec = load_rig_data()
    rows = rec.campaign_order(["A003"])
    frames = stream_frames(rec, rows, node=7)
    assert [f.seq for f in frames] == list(range(6)) and all(f.node == 7 for f in frames)
    for f, r in zip(frames, rows, strict=True):
        back = decode_frame(encode_frame(f))  # what the edge decodes from the wire
        disp, has_phase = summary_displacement_um(back)
        assert has_phase
        np.testing.assert_allclose(disp, rec.x1[r], rtol=2e-4)
        np.testing.assert_allclose(disp, frame_x1_um(f), rtol=1e-6)
        assert back.speed_rad_s == pytest.approx(rec.rpm[r] * 2 * np.pi / 60, rel=1e-6)


def _toy_bundle(rig, tmp_path, tau: float, noise: float):
    """An influence-table bundle of the synthetic rig: A[s] at the two dwell speeds, delta as consider."""
    A, V0, *_ = rig
    w = np.array([90.0, 1005.0 * np.pi / 30, 1206.0 * np.pi / 30, 140.0])
    G = np.stack([to_real_design(A[s]) for s in ("N1", "N1", "N2", "N2")])
    b = np.stack([np.column_stack([V0[s].real, V0[s].imag]).ravel() for s in ("N1", "N1", "N2", "N2")])
    meta = {
        "name": "toy_rig", "model": {"name": "toy_rig", "sha256": "0" * 64},
        "state": [{"name": n, "unit": "g mm", "low": -80.0, "high": 80.0} for n in STATE],
        "consider": [{"name": n, "unit": "g mm", "low": -8 * tau, "high": 8 * tau} for n in delta_names()],
        "consider_mean": [0.0] * 4, "consider_cov": (np.eye(4) * tau**2 / 2).tolist(), "consider_unit": "g mm",
        "outputs": [{"name": f"p{j}_{p}", "channel": j, "part": part} for j in range(4)
                    for p, part in (("re", "real"), ("im", "imag"))],
        "sensor_noise_um": noise / np.sqrt(2),
        "alarm": {"permissible_unbalance_kg_m": 6e-6, "method": "test",
                  "quantity": {"planes": [["u1_re", "u1_im"], ["u2_re", "u2_im"]]}},
        "calibration": {"converged": True, "rhat_max": 1.0, "ess_bulk_min": 1e3, "source": "test"},
        "description": "synthetic rig",
    }
    table = InfluenceTable(w, b, G, G.copy(), np.zeros_like(b), meta)
    write_influence_bundle(table, tmp_path / "toy", "test", "test")
    return tmp_path / "toy"


def test_edge_diag_on_replays_agrees_with_the_static_posterior_and_tracks(tmp_path):
    rng = np.random.default_rng(5)
    rig = synthetic_rig(rng, offset_gmm=2.0, noise_um=0.05)
    rec = load_rig_data(write_csv(tmp_path / "f.csv", rig, rng))
    bundle_dir = _toy_bundle(rig, tmp_path, tau=2.0 * np.sqrt(2), noise=0.05 * np.sqrt(2))
    bundle = load_bundle(bundle_dir)
    conds = ["A003", "A012", "B030", "B044", "A008", "BLND01"]
    nodes = replay_conditions(rec, conds, tmp_path / "c.wire")
    records = run_edge_diag(bundle_dir, tmp_path / "c.wire", tmp_path / "c.jsonl")  # the edge-diag CLI, a child
    assert records[-1]["type"] == "summary" and records[-1]["diagnosed"] == 6 * len(conds)
    edge = edge_estimates(records, nodes)
    static = {c: static_gaussian(bundle, *frames_z(rec, rec.campaign_order([c]))) for c in conds}
    agree = agreement(edge, static)
    assert agree["max_abs_diff_in_static_sd"] < 0.1, agree
    assert 1.0 <= agree["sd_ratio_min"] and agree["sd_ratio_max"] < 1.05, agree  # the random walk's floor
    assert agree["static_max_abs_re_im_corr"] < 1e-3  # per disk circular: what disk_summary assumes
    for c in conds[:-1]:  # the truth inside 3 sd of each part (offsets drawn at 2 g mm, the model's tau)
        u = rec.condition_unbalance([c])[0]
        truth = np.column_stack([u.real, u.imag]).ravel()
        assert np.all(np.abs(edge[c].mean - truth) < 3 * edge[c].sd), (c, edge[c].mean, truth)

    # the same conditions as one running stream: a change at every condition, measured after each
    track = reconvergence(*tracking_stream(rec, conds[:-1], tmp_path / "t.wire", tmp_path / "t.jsonl", bundle_dir))
    assert track["frames"] == 30 and track["changes"] == 4 == len(track["per_change"])
    assert [c["condition"] for c in track["per_change"]] == conds[1:-1]
    counts = track["distribution"]["counts"]
    # the pipeline restarts a node of this bundle (acquire_frames = 0) from its prior during a run of
    # outliers (tracker.py): every change re-converges at its second frame, after one gated frame each
    # (without the restart, two of the four changes did not re-converge within their 6 frames)
    assert counts == {"2": 4, "never": 0} and track["outlier_frames"] == 4
    stream = [x for x in _records(tmp_path / "t.jsonl") if x.get("type") == "estimate"]
    assert track["outlier_frames"] == sum("outlier" in r["flags"] for r in stream[6:])  # after the first change
    for c in track["per_change"]:
        assert c["reconverged_at"] is None or 1 <= c["reconverged_at"] <= c["frames"]
        # re-converged implies both criteria from that frame on
        if c["reconverged_at"] is not None:
            assert c["truth_inside_from"] <= c["reconverged_at"] and c["near_static_from"] <= c["reconverged_at"]


def _records(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_segments_and_the_reconvergence_frame():
    assert segments(np.array(["a", "a", "b", "a", "a"])) == [(0, 2), (2, 3), (3, 5)]
    assert _first_of_last_run([False, True, False, True, True]) == 4
    assert _first_of_last_run([True, True, True]) == 1
    assert _first_of_last_run([True, True, False]) is None


_RIG_BUNDLE = """
b = load_bundle('exported/rk4_rig')
x = np.zeros((1, len(b.input_names))); x[0, -1] = 110.0
print(json.dumps({"kind": b.config["surrogate"]["kind"], "mean": b.predict(x)[0].tolist()}))
"""


def test_committed_rig_bundle_diagnoses_a_replay_through_edge_diag(tmp_path, run_isolated):
    """exported/rk4_rig loads where scipy and offline_tools cannot be imported; `offline-tools rig-replay`
    and `edge-diag --bundle exported/rk4_rig --replay FILE` (child processes) diagnose a condition."""
    import subprocess
    import sys

    from offline_tools.rig.edge_comparison import disk_summary

    got = run_isolated(_RIG_BUNDLE)
    assert got["kind"] == "influence_table" and len(got["mean"][0]) == 8
    replay = tmp_path / "a008.wire"
    r = subprocess.run([sys.executable, "-m", "offline_tools.cli", "rig-replay", "--conditions", "A008", "--out",
                        str(replay)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and json.loads(r.stdout.strip().splitlines()[-1])["frames"] == 6, r.stderr
    records = run_edge_diag("exported/rk4_rig", replay, tmp_path / "out.jsonl")
    assert records[-1]["type"] == "summary" and records[-1]["diagnosed"] == 6 and not records[-1]["skipped"]
    est = edge_estimates(records, {0: "A008"})["A008"]
    rec = load_rig_data()
    p_loaded, covered = disk_summary(est, rec.condition_unbalance(["A008"])[0])  # 60 g mm on disk 1, none on disk 2
    assert covered.all() and p_loaded[0] > 0.95
    # the alarm (6 g mm per disk) is held while acquiring (5 accepted updates), then raised
    est_records = records[:-1]
    assert all(r["threshold"] == pytest.approx(6.0) for r in est_records)
    assert [r["alarm"] for r in est_records] == ["ok"] * 4 + ["alarm"] * 2


def test_committed_rig_bundle_is_rebuilt_from_the_documented_stage_two():
    """`rig-table --calibration docs/rig/bench_rig.json` gives the committed graph back (float32 noise)."""
    from offline_tools.physics.rotor_model import load_model
    from offline_tools.rig.edge_bundle import stage_two
    from offline_tools.rig.forward import rig_model_path

    committed = load_bundle("exported/rk4_rig")
    spec = load_model(rig_model_path())
    table = rig_table(load_rig_data(), stage_two("docs/rig/bench_rig.json"), spec.source_sha256, spec.total_mass)
    assert committed.config["model"]["sha256"] == spec.source_sha256
    rng = np.random.default_rng(2)
    lo = np.array([i["low"] for i in committed.config["inputs"]])
    hi = np.array([i["high"] for i in committed.config["inputs"]])
    X = lo + rng.random((300, lo.size)) * (hi - lo)
    ref = np.array([table.evaluate(x[:4], x[4:-1], x[-1]) for x in X])
    np.testing.assert_allclose(committed.predict(X)[0], ref, atol=1e-4)  # um; responses up to ~100 um


def test_rig_replay_stream_is_one_node_in_campaign_order(tmp_path, capsys):
    from firmware_protocol import StreamDecoder
    from offline_tools.cli import main

    rec = load_rig_data()
    assert main(["rig-replay", "--conditions", "A003,A002", "--stream", "--out", str(tmp_path / "s.wire")]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["frames"] == 12 and out["nodes"] == {"0": ["A003", "A002"]}
    frames = StreamDecoder().feed((tmp_path / "s.wire").read_bytes())
    rows = rec.campaign_order(["A003", "A002"])
    assert np.all(np.diff(rec.acquired_s[rows]) > 0)  # acquisition order, whichever order was asked
    assert [f.seq for f in frames] == list(range(12)) and {f.node for f in frames} == {0}
    np.testing.assert_allclose([frame_x1_um(f) for f in frames], rec.x1[rows], rtol=2e-4)
    assert main(["rig-replay", "--conditions", "A003,NOPE", "--out", str(tmp_path / "x.wire")]) == 2
    assert "unknown condition ids ['NOPE']" in capsys.readouterr().err


def test_stage_two_cache_round_trip_and_mismatch(tmp_path):
    import argparse

    from offline_tools.rig.calibration import RigCalibration
    from offline_tools.rig.commands import _stage2

    rng = np.random.default_rng(0)
    draws = rng.normal(size=(2, 10, 10))
    cal = RigCalibration(draws, np.arange(9.0), np.zeros(9), 0.05, np.array([0.1, 0.2]),
                         {"converged": False, "parameters": {"a": {"rhat": 1.2, "ess_bulk": 30.0}}}, 1.5)
    path = cal.save(tmp_path / "c.npz", {"burn": 1}, rng.bit_generator.state)
    back, settings, state = RigCalibration.load(path)
    np.testing.assert_array_equal(back.draws, draws)
    assert settings == {"burn": 1} and state == rng.bit_generator.state and back.convergence_figures() == (1.2, 30.0)
    args = argparse.Namespace(rig_burn=5, rig_keep=5, rig_chains=2, rig_starts=1, rig_maxfev=1, rig_seed=0,
                              rig_stage2=str(path))
    with pytest.raises(ValueError, match="was made with"):
        _stage2(args, None, load_rig_data())


def _restart_setup(tmp_path):
    """The restart tests' synthetic rig: (records, toy bundle, its model, its filter settings)."""
    rng = np.random.default_rng(5)
    rig = synthetic_rig(rng, offset_gmm=2.0, noise_um=0.05)
    rec = load_rig_data(write_csv(tmp_path / "f.csv", rig, rng))
    bundle = load_bundle(_toy_bundle(rig, tmp_path, tau=2.0 * np.sqrt(2), noise=0.05 * np.sqrt(2)))
    model = SurrogateModel(bundle)
    return rec, bundle, model, filter_config(bundle, model)


def test_a_run_of_outliers_restarts_the_filter_from_the_prior(tmp_path):
    """Weight changes on a running rotor (tracker.py, "Restart during a run"): with the bundle's prior as
    ``restart`` the filter gates only a change's first frame and matches the static posterior of the frames
    since the change from the second on; without it (the control) it stays gated and off for most of them."""
    rec, bundle, model, cfg = _restart_setup(tmp_path)
    rows = rec.campaign_order(["A003", "A012", "B030", "B044", "A008"])
    z, w = frames_z(rec, rows)
    cond = rec.condition[rows]

    def run(restart):
        """Per frame: (gated, reacquired, largest |filter mean - static mean| in static sd since the change)."""
        state, out = prior(bundle, model), []
        for j in range(w.size):
            state, r = track(state, z[j], w[j], model, cfg, restart=restart)
            a = int(np.flatnonzero(cond[: j + 1] != cond[j])[-1]) + 1 if np.any(cond[: j + 1] != cond[j]) else 0
            ref = static_gaussian(bundle, z[a : j + 1], w[a : j + 1])
            out.append((not r.info.updated, r.reacquired, float(np.max(np.abs(state.x - ref.mean) / ref.sd))))
        return out

    with_restart, control = run(prior(bundle, model)), run(None)
    for a, b in segments(cond)[1:]:  # four changes of 6 frames, steps of 24-60 g mm
        seg = with_restart[a:b]
        assert seg[0][0] and not seg[0][1]  # the first frame after a change is gated: one frame may be a glitch
        assert seg[1][1] and not any(g for g, _, _ in seg[1:])  # the second restarts; none gated after it
        assert max(d for *_, d in seg[1:]) < 0.5, seg
        assert not any(r for _, r, _ in control[a:b])
    # the control (no restart): the filter is gated on most frames after a change and off the static posterior
    assert sum(g for g, _, _ in control[6:]) >= 16
    assert sum(d > 1.0 for *_, d in control[6:]) >= 16


def test_one_stray_frame_does_not_restart_the_filter(tmp_path):
    """One frame of another condition in the stream (another node's frame under this node's id, at the same
    speed) is gated and forgotten: the prior explains it, but a restart needs ``RESTART_RUN`` = 2 gated frames
    in a row (the control: with 1 it restarts on that frame)."""
    rec, bundle, model, cfg = _restart_setup(tmp_path)
    z, w = frames_z(rec, rec.campaign_order(["A008"]))
    z_other, w_other = frames_z(rec, rec.campaign_order(["B044"]))
    assert w_other[2] == w[2]
    zg = z.copy()
    zg[2] = z_other[2]
    clean = np.delete(np.arange(w.size), 2)
    ref = static_gaussian(bundle, z[clean], w[clean])
    state, start = prior(bundle, model), prior(bundle, model)
    for j in range(w.size):
        state, r = track(state, zg[j], w[j], model, cfg, restart=start)
        assert r.info.updated == (j != 2) and not r.reacquired
    assert np.all(np.abs(state.x - ref.mean) < 0.5 * ref.sd)
    # the same frames with a restart after one gated frame: the glitch frame restarts the filter
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(tracker, "RESTART_RUN", 1)
        state = prior(bundle, model)
        restarted = []
        for j in range(w.size):
            state, r = track(state, zg[j], w[j], model, cfg, restart=start)
            restarted.append(r.reacquired)
    assert restarted[2]


def test_bench_generators_are_distinct_and_clear_of_the_inner_cross_validations():
    """Each consumer after stage 2 has its own generator key (docs/rig/headline_protocol.md); keys 0-6 are the
    inner cross-validations' (5 outer folds, the extrapolating split, the deployable model)."""
    from offline_tools.rig.commands import STREAMS

    keys = list(STREAMS.values())
    assert len(set(keys)) == len(keys) and min(keys) > 6
