"""Small synthetic features.csv files in the source's column layout, with a known linear rig."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from offline_tools.rig.dataset import CHANNELS, UM_PER_MIL

META = ["condition_id", "block", "config", "speed_id", "rpm", "mount_idx", "acq_idx", "labeled"]
LABELS = ["U1_re", "U1_im", "U2_re", "U2_im"]


def columns() -> list[str]:
    cols = META + LABELS
    for ch in CHANNELS:
        cols += [f"{ch}_1x_re", f"{ch}_1x_im", f"{ch}_resp_re", f"{ch}_resp_im"]
    return cols


def synthetic_rig(rng: np.random.Generator, offset_gmm: float = 0.0, noise_um: float = 0.0):
    """A known rig: A[s] (4, 2) um per g mm, V0[s] (4,) um, and conditions {id: (U (2,) g mm, block)}."""
    A = {s: rng.normal(size=(4, 2)) * 0.05 + 1j * rng.normal(size=(4, 2)) * 0.05 for s in ("N1", "N2")}
    V0 = {s: rng.normal(size=4) + 1j * rng.normal(size=4) for s in ("N1", "N2")}
    conds = {
        "BASE": (np.array([0, 0], complex), "baseline"),
        "A007": (np.array([48, 0], complex), "A_severity"),
        "A015": (np.array([0, 48], complex), "A_severity"),
        "A003": (np.array([12, 0], complex), "A_severity"),
        "A012": (np.array([0, 24j], complex), "A_severity"),
        "B030": (np.array([-12j, -12j], complex), "B_phase"),
        "B044": (np.array([-24, 24], complex), "B_phase"),
        "A008": (np.array([60, 0], complex), "A_severity"),
    }
    return A, V0, conds, offset_gmm, noise_um


def write_csv(path: Path, rig, rng: np.random.Generator, blind: int = 1) -> Path:
    """Write the rig's records (2 speeds x 3 repeats per condition, 1X in mils) and `blind` blind ones."""
    A, V0, conds, offset, noise = rig
    rows = []
    items = list(conds.items()) + [(f"BLND{k + 1:02d}", (np.array([30, -6j]), "blind")) for k in range(blind)]
    for cid, (u, block) in items:
        # a per-condition unbalance offset shared by both speeds (the mounting error of a real rig)
        delta = 0 if cid == "BASE" else offset * (rng.normal(size=2) + 1j * rng.normal(size=2))
        for s, rpm in (("N1", 1005.0), ("N2", 1206.0)):
            for a in range(3):
                v = V0[s] + A[s] @ (u + delta) + noise * (rng.normal(size=4) + 1j * rng.normal(size=4))
                resp = v - V0[s]
                lab = block != "blind"
                row = {
                    "condition_id": cid,
                    "block": block,
                    "config": "sealed" if not lab else "D1",
                    "speed_id": s,
                    "rpm": rpm,
                    "mount_idx": 1,
                    "acq_idx": a + 1,
                    "labeled": int(lab),
                }
                for k, name in enumerate(LABELS):
                    row[name] = (u[k // 2].real if k % 2 == 0 else u[k // 2].imag) if lab else ""
                for j, ch in enumerate(CHANNELS):
                    row[f"{ch}_1x_re"], row[f"{ch}_1x_im"] = v[j].real / UM_PER_MIL, v[j].imag / UM_PER_MIL
                    row[f"{ch}_resp_re"], row[f"{ch}_resp_im"] = resp[j].real / UM_PER_MIL, resp[j].imag / UM_PER_MIL
                rows.append(row)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns())
        w.writeheader()
        w.writerows(rows)
    return path


def assert_honest(hits: list, p_loaded: list, loaded: list) -> None:
    """Data drawn from a posterior's own model: its 95 % regions cover 91-99 % of the disk-points, and
    P(loaded) is honest (among disk-points given P ~ p the share really loaded is ~ p, coarse bins)."""
    cover = np.mean(hits)
    assert 0.91 <= cover <= 0.99, cover
    p, t = np.ravel(p_loaded), np.ravel(loaded)
    for lo, hi in ((0.0, 0.2), (0.8, 1.0)):
        sel = (p >= lo) & (p <= hi)
        assert abs(t[sel].mean() - p[sel].mean()) < 0.12, (lo, hi)
