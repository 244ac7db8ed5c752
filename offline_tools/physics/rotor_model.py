"""Rotor model files: the data-driven description of one machine.

A model file (TOML) says what the rotor is made of -- materials, shaft sections and their
mesh, rigid disks, bearings, probes -- and which parameters are uncertain
(imbalance magnitude and location, bearing clearances) with their ranges.

Two bearing kinds: `kind = "journal"` (the default: plain hydrodynamic bearing, short-bearing
coefficients from its clearance) and `kind = "linear"` (a support of given direct stiffness and
damping, possibly different in x and y, e.g. a rolling-element or bushing support on a
pedestal). A model may declare its fault (`[fault]`): the balancing planes (disk names) that
carry a complex unbalance, and whether the response is linear in it. Nothing in the
solver or the dataset code knows about a particular rotor: they read a :class:`RotorSpec`.

This module is pure Python (no ROSS, no numpy linear algebra). Statics (bearing loads)
and the mesh live here because they follow from the geometry alone.

Units are SI throughout: metres, kilograms, pascals, radians, newtons.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = [
    "GRAVITY",
    "Material",
    "ShaftSection",
    "Disk",
    "Bearing",
    "LinearBearing",
    "Probe",
    "ParameterRange",
    "RotorSpec",
    "ModelFileError",
    "load_model",
    "default_model_path",
    "PARAMETER_NAMES",
    "INPUT_UNITS",
]

GRAVITY = 9.80665
"""Standard gravity, m/s^2."""

PARAMETER_NAMES = ("magnitude", "location", "c_left", "c_right")
"""The diagnosed parameter vector, in order: imbalance magnitude [kg m], imbalance axial
location [m], left and right bearing radial clearance [m]. Speed [rad/s] is the 5th input."""

INPUT_UNITS = {"magnitude": "kg m", "location": "m", "c_left": "m", "c_right": "m", "speed": "rad/s"}
"""Unit of every model input, in input order (the four parameters, then speed)."""

_NODE_TOL = 1e-9  # m: a disk/bearing/probe position must sit on a node within this


class ModelFileError(ValueError):
    """A model file is missing, malformed, or describes an inconsistent rotor."""


@dataclass(frozen=True)
class Material:
    """Isotropic elastic material."""

    name: str
    rho: float  # density, kg/m^3
    E: float  # Young's modulus, Pa
    G_s: float  # shear modulus, Pa


@dataclass(frozen=True)
class ShaftSection:
    """A cylindrical stretch of shaft, meshed into `elements` equal Timoshenko beams."""

    length: float  # m
    od: float  # outer diameter, m
    id: float  # inner diameter, m
    elements: int
    material: str


@dataclass(frozen=True)
class Disk:
    """Rigid disk (impeller, balancing disk) at a node, from geometry or given inertia."""

    name: str
    x: float  # axial position, m
    mass: float  # kg
    Id: float  # diametral moment of inertia, kg m^2
    Ip: float  # polar moment of inertia, kg m^2


@dataclass(frozen=True)
class Bearing:
    """Plain hydrodynamic journal bearing, short-bearing approximation.

    The radial clearance is not stored here: it is an influential parameter
    (`clearance_parameter` names it) given per evaluation.
    """

    name: str
    x: float  # axial position, m
    length: float  # axial bearing length, m
    journal_diameter: float  # m
    oil_viscosity: float  # dynamic viscosity, Pa s
    clearance_parameter: str  # "c_left" or "c_right"


@dataclass(frozen=True)
class LinearBearing:
    """Linear support: direct stiffness [N/m] and damping [N s/m] in x and y, no cross-coupling.

    The file's values are nominal; a calibration may pass other values per evaluation
    (`ImbalanceSolver.unbalance_transfer`).
    """

    name: str
    x: float  # axial position, m
    kxx: float  # N/m
    kyy: float  # N/m
    cxx: float  # N s/m
    cyy: float  # N s/m

    def dynamic_stiffness(self, speed: np.ndarray) -> np.ndarray:
        """K + i w C at speeds [rad/s], complex (..., 2, 2), N/m."""
        w = np.asarray(speed, dtype=float)
        out = np.zeros(w.shape + (2, 2), dtype=complex)
        out[..., 0, 0] = self.kxx + 1j * w * self.cxx
        out[..., 1, 1] = self.kyy + 1j * w * self.cyy
        return out


@dataclass(frozen=True)
class Probe:
    """Displacement probe at a node, measuring along `angle` from the x axis in the x-y plane."""

    name: str
    x: float  # axial position, m
    angle: float  # rad; 0 = horizontal x, pi/2 = vertical y


@dataclass(frozen=True)
class ParameterRange:
    """Allowed range of one input, inclusive."""

    name: str
    low: float
    high: float
    unit: str

    def check(self, value: float) -> None:
        """Raise ValueError naming the parameter when `value` is non-finite or outside the range."""
        if not math.isfinite(value) or value < self.low or value > self.high:
            raise ValueError(
                f"{self.name} = {value!r} {self.unit} is outside the allowed range "
                f"[{self.low!r}, {self.high!r}] {self.unit}"
            )


@dataclass(frozen=True)
class RotorSpec:
    """A whole rotor model as read from a model file."""

    name: str
    description: str
    materials: dict[str, Material]
    sections: tuple[ShaftSection, ...]
    disks: tuple[Disk, ...]
    bearings: tuple[Bearing, ...] | tuple[LinearBearing, ...]
    probes: tuple[Probe, ...]
    ranges: dict[str, ParameterRange]
    source_sha256: str
    source_path: str = ""
    extra: dict = field(default_factory=dict)
    unbalance_planes: tuple[str, ...] = ()  # disk names carrying the fault's complex unbalance ([fault])
    linear_in_unbalance: bool = False  # the model declares its response linear in that unbalance

    @property
    def bearing_kind(self) -> str:
        """"journal" or "linear" (a model's bearings are all of one kind)."""
        return "linear" if isinstance(self.bearings[0], LinearBearing) else "journal"

    # --- mesh -----------------------------------------------------------------------------
    @property
    def element_lengths(self) -> list[float]:
        """Length of every shaft element, m, left to right."""
        out: list[float] = []
        for s in self.sections:
            out.extend([s.length / s.elements] * s.elements)
        return out

    @property
    def nodes_x(self) -> list[float]:
        """Axial position of every node, m (node 0 at x = 0)."""
        xs = [0.0]
        for length in self.element_lengths:
            xs.append(xs[-1] + length)
        return xs

    @property
    def shaft_length(self) -> float:
        """Total shaft length, m."""
        return sum(s.length for s in self.sections)

    def node_at(self, x: float, what: str) -> int:
        """Index of the node at axial position `x` [m]; ModelFileError if there is none."""
        xs = self.nodes_x
        i = min(range(len(xs)), key=lambda k: abs(xs[k] - x))
        if abs(xs[i] - x) > _NODE_TOL * max(1.0, self.shaft_length):
            raise ModelFileError(
                f"{what} at x = {x} m is not on a shaft node (nearest node {i} at x = {xs[i]:.6g} m); "
                "add a section boundary there"
            )
        return i

    def element_at(self, x: float) -> tuple[int, float]:
        """Element index containing axial position `x` [m] and local coordinate xi in [0, 1]."""
        xs = self.nodes_x
        if not (xs[0] <= x <= xs[-1]):
            raise ValueError(f"location = {x} m is outside the shaft [0, {xs[-1]}] m")
        for e in range(len(xs) - 1):
            if x <= xs[e + 1] or e == len(xs) - 2:
                return e, (x - xs[e]) / (xs[e + 1] - xs[e])
        raise AssertionError("unreachable")

    # --- statics -------------------------------------------------------------------------
    def mass_distribution(self) -> list[tuple[float, float]]:
        """(mass [kg], axial centre [m]) of every shaft element and disk."""
        out = []
        xs = self.nodes_x
        k = 0
        for s in self.sections:
            mat = self.materials[s.material]
            area = math.pi / 4 * (s.od**2 - s.id**2)
            for _ in range(s.elements):
                length = xs[k + 1] - xs[k]
                out.append((mat.rho * area * length, 0.5 * (xs[k] + xs[k + 1])))
                k += 1
        out.extend((d.mass, d.x) for d in self.disks)
        return out

    @property
    def total_mass(self) -> float:
        """Rotor mass (shaft and disks), kg."""
        return sum(m for m, _ in self.mass_distribution())

    def bearing_loads(self) -> dict[str, float]:
        """Static gravity load carried by each bearing, N, from equilibrium of forces and moments.

        Two supports make the rotor statically determinate: taking moments about each
        bearing gives the other's reaction (rigid-body statics; shaft flexibility does
        not change the reactions of a two-support beam).
        """
        if len(self.bearings) != 2:
            raise ModelFileError("bearing loads from statics need exactly two bearings")
        a, b = self.bearings
        span = b.x - a.x
        ra = sum(m * GRAVITY * (b.x - x) for m, x in self.mass_distribution()) / span
        rb = sum(m * GRAVITY * (x - a.x) for m, x in self.mass_distribution()) / span
        for brg, load in ((a, ra), (b, rb)):
            if load <= 0:
                raise ModelFileError(
                    f"bearing {brg.name!r} would carry a non-positive static load ({load:.3g} N); "
                    "the rotor overhangs too far for a journal bearing model"
                )
        return {a.name: ra, b.name: rb}


# --- loading ------------------------------------------------------------------------------


def default_model_path() -> Path:
    """Path of the embedded default model, the six-stage compressor."""
    return Path(str(resources.files("offline_tools.physics") / "models" / "six_stage_compressor.toml"))


def _get(table: dict, key: str, where: str, kind: type = float):
    if key not in table:
        raise ModelFileError(f"{where}: missing key {key!r}")
    value = table[key]
    try:
        if kind is float:
            value = float(value)
            if not math.isfinite(value):
                raise ValueError
        elif kind is int:
            if isinstance(value, bool) or int(value) != value:
                raise ValueError
            value = int(value)
        elif kind is str:
            value = str(value)
    except (TypeError, ValueError) as err:
        raise ModelFileError(f"{where}: {key} = {table[key]!r} is not a valid {kind.__name__}") from err
    return value


def _positive(value: float, what: str) -> float:
    if value <= 0:
        raise ModelFileError(f"{what} must be positive, got {value}")
    return value


def _disk(d: dict, i: int, materials: dict[str, Material]) -> Disk:
    where = f"disks[{i}]"
    name = str(d.get("name", f"disk{i + 1}"))
    x = _get(d, "x", where)
    if "mass" in d:
        mass = _positive(_get(d, "mass", where), f"{where}.mass")
        Id = _positive(_get(d, "Id", where), f"{where}.Id")
        Ip = _positive(_get(d, "Ip", where), f"{where}.Ip")
    else:
        # Solid annular disk from geometry, as ROSS's DiskElement.from_geometry does.
        mat_name = _get(d, "material", where, str)
        if mat_name not in materials:
            raise ModelFileError(f"{where}: unknown material {mat_name!r}")
        rho = materials[mat_name].rho
        w = _positive(_get(d, "width", where), f"{where}.width")
        do = _positive(_get(d, "od", where), f"{where}.od")
        di = _get(d, "id", where)
        if not 0 <= di < do:
            raise ModelFileError(f"{where}: need 0 <= id < od, got id={di}, od={do}")
        mass = rho * math.pi * w * (do**2 - di**2) / 4
        Ip = mass * (do**2 + di**2) / 8
        Id = Ip / 2 + mass * w**2 / 12
    return Disk(name=name, x=x, mass=mass, Id=Id, Ip=Ip)


def load_model(path: str | Path | None = None) -> RotorSpec:
    """Read and validate a rotor model file (TOML). `None` loads the embedded default."""
    path = default_model_path() if path is None else Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise ModelFileError(f"cannot read model file {path}: {err.strerror or err}") from err
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ModelFileError(f"model file {path} is not valid TOML: {err}") from err
    try:
        spec = _parse(doc, hashlib.sha256(raw).hexdigest(), str(path))
    except ModelFileError as err:
        raise ModelFileError(f"{path}: {err}") from err
    return spec


def _parse(doc: dict, sha: str, path: str) -> RotorSpec:
    model = doc.get("model", {})
    name = str(model.get("name", Path(path).stem))
    materials = {}
    for i, m in enumerate(doc.get("materials", [])):
        where = f"materials[{i}]"
        mat = Material(
            name=_get(m, "name", where, str),
            rho=_positive(_get(m, "rho", where), f"{where}.rho"),
            E=_positive(_get(m, "E", where), f"{where}.E"),
            G_s=_positive(_get(m, "G_s", where), f"{where}.G_s"),
        )
        materials[mat.name] = mat
    if not materials:
        raise ModelFileError("no [[materials]] given")

    sections = []
    for i, s in enumerate(doc.get("shaft", [])):
        where = f"shaft[{i}]"
        sec = ShaftSection(
            length=_positive(_get(s, "length", where), f"{where}.length"),
            od=_positive(_get(s, "od", where), f"{where}.od"),
            id=_get(s, "id", where) if "id" in s else 0.0,
            elements=int(_positive(_get(s, "elements", where, int), f"{where}.elements")),
            material=_get(s, "material", where, str),
        )
        if sec.material not in materials:
            raise ModelFileError(f"{where}: unknown material {sec.material!r}")
        if not 0 <= sec.id < sec.od:
            raise ModelFileError(f"{where}: need 0 <= id < od, got id={sec.id}, od={sec.od}")
        sections.append(sec)
    if not sections:
        raise ModelFileError("no [[shaft]] sections given")

    disks = tuple(_disk(d, i, materials) for i, d in enumerate(doc.get("disks", [])))

    bearings = []
    for i, b in enumerate(doc.get("bearings", [])):
        where = f"bearings[{i}]"
        kind = str(b.get("kind", "journal"))
        if kind == "linear":
            bearings.append(
                LinearBearing(
                    name=_get(b, "name", where, str),
                    x=_get(b, "x", where),
                    **{k: _positive(_get(b, k, where), f"{where}.{k}") for k in ("kxx", "kyy", "cxx", "cyy")},
                )
            )
            continue
        if kind != "journal":
            raise ModelFileError(f"{where}: kind = {kind!r}, expected 'journal' or 'linear'")
        bearings.append(
            Bearing(
                name=_get(b, "name", where, str),
                x=_get(b, "x", where),
                length=_positive(_get(b, "length", where), f"{where}.length"),
                journal_diameter=_positive(_get(b, "journal_diameter", where), f"{where}.journal_diameter"),
                oil_viscosity=_positive(_get(b, "oil_viscosity", where), f"{where}.oil_viscosity"),
                clearance_parameter=_get(b, "clearance_parameter", where, str),
            )
        )
    if len(bearings) != 2:
        raise ModelFileError(f"exactly two [[bearings]] are supported, got {len(bearings)}")
    bearings.sort(key=lambda b: b.x)
    linear = [isinstance(b, LinearBearing) for b in bearings]
    if any(linear) and not all(linear):
        raise ModelFileError("both [[bearings]] must be of one kind ('journal' or 'linear')")
    if not linear[0] and {b.clearance_parameter for b in bearings} != {"c_left", "c_right"}:
        raise ModelFileError("the two bearings must use clearance_parameter 'c_left' and 'c_right'")

    probes = []
    for i, p in enumerate(doc.get("probes", [])):
        where = f"probes[{i}]"
        probes.append(
            Probe(
                name=_get(p, "name", where, str),
                x=_get(p, "x", where),
                angle=math.radians(_get(p, "angle_deg", where)),
            )
        )
    if not probes:
        raise ModelFileError("no [[probes]] given")

    ranges = {}
    rtab = doc.get("ranges", {})
    # clearances are inputs of journal-bearing models only; a linear-support model needs the speed range
    # and may give the others (its supports are passed per evaluation instead)
    required = ("speed",) if linear[0] else tuple(INPUT_UNITS)
    for key, unit in INPUT_UNITS.items():
        where = f"ranges.{key}"
        pair = rtab.get(key)
        if pair is None and key not in required:
            continue
        if not isinstance(pair, list) or len(pair) != 2:
            raise ModelFileError(f"{where} must be a [low, high] pair")
        low, high = (_get({"v": v}, "v", where) for v in pair)
        if not low < high:
            raise ModelFileError(f"{where}: need low < high, got {pair}")
        ranges[key] = ParameterRange(key, low, high, unit)

    fault = doc.get("fault", {})
    planes = tuple(str(p) for p in fault.get("planes", ()))
    unknown = [p for p in planes if p not in {d.name for d in disks}]
    if unknown:
        raise ModelFileError(f"fault.planes {unknown} are not disk names")
    lin_u = fault.get("linear_in_unbalance", False)
    if not isinstance(lin_u, bool):
        raise ModelFileError(f"fault.linear_in_unbalance = {lin_u!r} must be true or false")

    spec = RotorSpec(
        name=name,
        description=str(model.get("description", "")),
        materials=materials,
        sections=tuple(sections),
        disks=disks,
        bearings=tuple(bearings),
        probes=tuple(probes),
        ranges=ranges,
        source_sha256=sha,
        source_path=path,
        extra={
            k: v
            for k, v in doc.items()
            if k not in {"model", "materials", "shaft", "disks", "bearings", "probes", "ranges", "fault"}
        },
        unbalance_planes=planes,
        linear_in_unbalance=lin_u,
    )
    # Positions must sit on nodes: fail at load time, naming the element.
    for d in spec.disks:
        spec.node_at(d.x, f"disk {d.name!r}")
    for b in spec.bearings:
        spec.node_at(b.x, f"bearing {b.name!r}")
    for p in spec.probes:
        spec.node_at(p.x, f"probe {p.name!r}")
    loc = spec.ranges.get("location")
    if loc is not None and (loc.low < 0 or loc.high > spec.shaft_length):
        raise ModelFileError(f"ranges.location [{loc.low}, {loc.high}] m leaves the shaft [0, {spec.shaft_length}] m")
    if spec.bearing_kind == "journal":
        for c in ("c_left", "c_right"):
            if spec.ranges[c].low <= 0:
                raise ModelFileError(f"ranges.{c} must be strictly positive clearances")
        spec.bearing_loads()  # raises for an overhang that leaves a journal bearing unloaded
    return spec
