"""Bundle commands: `bench bundle` (measure candidate ensembles, pick the default one).

`export-bundle` is its own console script (`offline_tools.bundle.export:main`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..common import emit_json
from ..uncertainty.commands import DEFAULT_DATA

__all__ = ["add_commands", "add_bench_args", "BENCHMARKS", "run_bench"]

BENCHMARKS = {"bundle": "candidate ensembles for the default bundle"}


def add_commands(sub) -> None:
    """The bundle stage adds no `offline-tools` sub-command besides its benchmark."""


def add_bench_args(b: argparse.ArgumentParser) -> None:
    """Flags of `bench bundle` (`--test` is the shared bench parser's)."""
    b.add_argument("--candidates", help="bundle: comma-separated deep-ensemble directories (each with bvs.json)")
    b.add_argument("--latency-repeats", type=int, default=2000, help="bundle: timed onnxruntime calls per batch size")
    b.add_argument("--max-onnx-mb", type=float, default=5.0, help="bundle: largest ensemble.onnx allowed, MB")
    b.add_argument("--max-latency-ms", type=float, default=5.0, help="bundle: slowest filter-batch call allowed, ms")
    b.add_argument("--table", help="bundle: also write the Markdown selection table here")
    b.add_argument("--int8", action="store_true", help="bundle: also measure an int8 (dynamic) quantised graph")


def run_bench(args: argparse.Namespace) -> int:
    """`offline-tools bench bundle`: measure candidate ensembles, pick the default."""
    from ..physics.dataset import load_dataset
    from .selection import choose, evaluate_candidate, int8_table, markdown_table

    if not args.candidates:
        raise ValueError("bench bundle needs --candidates DIR[,DIR...] (trained ensembles with bvs.json)")
    test = load_dataset(Path(args.test or DEFAULT_DATA / "test_10k.npz"))
    rows = []
    for d in args.candidates.split(","):
        print(f"measuring {d}", file=sys.stderr)
        rows.append(evaluate_candidate(d, test, repeats=args.latency_repeats, int8=args.int8))
    chosen = choose(rows, max_bytes=int(args.max_onnx_mb * 1e6), max_latency_ms=args.max_latency_ms)
    outputs = [k.removeprefix("rmse_").removesuffix("_um") for k in rows[0] if k.startswith("rmse_")]
    if args.table:
        text = markdown_table(rows, outputs, chosen["candidate"])
        if args.int8:
            text += "\n" + int8_table(rows, outputs)
        Path(args.table).write_text(text)
    emit_json({"chosen": chosen["candidate"], "candidates": rows})
    return 0
