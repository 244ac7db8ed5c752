"""`offline-tools`: the workstation side, one subcommand per stage.

offline-tools model      describe a rotor model file; --report writes its docs and figures
offline-tools dataset    build the train / test / correction datasets
offline-tools bench simulator   ROSS vs our exact solver (JSON on the last stdout line)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .rotor_model import ModelFileError, load_model

__all__ = ["main", "build_parser"]


def _progress(total: int, desc: str, unit: str):
    """A tqdm bar on stderr (stdout stays clean for JSON), returned with its update callable."""
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True, mininterval=0.5)
    return bar, bar.update


def _cmd_model(args: argparse.Namespace) -> int:
    from . import model_report

    spec = load_model(args.model)
    summary = model_report.summary(spec)
    if args.report:
        summary = model_report.write_report(spec, Path(args.report), log=lambda m: print(m, file=sys.stderr))
    print(json.dumps(summary, indent=None if args.json else 2))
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
        bar, update = _progress(n, name, "pt")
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
    print(json.dumps(report))
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.what == "simulator":
        from .bench_simulator import run_benchmark

        spec = load_model(args.model)
        bar, update = _progress(args.cases, "ROSS reference", "query")
        result = run_benchmark(spec, n_cases=args.cases, n_speeds=args.speeds, batch=args.batch, progress=update)
        bar.close()
        print(json.dumps(result))
        return 0
    raise SystemExit(f"offline-tools bench: unknown benchmark {args.what!r}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="offline-tools", description="Offline tools: model, datasets, surrogates, calibration."
    )
    sub = p.add_subparsers(dest="command", required=True)

    def model_arg(sp):
        sp.add_argument(
            "--model", default=None, help="rotor model file (TOML); default: the embedded six-stage compressor"
        )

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

    b = sub.add_parser("bench", help="benchmarks; each prints one JSON object as its last stdout line")
    b.add_argument("what", choices=["simulator"], help="simulator: ROSS vs our exact solver")
    model_arg(b)
    b.add_argument("--cases", type=int, default=20, help="random cases cross-checked against ROSS (default 20)")
    b.add_argument("--speeds", type=int, default=50, help="speeds per query (default 50)")
    b.add_argument("--batch", type=int, default=10_000, help="queries in the batched timing (default 10000)")
    b.set_defaults(func=_cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ModelFileError, ValueError) as err:
        print(f"offline-tools {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
