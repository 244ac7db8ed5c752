"""Stage 1a commands, the physics: `model`, `dataset` and `bench simulator`."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..common import emit_json, progress
from .rotor_model import load_model

__all__ = ["add_commands", "add_bench_args", "BENCHMARKS", "run_bench", "model_arg"]

BENCHMARKS = {"simulator": "ROSS vs our exact solver"}


def model_arg(sp: argparse.ArgumentParser) -> None:
    """The `--model` option every command that reads a rotor model file shares."""
    sp.add_argument("--model", default=None, help="rotor model file (TOML); default: the embedded six-stage compressor")


def _cmd_model(args: argparse.Namespace) -> int:
    from . import model_report

    spec = load_model(args.model)
    summary = model_report.summary(spec)
    if args.report:
        summary = model_report.write_report(spec, Path(args.report), log=lambda m: print(m, file=sys.stderr))
    emit_json(summary, indent=None if args.json else 2)
    return 0


def _cmd_dataset(args: argparse.Namespace) -> int:
    from .critical_speeds import peak_response_speeds
    from .dataset import STANDARD_SETS, build_dataset, save_dataset
    from .design_of_experiments import DesignSettings
    from .solver import ImbalanceSolver

    spec = load_model(args.model)
    wanted = args.sets.split(",") if args.sets else list(STANDARD_SETS)
    sizes = {}
    for name in wanted:
        if name not in STANDARD_SETS:
            raise SystemExit(f"offline-tools dataset: unknown set {name!r}; choose from {', '.join(STANDARD_SETS)}")
        n, key = STANDARD_SETS[name]
        sizes[name] = (args.points or n, key)
    settings = DesignSettings(speeds_per_query=args.speeds_per_query)
    out = Path(args.out or f"data/{spec.name}")
    solver = ImbalanceSolver(spec)
    criticals = peak_response_speeds(solver)
    report = {"model": spec.name, "critical_speeds_rad_s": criticals.tolist(), "sets": {}}
    for name, (n, key) in sizes.items():
        bar, update = progress(n, name, "pt")
        t0 = time.perf_counter()
        ds = build_dataset(spec, solver, n, args.seed, key, settings, name=name, criticals=criticals, progress=update)
        path = save_dataset(ds, out / f"{name}.npz")
        bar.close()
        report["sets"][name] = {
            "path": str(path),
            "points": len(ds),
            "simulate_s": ds.meta["wall_time_s"],
            "total_s": time.perf_counter() - t0,
        }
    emit_json(report)
    return 0


def add_commands(sub) -> None:
    """Register `model` and `dataset` on the `offline-tools` sub-parser."""
    m = sub.add_parser("model", help="describe a rotor model; --report DIR writes docs and figures")
    model_arg(m)
    m.add_argument("--report", metavar="DIR", help="write model.md, Bode and Campbell figures into DIR (runs ROSS)")
    m.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    m.set_defaults(func=_cmd_model)

    d = sub.add_parser("dataset", help="build train (10k/20k/50k), test (10k) and correction (10k) datasets")
    model_arg(d)
    d.add_argument("--out", help="output directory (default data/<model name>)")
    d.add_argument("--sets", help="comma-separated subset of train_10k,train_20k,train_50k,test_10k,correction_10k")
    d.add_argument("--seed", type=int, default=20260101, help="base seed; each set derives an independent stream")
    d.add_argument("--points", type=int, default=None, help="override the number of points of every set (smoke runs)")
    d.add_argument("--speeds-per-query", type=int, default=50, help="speeds per run-up query (default 50)")
    d.set_defaults(func=_cmd_dataset)


def add_bench_args(b: argparse.ArgumentParser) -> None:
    """Flags of `bench simulator` (`--model` and `--batch` are the shared bench parser's)."""
    b.add_argument("--cases", type=int, default=20, help="simulator: random cases cross-checked against ROSS")
    b.add_argument("--speeds", type=int, default=50, help="simulator: speeds per query (default 50)")


def run_bench(args: argparse.Namespace) -> int:
    """`offline-tools bench simulator`."""
    from .benchmark import run_benchmark

    spec = load_model(args.model)
    bar, update = progress(args.cases, "ROSS reference", "query")
    result = run_benchmark(spec, n_cases=args.cases, n_speeds=args.speeds, batch=args.batch or 10_000, progress=update)
    bar.close()
    emit_json(result)
    return 0
