"""Benchmark: ROSS `run_unbalance_response` against our exact solver, same cases, one process.

One query = one parameter set evaluated at a run-up of `n_speeds` speeds. The ROSS reference
is the exact one (a rotor built per speed, so each bearing table holds that speed: see
`ross_model`); the time of ROSS's ordinary use (one rotor with a smoothing-spline bearing
table over all speeds, one call) and its deviation from the exact answer are reported too.

The evenly spaced run-up never lands on a natural frequency of the undamped reference system
(shaft and disks on the mean film springs), where solver version 1 lost its accuracy; the
first case is therefore also compared with ROSS at each of those speeds and 1e-9 relative on
either side of it (`max_rel_err_at_reference_poles`).
"""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg as sla

from . import ross_model
from .rotor_model import RotorSpec
from .solver import ImbalanceSolver

__all__ = ["random_node_cases", "undamped_reference_poles", "run_benchmark"]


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


def undamped_reference_poles(solver: ImbalanceSolver) -> np.ndarray:
    """Natural frequencies [rad/s] within the speed range of shaft + disks on real isotropic springs
    equal to the mean direct film stiffness at mid clearance and mid speed (synchronous, Z = K' - w^2 (M - i G))."""
    r = solver.spec.ranges
    mid_w = 0.5 * (r["speed"].low + r["speed"].high)
    k, _ = solver.film_coefficients(mid_w, *(0.5 * (r[c].low + r[c].high) for c in ("c_left", "c_right")))
    K = solver.lateral["K"].astype(complex)
    for b in range(2):
        for d in solver.bearing_dofs[b]:
            K[d, d] += 0.5 * (k[b, 0, 0] + k[b, 1, 1])
    mu = sla.eigvals(K, solver.lateral["M"] - 1j * solver.lateral["G"])
    w = np.sqrt(mu.real[mu.real > 0])
    return np.sort(w[w <= r["speed"].high])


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

    # At and beside the undamped reference system's natural frequencies (not timed).
    p = cases[0]
    poles = undamped_reference_poles(solver)
    at = np.clip((poles[:, None] * (1 + np.array([-1e-9, 0.0, 1e-9]))).ravel(), r.low, r.high)
    ref = ross_model.ross_unbalance_response(spec, p[0], spec.node_at(p[1], "x"), p[2], p[3], at)
    ours = solver.response(p[None, :], at).complex_m[0]
    pole_err = float((np.abs(ours - ref).max(axis=1) / np.abs(ref).max(axis=1)).max())

    # ROSS's ordinary use: one rotor whose bearing tables span the run-up, one call.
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
        "reference_poles_rad_s": [float(w) for w in poles],
        "max_rel_err_at_reference_poles": pole_err,
        "batch": batch,
        "ours_build_s": build_s,
        "ross_table_s_per_query": table_s,
        "ross_table_max_rel_err_vs_exact": table_err,
    }
