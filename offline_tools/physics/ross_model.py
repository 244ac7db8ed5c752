"""Every call into ROSS (ross-rotordynamics) lives here, so a ROSS upgrade touches one file.

ROSS is the reference: it builds the finite-element rotor (Timoshenko shaft elements, rigid
disks, short-bearing `CylindricalBearing`s) from a :class:`RotorSpec`, gives us the global
matrices our fast solver is built from, and runs the reference `run_unbalance_response`
the solver is checked against. Importing ROSS takes ~8 s, so it is imported lazily.

Facts about ROSS 2.3 that shape this module:
- `CylindricalBearing` tabulates coefficients at the given speeds and `BearingElement`
  interpolates them with `scipy.interpolate.UnivariateSpline` (a *smoothing* spline), so
  coefficients between or even at table speeds are not the analytic short-bearing values.
  A one-speed table is held constant, which makes a bearing built for one speed exact at
  that speed; :func:`ross_unbalance_response` therefore builds one rotor per speed.
- Its tables need speeds > 0 (it replaces 0 by 0.1 rad/s) and the unbalance force is
  proportional to speed^2, so the response at speed 0 is zero.
- Each `run_unbalance_response` holds hundreds of MB until `gc.collect()`.
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys
import warnings
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .rotor_model import RotorSpec

__all__ = [
    "import_ross",
    "build_rotor",
    "RotorMatrices",
    "rotor_matrices",
    "ross_bearing_coefficients",
    "ross_linear_support_response",
    "ross_unbalance_response",
    "ross_table_response",
    "ross_modal",
]


@contextlib.contextmanager
def _quiet_fds():
    """Send file descriptors 1 and 2 to /dev/null for the block.

    ROSS imports ccp, whose CoolProp C library prints "ERROR: Could not load REFPROP ..." (and a
    paragraph about it) straight to fd 1 when the optional, proprietary REFPROP library is absent.
    That is harmless here (no fluid properties are used) and alarming to read, and a C-level write
    cannot be caught by redirecting sys.stdout, hence the descriptor swap.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


@lru_cache(maxsize=1)
def import_ross():
    """Import ROSS once, quietly: no warnings, and not the REFPROP message its ccp dependency prints."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    with warnings.catch_warnings(), _quiet_fds():
        warnings.simplefilter("ignore")
        import ross  # noqa: PLC0415 - deliberately lazy: ~8 s

    return ross


def _materials(spec: RotorSpec):
    rs = import_ross()
    return {m.name: rs.Material(name=m.name, rho=m.rho, E=m.E, G_s=m.G_s) for m in spec.materials.values()}


def build_rotor(
    spec: RotorSpec,
    c_left: float | None = None,
    c_right: float | None = None,
    speeds: np.ndarray | list[float] | None = None,
    split_at: float | None = None,
    linear_supports: bool = False,
):
    """Build the ROSS rotor of `spec` with the given radial clearances [m].

    A model with linear supports gets ROSS `BearingElement`s with the file's coefficients when
    `linear_supports` is true (clearances and speeds are then not used).

    `speeds` [rad/s, > 0] are the bearing-table speeds. Without clearances the bearings are
    omitted (shaft and disks only). `split_at` [m] inserts an extra node inside the element
    containing that axial position (used to check between-node imbalance loads); it returns
    (rotor, node_index_of_split).
    """
    rs = import_ross()
    mats = _materials(spec)
    lengths = []
    props = []
    for s in spec.sections:
        for _ in range(s.elements):
            lengths.append(s.length / s.elements)
            props.append(s)
    split_node = None
    if split_at is not None:
        e, xi = spec.element_at(split_at)
        if not 0.0 < xi < 1.0:
            raise ValueError(f"split_at = {split_at} m is on a node")
        length = lengths[e]
        lengths[e : e + 1] = [xi * length, (1 - xi) * length]
        props[e : e + 1] = [props[e], props[e]]
        split_node = e + 1
    shaft = [
        rs.ShaftElement(L=length, idl=p.id, odl=p.od, material=mats[p.material])
        for length, p in zip(lengths, props, strict=True)
    ]

    def node(x: float, what: str) -> int:
        n = spec.node_at(x, what)
        return n + 1 if split_node is not None and n >= split_node else n

    disks = [rs.DiskElement(n=node(d.x, d.name), m=d.mass, Id=d.Id, Ip=d.Ip, tag=d.name) for d in spec.disks]
    bearings = []
    if linear_supports:
        if spec.bearing_kind != "linear":
            raise ValueError(f"model {spec.name!r} has journal bearings, not linear supports")
        for b in spec.bearings:
            n = node(b.x, b.name)
            bearings.append(rs.BearingElement(n=n, kxx=b.kxx, kyy=b.kyy, cxx=b.cxx, cyy=b.cyy, tag=b.name))
    elif c_left is not None and c_right is not None:
        clearance = {"c_left": c_left, "c_right": c_right}
        loads = spec.bearing_loads()
        spd = [float(w) for w in np.atleast_1d(np.asarray(speeds, dtype=float))]
        if not spd or min(spd) <= 0:
            raise ValueError("ROSS CylindricalBearing tables need speeds > 0 rad/s")
        for b in spec.bearings:
            bearings.append(
                rs.CylindricalBearing(
                    n=node(b.x, b.name),
                    speed=spd,
                    weight=loads[b.name],
                    bearing_length=b.length,
                    journal_diameter=b.journal_diameter,
                    radial_clearance=clearance[b.clearance_parameter],
                    oil_viscosity=b.oil_viscosity,
                    tag=b.name,
                )
            )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rotor = rs.Rotor(shaft, disks, bearings)
    return (rotor, split_node) if split_at is not None else rotor


@dataclass(frozen=True)
class RotorMatrices:
    """Clearance-independent global matrices of shaft and disks (no bearings), ROSS DOF order.

    Six DOF per node: x, y, z, alpha (rotation about x), beta (about y), theta (about z);
    units N/m, N s/m, kg (and N m/rad etc. on rotational DOF).
    """

    M: np.ndarray  # (ndof, ndof) mass
    K: np.ndarray  # (ndof, ndof) stiffness
    C: np.ndarray  # (ndof, ndof) damping
    G: np.ndarray  # (ndof, ndof) gyroscopic, multiplied by speed [rad/s] in the equations
    number_dof: int  # DOF per node
    n_nodes: int
    phi: np.ndarray  # (n_elements,) Timoshenko shear parameter 12EI/(kappa G A L^2) of each element


def rotor_matrices(spec: RotorSpec) -> RotorMatrices:
    """Global M, K, C, G of the shaft and disks, assembled by ROSS."""
    rotor = build_rotor(spec)
    return RotorMatrices(
        M=np.array(rotor.M0, dtype=float),
        K=np.array(rotor.K0, dtype=float),
        C=np.array(rotor.C0, dtype=float),
        G=np.array(rotor.G0, dtype=float),
        number_dof=int(rotor.number_dof),
        n_nodes=len(rotor.nodes),
        phi=np.array([float(el.phi) for el in rotor.shaft_elements]),
    )


def ross_bearing_coefficients(spec: RotorSpec, clearance: float, speed: float, which: int = 0) -> dict[str, float]:
    """ROSS `CylindricalBearing` coefficients (N/m, N s/m) of bearing `which` at one speed [rad/s]."""
    rs = import_ross()
    b = spec.bearings[which]
    brg = rs.CylindricalBearing(
        n=0,
        speed=[float(speed)],
        weight=spec.bearing_loads()[b.name],
        bearing_length=b.length,
        journal_diameter=b.journal_diameter,
        radial_clearance=float(clearance),
        oil_viscosity=b.oil_viscosity,
    )
    return {k: float(getattr(brg, k)[0]) for k in ("kxx", "kxy", "kyx", "kyy", "cxx", "cxy", "cyx", "cyy")}


def ross_unbalance_response(
    spec: RotorSpec,
    magnitude: float,
    node: int,
    c_left: float,
    c_right: float,
    speeds: np.ndarray,
    split_at: float | None = None,
) -> np.ndarray:
    """Reference complex 1X response at every probe, m, from ROSS `run_unbalance_response`.

    Imbalance `magnitude` [kg m] at phase 0 on `node` (or on the inserted node when
    `split_at` [m] is given). One rotor is built per speed so each bearing table holds
    exactly that speed (see the module docstring). Returns (len(speeds), n_probes) complex.
    """
    speeds = np.asarray(speeds, dtype=float)
    out = np.zeros((speeds.size, len(spec.probes)), dtype=complex)
    for i, w in enumerate(speeds):
        if w == 0.0:
            continue  # unbalance force ~ w^2: zero response (ROSS tables cannot hold w = 0)
        built = build_rotor(spec, c_left, c_right, [w], split_at=split_at)
        rotor, n_force = built if split_at is not None else (built, node)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = rotor.run_unbalance_response(n_force, magnitude, 0.0, frequency=[w])
        out[i] = _probe_phasors(spec, rotor, res.forced_resp, n_force if split_at is not None else None)[0]
        del res, rotor, built
        gc.collect()  # ROSS keeps hundreds of MB per response alive otherwise
    return out


def ross_linear_support_response(spec: RotorSpec, magnitude: float, node: int, speeds: np.ndarray) -> np.ndarray:
    """Reference 1X probe response, m, of a linear-support model (file's coefficients) from ROSS,
    imbalance `magnitude` [kg m] at phase 0 on `node`. Returns (len(speeds), n_probes) complex."""
    rotor = build_rotor(spec, linear_supports=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = rotor.run_unbalance_response(node, magnitude, 0.0, frequency=np.asarray(speeds, dtype=float))
    out = _probe_phasors(spec, rotor, res.forced_resp)
    del res, rotor
    gc.collect()
    return out


def _probe_phasors(spec: RotorSpec, rotor, forced_resp: np.ndarray, shift_from: int | None = None) -> np.ndarray:
    """Probe-direction phasors (n_freq, n_probes) from ROSS's full forced response."""
    nd = rotor.number_dof
    out = np.zeros((forced_resp.shape[1], len(spec.probes)), dtype=complex)
    for j, p in enumerate(spec.probes):
        n = spec.node_at(p.x, p.name)
        if shift_from is not None and n >= shift_from:
            n += 1
        out[:, j] = forced_resp[nd * n] * np.cos(p.angle) + forced_resp[nd * n + 1] * np.sin(p.angle)
    return out


def ross_table_response(
    spec: RotorSpec, magnitude: float, node: int, c_left: float, c_right: float, speeds: np.ndarray
) -> np.ndarray:
    """ROSS's ordinary use: one rotor, bearing tables at all `speeds` [rad/s, > 0], one call.

    The coefficients then come from ROSS's smoothing spline, not the analytic model, so this
    differs from the exact response; it is here to time and measure that. (n_speeds, n_probes).
    """
    rotor = build_rotor(spec, c_left, c_right, speeds)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = rotor.run_unbalance_response(node, magnitude, 0.0, frequency=np.asarray(speeds, dtype=float))
    out = _probe_phasors(spec, rotor, res.forced_resp)
    del res, rotor
    gc.collect()
    return out


def ross_modal(spec: RotorSpec, c_left: float, c_right: float, speed: float, num_modes: int = 12):
    """Damped natural frequencies [rad/s] and log decrements at one rotor speed [rad/s]."""
    rotor = build_rotor(spec, c_left, c_right, [max(speed, 0.1)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        modal = rotor.run_modal(speed=speed, num_modes=num_modes)
    return np.asarray(modal.wd), np.asarray(modal.log_dec)
