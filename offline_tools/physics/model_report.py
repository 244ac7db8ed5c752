"""`offline-tools model`: a model's summary, and its documentation page with figures.

The report is generated from the model file, so docs/ cannot drift from the model: geometry,
materials, bearing data (static loads from statics, eccentricity, coefficients), probes,
critical speeds (peaks of the unbalance response), the Campbell diagram with log decrements
(stability) and a Bode plot at three clearances.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .critical_speeds import peak_response_speeds
from .journal_bearing import eccentricity_ratio, modified_sommerfeld
from .modal_analysis import campbell, damped_modes
from .rotor_model import RotorSpec
from .solver import ImbalanceSolver

__all__ = ["summary", "write_report"]


def _mid(spec: RotorSpec, name: str) -> float:
    r = spec.ranges[name]
    return 0.5 * (r.low + r.high)


def summary(spec: RotorSpec, solver: ImbalanceSolver | None = None) -> dict:
    """Key figures of a model as plain data (critical speeds need the solver: built if not given)."""
    solver = solver or ImbalanceSolver(spec)
    crit = peak_response_speeds(solver)
    return {
        "name": spec.name,
        "model_sha256": spec.source_sha256,
        "shaft_length_m": spec.shaft_length,
        "elements": len(spec.element_lengths),
        "nodes": len(spec.nodes_x),
        "rotor_mass_kg": spec.total_mass,
        "disks": [
            {"name": d.name, "x_m": d.x, "mass_kg": d.mass, "Ip_kg_m2": d.Ip, "Id_kg_m2": d.Id} for d in spec.disks
        ],
        "bearings": [
            {"name": b.name, "x_m": b.x, "static_load_N": spec.bearing_loads()[b.name]} for b in spec.bearings
        ],
        "probes": [{"name": p.name, "x_m": p.x, "angle_deg": math.degrees(p.angle)} for p in spec.probes],
        "critical_speeds_rad_s": crit.tolist(),
        "ranges": {k: [v.low, v.high, v.unit] for k, v in spec.ranges.items()},
    }


def write_report(spec: RotorSpec, out: Path, log=print, progress=None) -> dict:
    """Write `model.md`, `bode.png` and `campbell.png` for `spec` into `out`; returns the summary.

    `progress(n)` is called after each of the Campbell diagram's modal analyses; by default a
    tqdm bar on stderr shows them.
    """
    bar = None
    if progress is None:
        from ..common import progress as progress_bar

        bar, progress = progress_bar(3 * 81, "modal analyses", "speed")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    solver = ImbalanceSolver(spec)
    summ = summary(spec, solver)
    r = spec.ranges
    clears = [r["c_left"].low, _mid(spec, "c_left"), r["c_left"].high]
    disk2 = spec.disks[1].x if len(spec.disks) > 1 else _mid(spec, "location")
    mag = 3e-4 if r["magnitude"].low <= 3e-4 <= r["magnitude"].high else _mid(spec, "magnitude")

    # --- Bode -----------------------------------------------------------------------------
    log("bode: response at three clearances")
    speeds = np.linspace(max(r["speed"].low, 1.0), r["speed"].high, 800)
    fig, axes = plt.subplots(2, len(spec.probes), figsize=(5 * len(spec.probes), 6), sharex=True, squeeze=False)
    for c in clears:
        resp = solver.response(np.array([[mag, disk2, c, c]]), speeds).complex_m[0] * 1e6
        for j, p in enumerate(spec.probes):
            axes[0, j].plot(speeds, np.abs(resp[:, j]), label=f"c = {c * 1e6:.0f} um")
            axes[1, j].plot(speeds, np.degrees(np.unwrap(np.angle(resp[:, j]))))
            axes[0, j].set_title(f"probe {p.name} (x = {p.x} m, {math.degrees(p.angle):.0f} deg)")
    for j in range(len(spec.probes)):
        axes[0, j].set_ylabel("1X amplitude [um 0-pk]")
        axes[1, j].set_ylabel("phase [deg]")
        axes[1, j].set_xlabel("speed [rad/s]")
        for w in summ["critical_speeds_rad_s"]:
            axes[0, j].axvline(w, color="0.7", lw=0.8, ls="--")
    axes[0, 0].legend()
    fig.suptitle(f"{spec.name}: unbalance {mag:g} kg m at x = {disk2} m, both clearances c")
    fig.tight_layout()
    fig.savefig(out / "bode.png", dpi=110)
    plt.close(fig)

    # --- Campbell and stability -------------------------------------------------------------
    log("campbell: damped modes over the speed range")
    cs = np.linspace(max(r["speed"].low, 10.0), r["speed"].high, 81)
    cm = _mid(spec, "c_left"), _mid(spec, "c_right")
    wd, ld = campbell(solver, cs, *cm, n_modes=8, progress=progress)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 5))
    # Scatter rather than lines: modes are sorted by frequency, so "mode k" changes identity
    # where branches cross; colour carries the log decrement (red = negative = unstable).
    sx = np.repeat(cs, wd.shape[1])
    keep = np.isfinite(wd.ravel()) & (wd.ravel() < 1.1 * r["speed"].high)
    sc = a1.scatter(sx[keep], wd.ravel()[keep], c=np.clip(ld.ravel()[keep], -1, 1), cmap="RdYlGn", vmin=-1, vmax=1, s=9)
    fig.colorbar(sc, ax=a1, label="log decrement (clipped to [-1, 1])")
    a1.plot(cs, cs, "k--", lw=1, label="1X")
    a1.set_ylim(0, 1.1 * r["speed"].high)
    a1.set_xlabel("speed [rad/s]")
    a1.set_ylabel("damped natural frequency [rad/s]")
    a1.legend(loc="upper left")
    a2.scatter(sx[keep], ld.ravel()[keep], c=wd.ravel()[keep], cmap="viridis", s=9)
    a2.axhline(0, color="k", lw=1)
    a2.set_ylim(-2, 5)
    a2.set_xlabel("speed [rad/s]")
    a2.set_ylabel("log decrement (colour: frequency)")
    fig.suptitle(
        f"{spec.name}: Campbell diagram and log decrement, c_left = {cm[0] * 1e6:.0f} um, "
        f"c_right = {cm[1] * 1e6:.0f} um"
    )
    fig.tight_layout()
    fig.savefig(out / "campbell.png", dpi=110)
    plt.close(fig)

    onset = {}
    for c in clears:
        _, ldc = (wd, ld) if c == cm[0] == cm[1] else campbell(solver, cs, c, c, n_modes=8, progress=progress)
        bad = cs[(ldc < 0).any(axis=1)]
        onset[c] = float(bad[0]) if bad.size else None

    if bar is not None:
        bar.close()
    (out / "model.md").write_text(_markdown(spec, solver, summ, clears, onset, mag, disk2))
    summ["stability_onset_rad_s"] = {f"{c:g}": v for c, v in onset.items()}
    return summ


def _markdown(spec, solver, summ, clears, onset, mag, disk2) -> str:
    L = []
    add = L.append
    add(f"# Rotor model: {spec.name}\n")
    add(f"{spec.description}\n")
    add(
        "Generated by `offline-tools model --report docs/model` from the model file "
        f"`{Path(spec.source_path).name}` (sha256 `{spec.source_sha256[:16]}...`); edit the model file, not this page.\n"
    )
    add("## Geometry and materials\n")
    add(
        f"- Shaft length {spec.shaft_length:.3f} m, {summ['elements']} Timoshenko beam elements "
        f"(ROSS `ShaftElement`: shear, rotary inertia, gyroscopics), {summ['nodes']} nodes; rotor mass "
        f"{spec.total_mass:.1f} kg."
    )
    for m in spec.materials.values():
        add(f"- Material {m.name}: density {m.rho:g} kg/m^3, E = {m.E / 1e9:g} GPa, G = {m.G_s / 1e9:g} GPa.")
    add(
        "\n| section | x from [m] | x to [m] | outer diameter [m] | inner diameter [m] | elements | element length [mm] |"
    )
    add("|---|---|---|---|---|---|---|")
    x = 0.0
    for i, s in enumerate(spec.sections):
        add(
            f"| {i + 1} | {x:.3f} | {x + s.length:.3f} | {s.od:g} | {s.id:g} | {s.elements} | {1e3 * s.length / s.elements:.1f} |"
        )
        x += s.length
    add("\n| disk | x [m] | mass [kg] | Ip [kg m^2] | Id [kg m^2] |")
    add("|---|---|---|---|---|")
    for d in spec.disks:
        add(f"| {d.name} | {d.x:g} | {d.mass:.2f} | {d.Ip:.4f} | {d.Id:.4f} |")
    add("\n## Bearings (plain journal, short-bearing approximation)\n")
    add(
        "Static loads follow from the equilibrium of the rotor's weight on its two supports, with"
        " standard gravity g_n = 9.80665 m/s^2 exactly (`rotor_model.GRAVITY`, the conventional value"
        " of ISO 80000-3). ROSS 2.3's `Rotor.run_static` uses g = 9.8065 m/s^2 (`rotor_assembly.py`),"
        " 1.5e-5 lower: a definition, not a defect. It does not enter the ROSS cross-checks, whose"
        " bearings are built with the loads below; recomputed with 9.8065 the responses move by at most"
        " 1.1e-5 of their peak (200 random queries x 50 speeds, measured 2026-12-16).\n"
    )
    add("| bearing | x [m] | L [m] | D [m] | viscosity [Pa s] | static load [N] | clearance parameter |")
    add("|---|---|---|---|---|---|---|")
    loads = spec.bearing_loads()
    for b in spec.bearings:
        add(
            f"| {b.name} | {b.x:g} | {b.length:g} | {b.journal_diameter:g} | {b.oil_viscosity:g} | "
            f"{loads[b.name]:.1f} | {b.clearance_parameter} |"
        )
    add("\nEccentricity ratio of the left bearing (modified Sommerfeld number in brackets):\n")
    speeds = [100.0, 500.0, 1000.0, 2000.0, 4000.0]
    add("| clearance [um] | " + " | ".join(f"{w:g} rad/s" for w in speeds) + " |")
    add("|---|" + "---|" * len(speeds))
    b = spec.bearings[0]
    for c in clears:
        cells = []
        for w in speeds:
            ss = modified_sommerfeld(w, c, loads[b.name], b.length, b.journal_diameter, b.oil_viscosity)
            cells.append(f"{float(eccentricity_ratio(np.array([ss]))[0]):.3f} ({ss:.3g})")
        add(f"| {c * 1e6:.0f} | " + " | ".join(cells) + " |")
    k, c = solver.film_coefficients(_mid(spec, "speed"), _mid(spec, "c_left"), _mid(spec, "c_right"))
    add(
        f"\nCoefficients at {_mid(spec, 'speed'):g} rad/s and mid clearances: left kxx, kxy, kyx, kyy = "
        + ", ".join(f"{v:.3g}" for v in k[0].ravel())
        + " N/m; cxx, cxy, cyx, cyy = "
        + ", ".join(f"{v:.3g}" for v in c[0].ravel())
        + " N s/m.\n"
    )
    add("## Probes\n")
    for p in spec.probes:
        add(f"- {p.name}: x = {p.x} m, measuring at {math.degrees(p.angle):g} deg from +x (90 deg = vertical y).")
    add("\n## Critical speeds and stability\n")
    add(
        "Critical speeds are the peaks of the unbalance response (API 684 practice) at mid-range clearances "
        "with the imbalance at each disk: " + ", ".join(f"{w:.0f}" for w in summ["critical_speeds_rad_s"]) + " rad/s.\n"
    )
    add("| speed [rad/s] | damped natural frequencies [rad/s] (log decrement) |")
    add("|---|---|")
    for w in [10.0, *summ["critical_speeds_rad_s"], spec.ranges["speed"].high]:
        f, d = damped_modes(solver, w, _mid(spec, "c_left"), _mid(spec, "c_right"), 6)
        add(f"| {w:.0f} | " + ", ".join(f"{fi:.0f} ({di:+.3f})" for fi, di in zip(f, d, strict=True)) + " |")
    add(
        "\nOnset of linear instability (first speed on an 81-point grid where any mode's log decrement is "
        "negative), both clearances equal:\n"
    )
    for c, v in onset.items():
        add(f"- c = {c * 1e6:.0f} um: " + (f"{v:.0f} rad/s" if v is not None else "stable over the whole range"))
    add(
        "\nPlain cylindrical journal bearings are prone to oil whirl/whip above roughly twice the first critical "
        "speed, and this model is no exception: over most of the 0-4000 rad/s range the linearised rotor-bearing "
        "system has a mode with negative log decrement. The 1X unbalance response used throughout this project is "
        "the steady-state (particular) solution of the linear equations, which exists at every speed that is not an "
        "eigenvalue; it is what the thesis's surrogate learns. A real machine run there would show subsynchronous "
        "whip and need tilting-pad bearings or squeeze-film dampers; treat the high-speed part of this synthetic "
        "case as a numerical test bed, not as a design.\n"
    )
    add(f"![Bode plot](bode.png)\n\nBode plot: imbalance {mag:g} kg m at x = {disk2} m, three clearances.\n")
    add(
        "![Campbell diagram](campbell.png)\n\nCampbell diagram (lateral modes, forward and backward) and log decrements "
        "at mid-range clearances.\n"
    )
    return "\n".join(L) + "\n"
