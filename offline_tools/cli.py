"""`offline-tools`: the workstation side. This module only assembles the stages' commands.

Each stage package has one ``commands.py`` that registers its sub-commands and its benchmarks;
they are listed here in the order of the method:

physics       model, dataset, bench simulator
surrogates    train-de, train-gp, tune, experiment1, bench surrogate
uncertainty   uq, bench uq
calibration   calibrate, calibration-report, bench dram
bundle        bench bundle (export-bundle is its own console script)
online        demo, experiment-online, bench online, bench edge (sim-sensor is its own console script;
              the edge runtime itself is edge_runtime/, `edge-diag`)
rig           rig-sensitivity, bench rig (the RK-4 rig data, the ICM comparator, scoring)

Every benchmark prints one JSON object as its last stdout line; progress and logs go to stderr.
"""

from __future__ import annotations

import argparse
import sys

from .bundle import commands as bundle_commands
from .calibration import commands as calibration_commands
from .online import commands as online_commands
from .physics import commands as physics_commands
from .physics.rotor_model import ModelFileError
from .rig import commands as rig_commands
from .surrogates import commands as surrogates_commands
from .surrogates.gp_memory import InsufficientMemoryError
from .uncertainty import commands as uncertainty_commands

__all__ = ["main", "build_parser", "STAGES"]

# in the order of the method; each stage's module adds its commands and benchmarks
STAGES = (
    physics_commands,
    surrogates_commands,
    uncertainty_commands,
    calibration_commands,
    bundle_commands,
    online_commands,
    rig_commands,
)


def _benchmarks() -> dict:
    """Benchmark name -> (help, the stage module that runs it)."""
    return {name: (text, stage) for stage in STAGES for name, text in stage.BENCHMARKS.items()}


def _cmd_bench(args: argparse.Namespace) -> int:
    benches = _benchmarks()
    if args.what not in benches:
        raise SystemExit(f"offline-tools bench: unknown benchmark {args.what!r}")
    return benches[args.what][1].run_bench(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="offline-tools", description="Offline tools: model, datasets, surrogates, calibration."
    )
    sub = p.add_subparsers(dest="command", required=True)
    for stage in STAGES:
        stage.add_commands(sub)

    benches = _benchmarks()
    b = sub.add_parser("bench", help="benchmarks; each prints one JSON object as its last stdout line")
    b.add_argument(
        "what",
        choices=list(benches),
        help="; ".join(f"{name}: {text}" for name, (text, _) in benches.items()),
    )
    # options more than one stage's benchmark reads live on the one shared parser
    physics_commands.model_arg(b)
    b.add_argument(
        "--batch", type=int, default=None, help="simulator: queries in the batched timing (10000); surrogate: DE batch"
    )
    b.add_argument("--de", help="uq, dram: trained deep-ensemble directory")
    for stage in STAGES:
        stage.add_bench_args(b)
    b.set_defaults(func=_cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ModelFileError, ValueError, InsufficientMemoryError) as err:
        print(f"offline-tools {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
