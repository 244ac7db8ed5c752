"""Online-stage commands: the simulated sensor is its own console script (``sim-sensor``,
``offline_tools.online.sim_sensor:main``); this stage adds no ``offline-tools`` sub-command or
benchmark yet."""

from __future__ import annotations

import argparse

__all__ = ["add_commands", "add_bench_args", "BENCHMARKS", "run_bench"]

BENCHMARKS: dict[str, str] = {}


def add_commands(sub) -> None:
    """No `offline-tools` sub-command yet."""


def add_bench_args(b: argparse.ArgumentParser) -> None:
    """No benchmark flags yet."""


def run_bench(args: argparse.Namespace) -> int:
    raise ValueError(f"the online stage has no benchmark {args.what!r}")
