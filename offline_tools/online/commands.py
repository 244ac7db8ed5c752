"""Stage 3 commands, the offline side of the online diagnosis: `bench edge`."""

from __future__ import annotations

import argparse

from ..common import emit_json

__all__ = ["add_commands", "add_bench_args", "BENCHMARKS", "run_bench"]

BENCHMARKS = {"edge": "synthetic accelerometer frames through edge-diag's real pipeline"}


def add_commands(sub) -> None:
    """The online stage adds no `offline-tools` sub-command besides its benchmark."""


def add_bench_args(b: argparse.ArgumentParser) -> None:
    """Flags of `bench edge`."""
    b.add_argument("--frames", type=int, default=10_000, help="edge: frames pushed through edge-diag (default 10000)")
    b.add_argument("--bundle", default=None, help="edge: bundle directory (default: the default bundle)")
    b.add_argument("--work", default=None, help="edge: directory for the replay and output files (default: a temp dir)")
    b.add_argument("--keep", action="store_true", help="edge: keep the replay and output files")


def run_bench(args: argparse.Namespace) -> int:
    """`offline-tools bench edge`."""
    from .bench_edge import run_bench_edge

    emit_json(run_bench_edge(frames=args.frames, bundle_dir=args.bundle, seed=getattr(args, "seed", 0) or 0,
                             work=args.work, keep=args.keep))
    return 0
