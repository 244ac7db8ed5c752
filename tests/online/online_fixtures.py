"""Scenario documents for the online tests (small, fast, deterministic)."""

from __future__ import annotations

import copy

BASE = {
    "scenario": {"name": "t", "seed": 7},
    "clearances": {"c_left": 9.0e-5, "c_right": 1.3e-4},
    "imbalance": [{"duration_s": 8.0, "magnitude": 3.0e-4, "location": 0.8}],
    "speed": [{"duration_s": 8.0, "rad_s": 3000.0}],
    "signal": {"harmonics": [0.0, 0.0], "snr_db": 200.0, "speed_drift": 0.0},
}


def doc(**changes) -> dict:
    """BASE with top-level tables replaced (``signal={...}``) or merged into (``merge_signal={...}``)."""
    d = copy.deepcopy(BASE)
    for k, v in changes.items():
        if k.startswith("merge_"):
            d.setdefault(k[6:], {}).update(v)
        else:
            d[k] = v
    return d
