"""`experiment-online` / `bench online`: run the comparison (comparison.py) and the coverage Monte Carlo, report.

Output (``out`` given): ``results.json`` (settings, machine, per-segment table, coverage, the
benchmark object), ``tracking.png`` (seed 0: truth, EKF mean and 95 % band, DRAM checkpoints
with 95 % bars, the alarm threshold) and ``latency.png`` (per-frame latency over all seeds).
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from ..calibration.dram import DramSettings
from ..common import log
from ..physics.rotor_model import load_model
from .comparison import compare_segments, coverage_monte_carlo, run_pipeline
from .scenario import load_scenario

__all__ = ["run_experiment", "TARGETS"]

TARGETS = {"max_mean_diff_in_dram_sd": "<= 1", "sd_ratio_min": ">= 0.7", "sd_ratio_max": "<= 1.4",
           "speedup": ">= 10000", "coverage_95": ">= 0.9"}


def run_experiment(scenario: str = "segments", seeds: int = 50, chains: int = 4, dram_burn: int = 2000,
                   dram_keep: int = 4000, bundle: str | None = None, out: Path | None = None) -> dict:
    """Everything the experiment reports; ``result["benchmark"]`` is the bench's JSON object."""
    from edge_runtime.bundle import load_bundle

    from ..physics.solver import ImbalanceSolver

    if seeds < 1 or chains < 2:
        raise ValueError(f"need seeds >= 1 and chains >= 2, got seeds={seeds}, chains={chains}")
    t_start = time.perf_counter()
    spec = load_model()
    sc = load_scenario(scenario, spec)
    solver = ImbalanceSolver(spec)
    b = load_bundle(bundle)
    settings = DramSettings(n_burn=dram_burn, n_keep=dram_keep)
    log(f"experiment-online: scenario {sc.name}, EKF run (seed 0)")
    records = run_pipeline(sc, solver, b, 0)
    log(f"experiment-online: DRAM on each of {len(sc.imbalance)} segments ({chains} chains x "
        f"{dram_burn}+{dram_keep} iterations)")
    segments = compare_segments(records, b, sc, np.random.default_rng(12345), settings, chains)
    log(f"experiment-online: coverage Monte Carlo over {seeds} seeds")
    cov = coverage_monte_carlo(sc, solver, b, range(1, seeds + 1))
    latencies = cov.pop("latencies_ms") + [r.total_ms for r in records]
    diffs = [d for s in segments for d in s["mean_diff_in_dram_sd"]]
    ratios = [r for s in segments for r in s["sd_ratio"]]
    t_diffs = [d for s in segments for d in s["tracker_mean_diff_in_dram_sd"]]
    t_ratios = [r for s in segments for r in s["tracker_sd_ratio"]]
    # the EKF's wall time per update: the mean over every frame of every run (seed 0's and the
    # coverage seeds', 75 x 51 frames for ``segments``), what a long-running edge-diag pays per frame.
    # It holds the few costly frames (the grid first fix; the mode check after a jump and the race
    # that follows); the median is a steady-state update. Seed 0's run alone (75 frames, the first
    # in the process: what was reported until 2026-12-16) is reported beside it; on its few costly
    # frames it varied by +-20 % from run to run (docs/hil.md).
    filter_ms = [r.filter_ms for r in records] + cov.pop("filter_ms")
    ekf = float(np.mean(filter_ms)) * 1e-3
    ekf_median = float(np.median(filter_ms)) * 1e-3
    ekf_seed0 = float(np.mean([r.filter_ms for r in records])) * 1e-3
    dram = float(np.mean([s["dram_s"] for s in segments]))
    bench = {
        "scenario": sc.name,
        "segments": len(segments),
        "max_mean_diff_in_dram_sd": float(max(diffs)),
        "max_mean_diff_in_dram_sd_magnitude": float(max(s["mean_diff_in_dram_sd"][0] for s in segments)),
        "sd_ratio_min": float(min(ratios)),
        "sd_ratio_max": float(max(ratios)),
        "tracker_max_mean_diff_in_dram_sd": float(max(t_diffs)),
        "tracker_sd_ratio_min": float(min(t_ratios)),
        "tracker_sd_ratio_max": float(max(t_ratios)),
        "ekf_s_per_update": ekf,
        "dram_s_per_update": dram,
        "speedup": dram / ekf,
        "ekf_s_per_update_median": ekf_median,
        "speedup_median": dram / ekf_median,
        "ekf_updates": len(filter_ms),
        "ekf_s_per_update_seed0": ekf_seed0,
        "speedup_seed0": dram / ekf_seed0,
        "coverage_95": cov["coverage_95"],
        "coverage_95_location": cov["coverage_95_location"],
        "coverage_95_per_frame": cov["coverage_95_per_frame"],
        "coverage_seeds": cov["seeds"],
        "dram_converged": all(s["dram_converged"] for s in segments),
        "p50_ms": float(np.percentile(latencies, 50)),
        "p99_ms": float(np.percentile(latencies, 99)),
        "targets": TARGETS,
        "wall_s": time.perf_counter() - t_start,
    }
    result = {
        "settings": {"scenario": Path(sc.source).name, "seeds": seeds, "chains": chains, "dram_burn": dram_burn,
                     "dram_keep": dram_keep, "bundle": b.path.name},
        "machine": {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": os.cpu_count()},
        "segments": segments, "coverage": cov, "benchmark": bench,
    }
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        _figures(out, sc, records, segments, b, latencies)
        (out / "results.json").write_text(json.dumps(result, indent=1) + "\n")
        log(f"experiment-online: wrote {out}/results.json, tracking.png, latency.png")
    return result


def _figures(out: Path, sc, records, segments, bundle, latencies) -> None:
    from .plots import latency_histogram, tracking_plot

    t = np.array([r.t_end_s for r in records])
    alarm = next((r.t_end_s for r in records if r.alarm), None)
    checkpoints = [{"t": s["t_end_s"], "mean": s["dram_mean"], "sd": s["dram_sd"]} for s in segments]
    tracking_plot(out / "tracking.png", t, np.stack([r.truth for r in records]), np.stack([r.mean for r in records]),
                  np.stack([r.lo95 for r in records]), np.stack([r.hi95 for r in records]),
                  bundle.config["filter"]["alarm"]["permissible_unbalance_kg_m"], checkpoints, alarm,
                  f"scenario '{sc.name}', seed 0: edge EKF vs DRAM at each segment's end")
    latency_histogram(out / "latency.png", latencies, 1e3 * float(bundle.config["time_budget_s"]))
