"""One-at-a-time sensitivity of the rig model's influence matrices, to choose the influential parameters.

For each candidate parameter a plausible step (what the source leaves uncertain: supports half an
order of magnitude either way in stiffness and damping, axial positions by 20 mm, the bearing span
480 mm vs the documented 560 mm, the probe phase lag and the probe pair's angle by 10 deg) changes the influence
matrices H (2 speeds x 4 probes x 2 disks). Reported per parameter:

    rel_change = ||H(step) - H(ref)||_F / ||H(ref)||_F          (largest of the two directions)

Disk and bearing positions change the model (disk mass position, bearing nodes), so each of those
steps builds its own solver; the other steps reuse one.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .forward import THETA_NAMES, RigForward

__all__ = ["THETA_STEPS", "GEOMETRY_STEPS", "sensitivity_table"]

THETA_STEPS = {
    "log10_kx_in": 0.5,
    "log10_ky_in": 0.5,
    "log10_kx_out": 0.5,
    "log10_ky_out": 0.5,
    "log10_c": 0.5,
    "phase_lag_deg": 10.0,
    "probe1_x_m": 0.02,
    "probe2_x_m": 0.02,
    "probe_angle_deg": 10.0,
}
"""Step of each continuous parameter (log10 units, degrees, metres)."""
GEOMETRY_STEPS = {
    "disk1_x": (("disks", 0), 0.02),
    "disk2_x": (("disks", 1), 0.02),
    "bearing_span_560mm": (("bearings", (0, 1)), 0.04),  # inboard -40 mm, outboard +40 mm
}
"""Axial position steps of the parts that change the mesh, m (each applied +/-; the span only outwards,
to the documented 560 mm). The probe planes are continuous parameters (THETA_STEPS)."""


def _moved(spec, what: str, index, dx: float):
    items = list(getattr(spec, what))
    idx = index if isinstance(index, tuple) else (index,)
    for k, i in enumerate(idx):
        sign = -1.0 if what == "bearings" and k == 0 else 1.0
        items[i] = dataclasses.replace(items[i], x=round(items[i].x + sign * dx, 9))
    return dataclasses.replace(spec, **{what: tuple(items)})


def sensitivity_table(forward: RigForward, theta_ref: np.ndarray) -> list[dict]:
    """Relative change of H per candidate parameter at theta_ref (6,), sorted largest first."""
    h0 = forward.influence(theta_ref)[0]
    norm = np.linalg.norm(h0)
    rows = []
    for j, name in enumerate(THETA_NAMES):
        changes = []
        for sign in (-1.0, 1.0):
            t = np.array(theta_ref, dtype=float)
            t[j] += sign * THETA_STEPS[name]
            changes.append(np.linalg.norm(forward.influence(t)[0] - h0) / norm)
        rows.append({"parameter": name, "step": f"+/-{THETA_STEPS[name]:g}", "rel_change": float(max(changes))})
    for name, ((what, index), dx) in GEOMETRY_STEPS.items():
        signs = (1.0,) if what == "bearings" else (-1.0, 1.0)
        changes = []
        for sign in signs:
            spec = _moved(forward.spec, what, index, sign * dx)
            fw = RigForward(forward.speeds, spec)
            changes.append(np.linalg.norm(fw.influence(theta_ref)[0] - h0) / norm)
        step = f"+{dx * 1e3:g} mm each end" if what == "bearings" else f"+/-{dx * 1e3:g} mm"
        rows.append({"parameter": name, "step": step, "rel_change": float(max(changes))})
    return sorted(rows, key=lambda r: -r["rel_change"])
