"""The online experiment's pieces on a short scenario: the static posterior, the comparison, the report's keys."""

from __future__ import annotations

import json

import numpy as np
import pytest
from online_fixtures import doc

from edge_runtime.bundle import load_bundle
from offline_tools.calibration.dram import DramSettings
from offline_tools.online.comparison import _Posterior, compare_segments, run_pipeline, segment_frames
from offline_tools.online.demo import verdict
from offline_tools.online.experiment import run_experiment
from offline_tools.online.scenario import parse_scenario

SHORT = doc(
    imbalance=[{"duration_s": 8.4, "magnitude": 3e-4, "location": 0.8},
               {"duration_s": 7.6, "magnitude": 5e-4, "location": 0.8}],
    speed=[{"duration_s": 16.0, "rad_s": 3000.0, "variation_rad_s": 300.0, "variation_period_s": 8.0}],
    signal={"harmonics": [0.5, 0.3], "snr_db": 30.0, "speed_drift": 0.005},
)


@pytest.fixture(scope="module")
def bundle():
    return load_bundle()


def test_posterior_is_highest_near_the_truth(spec, solver, bundle):
    sc = parse_scenario(SHORT, spec)
    recs = segment_frames(run_pipeline(sc, solver, bundle, 0), 0)
    post = _Posterior(bundle, np.stack([r.z for r in recs]), np.array([r.speed_rad_s for r in recs]))
    truth = np.array([3e-4, 0.8, *post.mu_c])
    u = (truth - post.low) / post.span
    off = u.copy()
    off[0] += 0.02  # magnitude 2e-5 kg m too high
    lp = post(np.stack([u, off, np.full(4, 1.5)]))
    assert lp[0] > lp[1] + 10 and lp[2] == -np.inf


def test_compare_segments_reports_each_segment(spec, solver, bundle):
    sc = parse_scenario(SHORT, spec)
    recs = run_pipeline(sc, solver, bundle, 0)
    assert {r.segment for r in recs} == {0, 1, -1}  # one block straddles the change
    out = compare_segments(recs, bundle, sc, np.random.default_rng(0), DramSettings(n_burn=150, n_keep=150), chains=2)
    assert [s["segment"] for s in out] == [0, 1]
    for s, truth in zip(out, (3e-4, 5e-4), strict=True):
        assert s["frames"] == len(segment_frames(recs, s["segment"]))
        assert abs(s["dram_mean"][0] - truth) < 0.05 * truth  # DRAM on the frames finds the true magnitude
        assert len(s["mean_diff_in_dram_sd"]) == len(s["sd_ratio"]) == len(s["tracker_sd_ratio"]) == 2
        assert s["dram_s"] > 0 and s["ekf_s_per_update"] > 0
        # the static EKF (Q = 0) keeps every frame's information; the random-walk tracker forgets
        assert abs(s["ekf_mean"][0] - truth) < 3 * s["ekf_sd"][0] + 0.01 * truth
        assert s["ekf_sd"][0] < s["tracker_sd"][0]


def test_run_experiment_writes_the_report(tmp_path, spec):
    sc = tmp_path / "short.toml"
    sc.write_text(_toml(SHORT))
    res = run_experiment(str(sc), seeds=1, chains=2, dram_burn=100, dram_keep=100, out=tmp_path / "out")
    b = res["benchmark"]
    for key in ("max_mean_diff_in_dram_sd", "sd_ratio_min", "sd_ratio_max", "ekf_s_per_update", "dram_s_per_update",
                "speedup", "coverage_95", "tracker_max_mean_diff_in_dram_sd", "tracker_sd_ratio_min",
                "tracker_sd_ratio_max"):
        assert isinstance(b[key], float), key
    assert b["speedup"] == pytest.approx(b["dram_s_per_update"] / b["ekf_s_per_update"])
    assert 0.0 <= b["coverage_95"] <= 1.0 and res["coverage"]["checkpoints"] == 2
    assert json.loads((tmp_path / "out" / "results.json").read_text())["benchmark"] == b
    assert (tmp_path / "out" / "tracking.png").stat().st_size > 10_000
    assert (tmp_path / "out" / "latency.png").stat().st_size > 5_000


def _toml(d: dict) -> str:
    out = []
    for k, v in d.items():
        if isinstance(v, list):
            for item in v:
                out.append(f"[[{k}]]\n" + "".join(f"{a} = {json.dumps(b)}\n" for a, b in item.items()))
        else:
            out.append(f"[{k}]\n" + "".join(f"{a} = {json.dumps(b)}\n" for a, b in v.items()))
    return "\n".join(out)


def test_demo_verdict():
    truth = {k: {"t_start_s": 0.8 * k, "duration_s": 0.8, "magnitude_max": 1e-4 if k < 5 else 5e-4} for k in range(10)}
    est = lambda alarms: [{"seq": k, "threshold": 2e-4, "alarm": "alarm" if a else "ok"}  # noqa: E731
                          for k, a in enumerate(alarms)]
    v = verdict(est([0] * 7 + [1] * 3), truth)
    assert v["ok"] and v["delay_frames"] == 2 and v["crossing_t_s"] == pytest.approx(4.8)
    assert not verdict(est([0] * 3 + [1] * 7), truth)["ok"]  # before the crossing
    assert not verdict(est([0] * 10), truth)["ok"]  # never
    truth_low = {k: {**t, "magnitude_max": 1e-4} for k, t in truth.items()}
    assert verdict(est([0] * 10), truth_low)["ok"]
