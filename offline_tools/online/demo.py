"""`offline-tools demo`: the product in one minute, on the default bundle, with nothing to prepare.

``sim-sensor`` plays the shipped step scenario (a blade fragment lost at t = 30 s: the imbalance
jumps over the ISO 21940-11 limit) in real time into a new pseudo-terminal; ``edge-diag`` reads it
as it would read /dev/ttyUSB0, prints one line per frame (estimate, 95 % interval, P(exceed),
alarm state) and appends the JSON lines to a file. At the end: whether the alarm rose after the true
imbalance crossed the threshold (and how long after), never before, and a tracking plot.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

__all__ = ["run_demo", "verdict"]


def _env() -> dict:
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def verdict(estimates: list[dict], truth: dict[int, dict]) -> dict:
    """When the truth crossed the threshold and when the alarm rose (scenario time at the frame's end, s)."""
    threshold = estimates[0]["threshold"]
    t_end = lambda e: truth[e["seq"]]["t_start_s"] + truth[e["seq"]]["duration_s"]  # noqa: E731
    cross = next((e for e in estimates if truth[e["seq"]]["magnitude_max"] > threshold), None)
    alarm = next((e for e in estimates if e["alarm"] == "alarm"), None)
    out = {"threshold_kg_m": threshold, "crossing_t_s": None if cross is None else t_end(cross),
           "alarm_t_s": None if alarm is None else t_end(alarm), "frames": len(estimates)}
    if alarm is None:
        out["ok"] = cross is None
        out["text"] = "no alarm" + (" (correct: the imbalance stayed below the limit)" if cross is None else
                                    f" although the imbalance crossed the limit at {out['crossing_t_s']:.1f} s")
    elif cross is None or out["alarm_t_s"] < out["crossing_t_s"]:
        out["ok"] = False
        out["text"] = f"ALARM TOO EARLY at {out['alarm_t_s']:.1f} s, before the imbalance crossed the limit"
    else:
        n = estimates.index(alarm) - estimates.index(cross)
        out["ok"] = True
        out["delay_s"] = out["alarm_t_s"] - out["crossing_t_s"]
        out["delay_frames"] = n
        out["text"] = (f"alarm raised at {out['alarm_t_s']:.1f} s, {out['delay_s']:.1f} s ({n} frames) after the "
                       f"imbalance crossed the ISO 21940-11 limit ({threshold * 1e6:.0f} g mm) at "
                       f"{out['crossing_t_s']:.1f} s; never before it")
    return out


def _relay(stream, sim: subprocess.Popen) -> None:
    """Show edge-diag's per-frame lines and its warnings, but not the link loss when the sensor ends.

    The demo's sensor injects no faults, so the only link loss is the simulated node going away at the end.
    """
    for line in stream:
        if line.startswith("node ") or (sim.poll() is None and " INFO " not in line and "link lost" not in line):
            print(line, end="", file=sys.stderr, flush=True)


def run_demo(out: Path, scenario: str = "step", speed_factor: float = 1.0) -> dict:
    """Run the demo; returns the summary (also written to out/summary.json)."""
    from .plots import tracking_plot

    out.mkdir(parents=True, exist_ok=True)
    estimates_path, truth_path = out / "estimates.jsonl", out / "truth.jsonl"
    for p in (estimates_path, truth_path):
        p.unlink(missing_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        link = str(Path(tmp) / "sensor")
        edge = subprocess.Popen(
            [sys.executable, "-m", "edge_runtime.cli", "--port", link, "--wait-for-port", "--live", "--output",
             str(estimates_path), "--idle-exit", "2", "--fsync-interval", "1"],
            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=_env())
        sim = subprocess.Popen(
            [sys.executable, "-m", "offline_tools.online.sim_sensor", scenario, "--out", "pty", "--link", link,
             "--truth", str(truth_path), "--speed-factor", str(speed_factor)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
        relay = threading.Thread(target=_relay, args=(edge.stderr, sim), daemon=True)
        relay.start()
        ready = json.loads(sim.stdout.readline() or "{}")
        if ready.get("event") == "ready":
            print(f"demo: simulated sensor on {ready['path']} ({scenario} scenario, {speed_factor:g}x real time); "
                  "edge-diag reading it:", file=sys.stderr, flush=True)
        sim_out, sim_err = sim.communicate()
        edge.wait(timeout=60)
        relay.join(timeout=5)
    if sim.returncode != 0:
        raise RuntimeError(f"sim-sensor failed: {sim_err.strip()}")
    lines = [json.loads(x) for x in estimates_path.read_text().splitlines()]
    estimates = [r for r in lines if r["type"] == "estimate"]
    if not estimates:
        raise RuntimeError("edge-diag produced no estimate")
    truth = {t["seq"]: t for t in map(json.loads, truth_path.read_text().splitlines()) if t["type"] == "block"}
    v = verdict(estimates, truth)
    names = list(estimates[0]["parameters"])
    t = np.array([truth[e["seq"]]["t_start_s"] + truth[e["seq"]]["duration_s"] for e in estimates])
    par = lambda k: np.array([[e["parameters"][n][k] for n in names] for e in estimates])  # noqa: E731
    true = np.array([[truth[e["seq"]]["magnitude"], truth[e["seq"]]["location"]] for e in estimates])
    png = tracking_plot(out / "tracking.png", t, true[:, : len(names)], par("mean"), par("lo95"), par("hi95"),
                        v["threshold_kg_m"], None, v.get("alarm_t_s"),
                        f"demo: '{scenario}' scenario through a pty, edge-diag on the default bundle")
    last = lines[-1] if lines[-1]["type"] == "summary" else {}
    summary = {**v, "estimates_file": str(estimates_path), "plot": str(png),
               "edge_summary": {k: last.get(k) for k in ("frames", "diagnosed", "lost", "decode_errors",
                                                         "p50_ms", "p99_ms")},
               "sensor": json.loads(sim_out.strip().splitlines()[-1])["sent"]}
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    mag = estimates[-1]["parameters"][names[0]]
    print(f"\ndemo: {v['text']}.", file=sys.stderr)
    print(f"demo: final estimate {names[0]} {mag['mean']:.4g} {mag['unit']} (95 % {mag['lo95']:.4g} .. "
          f"{mag['hi95']:.4g}); truth {true[-1, 0]:.4g}", file=sys.stderr)
    print(f"demo: {len(estimates)} frames, JSON lines in {estimates_path}, tracking plot {png}", file=sys.stderr)
    return summary
