"""`offline-tools bench edge` on a few frames: the real pipeline in a child process, every key of its JSON."""

from __future__ import annotations

import json

from offline_tools import cli

KEYS = {"frames", "p50_ms", "p99_ms", "max_ms", "budget_ms", "over_budget", "floor_ms", "p99_over_floor",
        "frames_per_s", "peak_rss_mb", "startup_s", "cpu_p50_ms", "cpu_p99_ms", "cpu_p99_over_floor", "load_avg"}


def test_bench_edge_runs_the_pipeline_and_reports_its_keys(tmp_path, capsys):
    assert cli.main(["bench", "edge", "--frames", "40", "--work", str(tmp_path)]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert KEYS <= set(result)
    assert result["frames"] == 40 and result["dropped"] == 0 and result["decode_errors"] == {}
    # a frame's CPU time (one thread at a time) cannot exceed its wall time
    assert 0 < result["cpu_p50_ms"] <= 1.01 * result["p50_ms"] + 0.05
    assert 0 < result["floor_ms"] <= result["p50_ms"] and result["peak_rss_mb"] > 10 and result["startup_s"] > 0
    # exact-solver frames at magnitude 3e-4 kg m, 0.9 m: the estimate brackets them
    final = result["final"]
    assert final["magnitude"]["lo95"] <= 3e-4 <= final["magnitude"]["hi95"]
    assert final["location"]["lo95"] <= 0.9 <= final["location"]["hi95"]
    assert not list(tmp_path.iterdir())  # replay and output removed without --keep
