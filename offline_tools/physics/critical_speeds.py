"""Critical speeds of a model, as the speeds of peak unbalance response.

API 684 takes a rotor's critical speeds from the peaks of its unbalance response; this is
the definition the design of experiments needs (where the response changes fastest), and it
comes from the model itself rather than from typed-in numbers.
"""

from __future__ import annotations

import numpy as np

from .solver import ImbalanceSolver

__all__ = ["peak_response_speeds"]


def peak_response_speeds(
    solver: ImbalanceSolver,
    resolution: float = 2.0,
    min_prominence: float = 0.05,
) -> np.ndarray:
    """Speeds [rad/s] of the local maxima of the unbalance response, ascending.

    The response is evaluated at mid-range clearances with a unit imbalance at each disk in
    the location range (or mid-range when none is), every `resolution` rad/s over the speed
    range; a peak counts when it stands `min_prominence` (relative) above the higher of the
    two neighbouring minima, for any probe and any of those imbalance positions.
    """
    spec = solver.spec
    r = spec.ranges
    speeds = np.arange(max(r["speed"].low, resolution), r["speed"].high + 0.5 * resolution, resolution)
    locs = [d.x for d in spec.disks if r["location"].low <= d.x <= r["location"].high]
    if not locs:
        locs = [0.5 * (r["location"].low + r["location"].high)]
    mag = 0.5 * (r["magnitude"].low + r["magnitude"].high) or r["magnitude"].high
    cl = 0.5 * (r["c_left"].low + r["c_left"].high)
    cr = 0.5 * (r["c_right"].low + r["c_right"].high)
    params = np.array([[mag, x, cl, cr] for x in locs])
    amp = solver.response(params, speeds).amplitude_um  # (n_locs, n_speeds, n_probes)
    found: list[float] = []
    for curve in amp.transpose(0, 2, 1).reshape(-1, speeds.size):
        for i in np.where((curve[1:-1] > curve[:-2]) & (curve[1:-1] >= curve[2:]))[0] + 1:
            left = curve[:i].min()
            right = curve[i:].min()
            if curve[i] > (1 + min_prominence) * max(left, right, 1e-300):
                found.append(float(speeds[i]))
    if not found:
        return np.array([])
    # Merge peaks that different probes/positions put within 5 % of each other.
    found.sort()
    groups: list[list[float]] = [[found[0]]]
    for w in found[1:]:
        if w <= 1.05 * groups[-1][-1]:
            groups[-1].append(w)
        else:
            groups.append([w])
    return np.array([float(np.median(g)) for g in groups])
