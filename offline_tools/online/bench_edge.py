"""`offline-tools bench edge`: >= 10,000 synthetic frames through the real edge pipeline.

1. Accelerometer blocks (protocol v1, keyphasor, 2X/3X, 30 dB noise, +-0.5 % drift) from the
   exact solver at a fixed truth (the clearances at the bundle's posterior mean), over a pool of
   speeds, written as a replay file of serial wire bytes with consecutive seq numbers.
2. `python -m edge_runtime.cli --replay FILE --output OUT` in a child process with one BLAS /
   OpenMP thread (onnxruntime uses one intra-op thread): decode, 1X, EKF, JSON lines, exactly
   what `edge-diag` runs. Its per-frame latency (`latency_ms.total`: decode + 1X + filter),
   over-budget count and summary come from its own output; peak RSS is the child's VmHWM
   (/proc/PID/status, the high-water mark since its exec; polled every 20 ms, Linux only: a
   fork's rusage would include the parent's pages); start-up from spawning it to the wall time
   of its first estimate.
3. The floor, measured in this process in the same run: a bare `numpy.fft.rfft` of one block's
   channels plus bare onnxruntime calls of the filter's stencil batch, as many per frame as the
   run's iterated updates made on average (`mean_onnx_calls`).

`p50_ms`/`p99_ms`/`max_ms` are wall time (``latency_ms.total``); `cpu_p50_ms`/`cpu_p99_ms`
the same frames' CPU time (``latency_ms.cpu``: the decoding thread's and the pipeline's
thread_time), which leaves out what a loaded machine adds (waiting for a core, or for the GIL
while the reader thread decodes), and `load_avg` the 1-minute load average before and after.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..common import log

__all__ = ["run_bench_edge", "TARGETS"]

TARGETS = {"over_budget": 0, "p99_ms": 2.0, "p99_over_floor": 2.0, "peak_rss_mb": 150.0, "startup_s": 2.0}
POOL = 64


def _vm_hwm_kb(pid: int) -> int:
    """Peak resident set of a running process since its exec, kB (0 once it has exited)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return 0


def _floor_ms(bundle_dir: Path, block, calls: float, repeats: int = 2000) -> float:
    from edge_runtime.bundle import load_bundle, make_session

    bundle = load_bundle(bundle_dir)
    session = make_session(bundle.path / "ensemble.onnx", threads=1)
    cfg = bundle.config["surrogate"]
    cfg_f, cfg_i = bundle.config["filter"], bundle.config["influential_parameters"]
    n_rows = 1 + 2 * (len(cfg_f["state"]) + len(cfg_i["parameters"]))
    lo = np.array([i["low"] for i in bundle.config["inputs"]])
    hi = np.array([i["high"] for i in bundle.config["inputs"]])
    X = np.repeat(((lo + hi) / 2)[None, :], n_rows, axis=0).astype(np.float32)
    acc = block.acceleration()
    fft_t, onnx_t = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        np.fft.rfft(acc, axis=0)
        t1 = time.perf_counter()
        session.run(cfg["onnx_outputs"], {cfg["onnx_input"]: X})
        t2 = time.perf_counter()
        fft_t.append(t1 - t0)
        onnx_t.append(t2 - t1)
    return 1e3 * (float(np.median(fft_t)) + calls * float(np.median(onnx_t)))


def run_bench_edge(frames: int = 10_000, bundle_dir: str | None = None, seed: int = 0, work: str | None = None,
                   keep: bool = False) -> dict:
    """Run the benchmark; returns the result record (see the module docstring)."""
    from edge_runtime.bundle import load_bundle
    from firmware_protocol import AccelBlock, encode_wire

    from ..physics.rotor_model import load_model
    from ..physics.solver import ImbalanceSolver
    from .synthetic import solver_blocks

    if frames < 1:
        raise ValueError(f"frames={frames} must be >= 1")
    bundle = load_bundle(bundle_dir)
    c_mean = bundle.config["influential_parameters"]["posterior_mean"]
    truth = np.array([3e-4, 0.9, *c_mean])
    rng = np.random.default_rng(seed)
    speeds = rng.uniform(800.0, 3500.0, POOL)
    log(f"bench edge: {POOL} blocks from the exact solver at {truth.tolist()}")
    pool = solver_blocks(ImbalanceSolver(load_model()), truth, speeds, rng)
    tmp = Path(work) if work else Path(tempfile.mkdtemp(prefix="bench_edge_"))
    tmp.mkdir(parents=True, exist_ok=True)
    replay, out = tmp / "frames.wire", tmp / "out.jsonl"
    out.unlink(missing_ok=True)
    with replay.open("wb") as f:
        for i in range(frames):
            b = pool[i % POOL]
            f.write(encode_wire(AccelBlock(i, i * 800_000, b.sample_rate_hz, b.scale, b.samples, b.speed_rad_s,
                                           b.keyphasor_ns)))
    log(f"bench edge: {frames} frames, {replay.stat().st_size / 1e6:.0f} MB of wire bytes in {replay}")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    if bundle_dir:
        env["EDGE_DIAG_BUNDLE"] = str(bundle_dir)
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[2]), env.get("PYTHONPATH", "")])
    cmd = [sys.executable, "-m", "edge_runtime.cli", "--replay", str(replay), "--output", str(out),
           "--log-level", "WARNING"]
    load_before = os.getloadavg()[0]
    t_spawn = time.time()
    proc = subprocess.Popen(cmd, env=env)
    hwm_kb = 0
    while proc.poll() is None:
        hwm_kb = max(hwm_kb, _vm_hwm_kb(proc.pid))
        time.sleep(0.02)
    if proc.returncode != 0:
        raise RuntimeError(f"edge-diag exited with {proc.returncode}")
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    est = [r for r in lines if r["type"] == "estimate"]
    summary = lines[-1]
    lat = np.array([r["latency_ms"]["total"] for r in est])
    cpu = np.array([r["latency_ms"]["cpu"] for r in est])
    calls = float(np.mean([r["onnx_calls"] for r in est]))
    floor = _floor_ms(bundle.path, pool[0], calls)
    wall = est[-1]["wall_time"] - est[0]["wall_time"]
    final = est[-1]["parameters"]
    p99 = float(np.percentile(lat, 99))
    result = {
        "frames": len(est),
        "p50_ms": float(np.percentile(lat, 50)),
        "p99_ms": p99,
        "max_ms": float(lat.max()),
        "budget_ms": summary["budget_ms"],
        "over_budget": summary["over_budget"],
        "floor_ms": floor,
        "p99_over_floor": p99 / floor,
        "frames_per_s": (len(est) - 1) / wall if wall > 0 else None,
        "peak_rss_mb": hwm_kb / 1024.0,
        "startup_s": est[0]["wall_time"] - t_spawn,
        "cpu_p50_ms": float(np.percentile(cpu, 50)),
        "cpu_p99_ms": float(np.percentile(cpu, 99)),
        "cpu_p99_over_floor": float(np.percentile(cpu, 99)) / floor,
        "load_avg": [load_before, os.getloadavg()[0]],
        "mean_onnx_calls": calls,
        "dropped": summary["dropped"],
        "decode_errors": summary["decode_errors"],
        "diagnosed": summary["diagnosed"],
        "outliers": summary["outliers"],
        "truth": {"magnitude": truth[0], "location": truth[1]},
        "final": {k: {"mean": v["mean"], "lo95": v["lo95"], "hi95": v["hi95"]} for k, v in final.items()},
        "targets": TARGETS,
    }
    result["targets_met"] = {
        "over_budget": result["over_budget"] <= TARGETS["over_budget"],
        **{k: result[k] is not None and result[k] <= TARGETS[k] for k in TARGETS if k != "over_budget"},
    }
    if not keep:
        replay.unlink()
        out.unlink()
    return result
