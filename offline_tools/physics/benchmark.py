"""Benchmark: ROSS `run_unbalance_response` against our exact solver, same cases, one process.

One query = one parameter set evaluated at a run-up of `n_speeds` speeds. The ROSS reference
is the exact one (a rotor built per speed, so each bearing table holds that speed: see
`ross_model`); the time of ROSS's ordinary use (one rotor with a smoothing-spline bearing
table over all speeds, one call) and its deviation from the exact answer are reported too.
"""

from __future__ import annotations

import time

import numpy as np

from . import ross_model
from .rotor_model import RotorSpec
from .solver import ImbalanceSolver

__all__ = ["random_node_cases", "run_benchmark"]


def random_node_cases(spec: RotorSpec, n: int, rng: np.random.Generator) -> np.ndarray:
    """`n` random parameter sets (n, 4) whose locations sit on nodes inside the location range."""
    r = spec.ranges
    xs = np.array(spec.nodes_x)
    on = xs[(xs >= r["location"].low) & (xs <= r["location"].high)]
    return np.column_stack(
        [
            rng.uniform(max(r["magnitude"].low, 0.05 * r["magnitude"].high), r["magnitude"].high, n),
            rng.choice(on, n),
            rng.uniform(r["c_left"].low, r["c_left"].high, n),
            rng.uniform(r["c_right"].low, r["c_right"].high, n),
        ]
    )


def run_benchmark(
    spec: RotorSpec, n_cases: int = 20, n_speeds: int = 50, batch: int = 10_000, seed: int = 2026, progress=None
) -> dict:
    """Run the comparison and return the figures (see module docstring)."""
    rng = np.random.default_rng(seed)
    r = spec.ranges["speed"]
    speeds = np.linspace(r.low, r.high, n_speeds)
    cases = random_node_cases(spec, n_cases, rng)

    ross_model.import_ross()  # ~8 s, not charged to any query
    t0 = time.perf_counter()
    solver = ImbalanceSolver(spec)
    build_s = time.perf_counter() - t0

    ross_s = 0.0
    worst = 0.0
    for p in cases:
        node = spec.node_at(p[1], "benchmark location")
        t0 = time.perf_counter()
        ref = ross_model.ross_unbalance_response(spec, p[0], node, p[2], p[3], speeds)
        ross_s += time.perf_counter() - t0
        ours = solver.response(p[None, :], speeds).complex_m[0]
        worst = max(worst, float(np.abs(ours - ref).max() / np.abs(ref).max()))
        if progress is not None:
            progress(1)

    # ROSS's ordinary use: one rotor whose bearing tables span the run-up, one call.
    p = cases[0]
    live = speeds[speeds > 0]
    t0 = time.perf_counter()
    table = ross_model.ross_table_response(spec, p[0], spec.node_at(p[1], "x"), p[2], p[3], live)
    table_s = time.perf_counter() - t0
    exact = solver.response(p[None, :], live).complex_m[0]
    table_err = float(np.abs(table - exact).max() / np.abs(exact).max())

    reps = 200
    one = cases[:1]
    solver.response(one, speeds)
    t0 = time.perf_counter()
    for _ in range(reps):
        solver.response(one, speeds)
    single_s = (time.perf_counter() - t0) / reps

    big = np.repeat(cases, -(-batch // n_cases), axis=0)[:batch]
    big[:, 0] *= rng.uniform(0.5, 1.0, batch)  # distinct sets, same node locations
    t0 = time.perf_counter()
    solver.response(big, speeds)
    batched_s = (time.perf_counter() - t0) / batch

    ross_q = ross_s / n_cases
    return {
        "n_cases": n_cases,
        "n_speeds": n_speeds,
        "ross_s_per_query": ross_q,
        "ours_s_per_query_single": single_s,
        "ours_s_per_query_batched": batched_s,
        "speedup_single": ross_q / single_s,
        "speedup_batched": ross_q / batched_s,
        "max_rel_err": worst,
        "batch": batch,
        "ours_build_s": build_s,
        "ross_table_s_per_query": table_s,
        "ross_table_max_rel_err_vs_exact": table_err,
    }
