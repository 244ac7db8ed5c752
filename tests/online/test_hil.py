"""Hardware in the loop: sim-sensor and edge-diag as two processes over a real /dev/pts pty (and SLCAN on one).

Scenarios run accelerated (--speed-factor); bounds below were measured on these seeded scenarios
(2-vCPU workstation, shared): constant imbalance 3e-4 kg m, after 10 frames: coverage of the 95 %
interval 1.00 (blocks and SLCAN summaries), mean absolute error 3.0e-6 kg m, largest 5.5e-6 kg m;
step 1e-4 -> 5e-4 kg m at 30 s: the estimate was within 5 % of the new truth 6 frames after the
first frame holding the step, the alarm rose 10 frames after it.
"""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest
from hil import read_lines, run_pair, start_edge, start_sim, wait_for_lines

pytestmark = pytest.mark.skipif(not os.path.exists("/dev/ptmx"), reason="needs pseudo-terminals")

SETTLE = 10
"""Frames left out as the filter converges from the bundle's prior."""
MAE_BOUND = 1.0e-5
"""kg m: 3x the measured mean absolute error (3.0e-6) of the constant scenarios."""
RECONVERGE_FRAMES = 10
"""Frames after the step's first frame within which the estimate is within 5 % of the new truth (measured: 6)."""
ALARM_FRAMES = 15
"""Frames after the threshold crossing within which the alarm rises (measured: 10)."""


def _tracking(run, kind: str = "block") -> tuple[float, float]:
    truth = run.truth_of(kind)
    est = run.estimates[SETTLE:]
    inside = [e["parameters"]["magnitude"]["lo95"] <= truth[e["seq"]]["magnitude"]
              <= e["parameters"]["magnitude"]["hi95"] for e in est]
    err = [abs(e["parameters"]["magnitude"]["mean"] - truth[e["seq"]]["magnitude"]) for e in est]
    return float(np.mean(inside)), float(np.mean(err))


def test_constant_imbalance_over_a_pty(tmp_path):
    run = run_pair(tmp_path, "constant", "--speed-factor", "30")
    s = run.summary
    assert run.edge_code == 0, run.edge_stderr
    assert s["frames"] == s["diagnosed"] == run.sim_summary["sent"]["block"] == 75
    assert s["status_frames"] == run.sim_summary["sent"]["status"] and not s["decode_errors"] and s["lost"] == 0
    coverage, mae = _tracking(run)
    assert coverage >= 0.9 and mae < MAE_BOUND, (coverage, mae)


def test_step_reconverges_and_alarm_rises_after_the_crossing(tmp_path):
    run = run_pair(tmp_path, "step", "--speed-factor", "30")
    truth = run.truth_of()
    est = run.estimates
    threshold = est[0]["threshold"]
    first_step = next(i for i, e in enumerate(est) if truth[e["seq"]]["magnitude_max"] > 1e-4)
    crossing = next(i for i, e in enumerate(est) if truth[e["seq"]]["magnitude_max"] > threshold)
    assert first_step == crossing  # the step jumps over the threshold
    assert all(e["alarm"] == "ok" for e in est[:crossing]), "alarm before the truth crossed the threshold"
    close = [abs(e["parameters"]["magnitude"]["mean"] / 5e-4 - 1) < 0.05 for e in est]
    back = next(i for i in range(first_step, len(est)) if all(close[i:]))
    assert back - first_step <= RECONVERGE_FRAMES, back - first_step
    rise = next(i for i, e in enumerate(est) if e["alarm"] == "alarm")
    assert crossing < rise <= crossing + ALARM_FRAMES and all(e["alarm"] == "alarm" for e in est[rise:])


def test_faults_are_counted_and_tracking_recovers(tmp_path):
    run = run_pair(tmp_path, "faults", "--speed-factor", "20")
    s, f = run.summary, run.sim_summary["faults"]
    n = lambda kind: sum(f.get(kind, {}).values())  # noqa: E731
    assert run.edge_code == 0 and s["exit_reason"] == "idle", run.edge_stderr
    assert all(n(k) for k in ("drop", "bitflip", "truncate", "duplicate", "reorder", "stall_lost", "reopen_lost"))
    assert s["decode_errors"] == {"bad_crc": n("bitflip"), "truncated": n("truncate")}
    corrupted = {t["seq"] for t in run.truth if t["type"] == "block" and t["fault"] in ("bitflip", "truncate")}
    assert corrupted and not corrupted & {e["seq"] for e in run.estimates}, "a corrupted frame was diagnosed"
    # every frame that never arrived is a gap in seq; a reordered frame adds at most two more
    gaps = n("drop") + n("bitflip") + n("truncate") + n("stall_lost") + n("reopen_lost")
    assert gaps <= s["lost"] <= gaps + 2 * n("reorder"), (s["lost"], gaps)
    # a frame sent twice is a duplicate (same seq, not diagnosed twice); one held back arrives out of order
    assert s["duplicates"] == n("duplicate") and s["out_of_order"] == n("reorder")
    assert s["reconnects"] >= 1
    faulty = {t["seq"] for t in run.truth if t["type"] == "block" and 40.0 <= t["t_emit_s"] < 44.0}
    skipped = {e["seq"] for e in run.estimates if "node_fault" in e["flags"]}
    assert skipped and skipped <= faulty and s["skipped"] == {"node_fault": len(skipped)}
    assert all(not e["diagnosed"] for e in run.estimates if e["seq"] in skipped)
    last = run.estimates[-1]["parameters"]["magnitude"]
    assert last["lo95"] <= 3e-4 <= last["hi95"], last


def test_constant_imbalance_over_slcan_on_a_pty(tmp_path):
    run = run_pair(tmp_path, "can_constant", "--speed-factor", "20", "--baud", "115200", out="slcan-pty", can=True)
    s = run.summary
    assert s["frames"] == run.sim_summary["sent"]["summary"] == 75 and s["diagnosed"] == 75
    assert {e["method"] for e in run.estimates} == {"summary"}
    coverage, mae = _tracking(run, "summary")
    assert coverage >= 0.9 and mae < MAE_BOUND, (coverage, mae)


def test_kill_9_leaves_only_complete_lines(tmp_path):
    sim, _, _ = start_sim(tmp_path, "constant", "--speed-factor", "5")
    out = tmp_path / "edge.jsonl"
    edge = start_edge(["--port", str(tmp_path / "link")], out, "--fsync-interval", "0.2")
    try:
        wait_for_lines(out, 12)
        time.sleep(0.5)  # past the fsync interval: these lines are on disk
        before = out.read_bytes()
        wait_for_lines(out, before.count(b"\n") + 2)
        edge.send_signal(signal.SIGKILL)
        edge.wait(10)
    finally:
        sim.send_signal(signal.SIGTERM)
        sim.communicate(timeout=30)
        if edge.poll() is None:
            edge.kill()
    after = out.read_bytes()
    assert edge.returncode == -signal.SIGKILL
    assert after.startswith(before[: before.rfind(b"\n") + 1]), "a line written before the kill was lost"
    assert after.endswith(b"\n"), "a torn last line"
    lines = read_lines(out)
    assert len(lines) > before.count(b"\n") and all(r["type"] == "estimate" for r in lines)
    assert all(json.dumps(r) for r in lines)


def test_demo_accelerated(tmp_path):
    """The README's main command (offline-tools demo), at 30x real time."""
    from offline_tools.online.demo import run_demo

    summary = run_demo(tmp_path / "demo", "step", 30.0)
    assert summary["ok"], summary["text"]
    assert 30.0 <= summary["crossing_t_s"] < summary["alarm_t_s"] <= summary["crossing_t_s"] + 12.0
    assert (tmp_path / "demo" / "tracking.png").stat().st_size > 10_000
    assert summary["edge_summary"]["frames"] == summary["sensor"]["block"] == 75
