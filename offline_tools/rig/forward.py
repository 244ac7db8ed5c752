"""The rig's physics forward model: influence matrices of the FE model as the probes report them.

H_s(theta) [um per g mm, complex, (4 probes, 2 disks)] at dwell speed s is the exact solver's
response to a unit unbalance at each disk (linear supports, `ImbalanceSolver.unbalance_transfer`),
mapped to the campaign's measurement convention:

- the probe planes' axial positions are parameters (the source marks them as to be calibrated):
  the solver reports x and y displacement at every node, and a plane at x_p is interpolated
  linearly between its two nodes (10 mm apart in the shipped mesh);
- each probe pair may be rotated by an angle a from the supports' x/y axes (x probe at a, y probe
  at a + 90 deg; one angle for both planes);
- the source's 1X vectors are complex-conjugated and referenced to the keyphasor, whose angular
  position relative to the holes' 0 deg is not documented: a phase lag phi.

    H_s = conj(R(a) T_s(k, c; x_p)) exp(i phi) * 1e6 um/m * 1e-6 kg m per g mm

The parameters theta, in order (`THETA_NAMES`): log10 of the x and y stiffness of the inboard and
outboard supports [N/m], log10 of the support damping [N s/m] (one value for all), phi [deg], the
two probe planes' axial positions [m] and the pair angle a [deg].
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..physics.rotor_model import Probe, RotorSpec, load_model
from ..physics.solver import ImbalanceSolver

__all__ = ["THETA_NAMES", "THETA_UNITS", "rig_model_path", "RigForward"]

THETA_NAMES = (
    "log10_kx_in",
    "log10_ky_in",
    "log10_kx_out",
    "log10_ky_out",
    "log10_c",
    "phase_lag_deg",
    "probe1_x_m",
    "probe2_x_m",
    "probe_angle_deg",
)
THETA_UNITS = ("log10 N/m",) * 4 + ("log10 N s/m", "deg", "m", "m", "deg")
_GMM_TO_KGM = 1e-6
_M_TO_UM = 1e6


def rig_model_path() -> str:
    """The shipped RK-4 model file."""
    from importlib import resources

    return str(resources.files("offline_tools.physics") / "models" / "rk4_rig.toml")


def _node_probes(spec: RotorSpec) -> RotorSpec:
    """The same rotor with an x and a y probe at every node (order: node-major, x then y)."""
    probes = tuple(
        Probe(f"n{i}_{d}", float(x), math.radians(a))
        for i, x in enumerate(spec.nodes_x)
        for d, a in (("x", 0.0), ("y", 90.0))
    )
    return dataclasses.replace(spec, probes=probes)


class RigForward:
    """theta (n, 9) -> influence matrices (n, speeds, 4, 2) complex um per g mm at fixed dwell speeds."""

    def __init__(self, speeds_rad_s: np.ndarray, spec: RotorSpec | None = None, solver: ImbalanceSolver | None = None):
        base = spec if spec is not None else load_model(rig_model_path())
        if not base.linear_in_unbalance or len(base.unbalance_planes) != 2:
            raise ValueError(f"model {base.name!r} must declare a two-plane unbalance, linear in it ([fault])")
        if len(base.probes) != 4:
            raise ValueError(f"model {base.name!r} needs four probes (x/y at two planes), got {len(base.probes)}")
        self.spec = base
        self.dense = _node_probes(base)
        self.solver = solver if solver is not None else ImbalanceSolver(self.dense)
        self.nodes_x = np.array(base.nodes_x)
        self.speeds = np.asarray(speeds_rad_s, dtype=float)
        disks = {d.name: d.x for d in base.disks}
        self.locations = np.array([disks[p] for p in base.unbalance_planes])

    def nominal_theta(self) -> np.ndarray:
        """The model file's supports (mean damping), phase lag 0, its probe planes, pair angle 0."""
        b = self.spec.bearings
        c = np.mean([[x.cxx, x.cyy] for x in b])
        k = np.log10([b[0].kxx, b[0].kyy, b[1].kxx, b[1].kyy])
        return np.array([*k, np.log10(c), 0.0, self.spec.probes[0].x, self.spec.probes[2].x, 0.0])

    def supports(self, theta: np.ndarray) -> np.ndarray:
        """(n, 2, 4) [kxx, kyy, cxx, cyy] per support from theta (n, 9)."""
        theta = np.atleast_2d(theta)
        k = 10.0 ** theta[:, :4]
        c = 10.0 ** theta[:, 4]
        inboard = np.column_stack([k[:, 0], k[:, 1], c, c])
        outboard = np.column_stack([k[:, 2], k[:, 3], c, c])
        return np.stack([inboard, outboard], axis=1)

    def _plane(self, T: np.ndarray, x: np.ndarray) -> np.ndarray:
        """x/y response at axial positions x (n,) [m] from node responses T (n, S, nodes, 2, L)."""
        if np.any(x < self.nodes_x[0]) or np.any(x > self.nodes_x[-1]):
            raise ValueError(f"probe plane positions {x} m leave the shaft [0, {self.nodes_x[-1]}] m")
        i = np.clip(np.searchsorted(self.nodes_x, x, side="right") - 1, 0, self.nodes_x.size - 2)
        f = (x - self.nodes_x[i]) / (self.nodes_x[i + 1] - self.nodes_x[i])
        n = np.arange(x.size)
        return (1 - f)[:, None, None, None] * T[n, :, i] + f[:, None, None, None] * T[n, :, i + 1]

    def influence(self, theta: np.ndarray) -> np.ndarray:
        """Influence matrices (n, speeds, 4, 2), complex um per g mm."""
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        if theta.shape[1] != len(THETA_NAMES) or not np.all(np.isfinite(theta)):
            raise ValueError(f"theta must be finite, shape (n, {len(THETA_NAMES)}) {THETA_NAMES}; got {theta.shape}")
        T = self.solver.unbalance_transfer(self.locations, self.speeds, self.supports(theta))  # (n, S, 2 nodes, L)
        n, s = T.shape[:2]
        T = T.reshape(n, s, -1, 2, T.shape[-1])  # (n, S, nodes, xy, L)
        a = np.radians(theta[:, 8])[:, None, None]
        out = []
        for p in (theta[:, 6], theta[:, 7]):
            xy = self._plane(T, p)  # (n, S, 2, L)
            X, Y = xy[:, :, 0], xy[:, :, 1]
            out += [np.cos(a) * X + np.sin(a) * Y, -np.sin(a) * X + np.cos(a) * Y]
        H = np.stack(out, axis=2)  # (n, S, 4, L)
        rot = np.exp(1j * np.radians(theta[:, 5]))[:, None, None, None]
        return np.conj(H) * rot * (_M_TO_UM * _GMM_TO_KGM)
