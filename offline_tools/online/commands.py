"""Online-stage commands: `demo`, `experiment-online`, `bench online` and `bench edge`.

The simulated sensor is its own console script (``sim-sensor``, ``offline_tools.online.sim_sensor:main``);
the edge runtime itself is ``edge_runtime`` (``edge-diag``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..common import emit_json

__all__ = ["add_commands", "add_bench_args", "BENCHMARKS", "run_bench"]

BENCHMARKS = {
    "edge": "synthetic accelerometer frames through edge-diag's real pipeline",
    "online": "EKF vs DRAM per segment, Monte Carlo coverage, speed-up",
}


def add_commands(sub) -> None:
    """`demo` and `experiment-online`."""
    d = sub.add_parser("demo", help="simulated sensor on a pty -> edge-diag live, ~1 min: does the alarm fire at "
                                    "the right time? (writes a tracking plot)")
    d.add_argument("--scenario", default="step", help="scenario (default: the shipped step increase)")
    d.add_argument("--speed-factor", type=float, default=1.0, help="sensor seconds per wall second (default 1)")
    d.add_argument("--out", default="runs/demo", help="directory for the JSON lines, summary and plot "
                                                      "(default runs/demo)")
    d.set_defaults(func=_cmd_demo)
    p = sub.add_parser("experiment-online", help="the seed's Chapter 6: edge EKF vs static DRAM per segment, "
                                                 "Monte Carlo coverage, figures")
    _experiment_args(p)
    p.add_argument("--bundle", default=None, help="bundle directory (default: the default bundle)")
    p.add_argument("--out", default="docs/online", help="directory for results.json and the figures "
                                                        "(default docs/online)")
    p.set_defaults(func=_cmd_experiment)


def _experiment_args(p: argparse.ArgumentParser, *, prefix: str = "") -> None:
    p.add_argument(f"--{prefix}scenario", default="segments", help="online: scenario with segments of constant "
                                                                  "imbalance (default: the shipped 'segments')")
    p.add_argument(f"--{prefix}seeds", type=int, default=50, help="online: noise seeds of the coverage Monte Carlo "
                                                                 "(50)")
    p.add_argument(f"--{prefix}chains", type=int, default=4, help="online: DRAM chains (4)")
    p.add_argument(f"--{prefix}dram-burn", type=int, default=2000, help="online: DRAM burn-in iterations (2000)")
    p.add_argument(f"--{prefix}dram-keep", type=int, default=4000, help="online: DRAM kept iterations per chain "
                                                                       "(4000)")


def add_bench_args(b: argparse.ArgumentParser) -> None:
    """Flags of `bench edge` and `bench online` (the bench parser is shared; online's are prefixed)."""
    b.add_argument("--frames", type=int, default=10_000, help="edge: frames pushed through edge-diag (default 10000)")
    b.add_argument("--bundle", default=None, help="edge, online: bundle directory (default: the default bundle)")
    b.add_argument("--work", default=None, help="edge: directory for the replay and output files (default: a temp dir)")
    b.add_argument("--keep", action="store_true", help="edge: keep the replay and output files")
    _experiment_args(b, prefix="online-")


def _settings(args: argparse.Namespace, prefix: str = "") -> dict:
    g = lambda k: getattr(args, prefix + k)  # noqa: E731
    return {"scenario": g("scenario"), "seeds": g("seeds"), "chains": g("chains"), "dram_burn": g("dram_burn"),
            "dram_keep": g("dram_keep"), "bundle": args.bundle}


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    summary = run_demo(Path(args.out), args.scenario, args.speed_factor)
    emit_json({k: summary[k] for k in ("ok", "text", "crossing_t_s", "alarm_t_s", "plot", "estimates_file")})
    return 0 if summary["ok"] else 1


def _cmd_experiment(args: argparse.Namespace) -> int:
    from .experiment import run_experiment

    result = run_experiment(**_settings(args), out=Path(args.out))
    emit_json(result["benchmark"])
    return 0


def run_bench(args: argparse.Namespace) -> int:
    """`bench edge`, or `bench online` (the experiment without figures; JSON with the issue's keys)."""
    if args.what == "edge":
        from .bench_edge import run_bench_edge

        emit_json(run_bench_edge(frames=args.frames, bundle_dir=args.bundle, seed=getattr(args, "seed", 0) or 0,
                                 work=args.work, keep=args.keep))
        return 0
    from .experiment import run_experiment

    result = run_experiment(**_settings(args, "online_"), out=None)
    emit_json(result["benchmark"])
    return 0
