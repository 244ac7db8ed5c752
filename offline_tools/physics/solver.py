"""Exact, batched 1X imbalance response of a rotor on journal bearings or linear supports.

The finite-element model is ROSS's (same matrices, same bearing formulas); only the linear
algebra is reorganised, without approximation:

1. Lateral DOF (x, y, alpha, beta) decouple from axial/torsional ones for a straight shaft,
   and the unbalance only loads lateral DOF, so only those n = 4 * nodes are kept.
2. Synchronous dynamic stiffness (ROSS's `transfer_matrix` with speed = frequency = w):
       Z(w) = K + Kb(w) - w^2 M + i w (C + Cb(w) + w G).
   Split Kb + i w Cb = Kc + D(w, c) with a constant isotropic *complex* reference stiffness
   Kc at the bearings (film stiffness and damping at mid speed; the damping part keeps Z0
   regular at every real speed, see `ImbalanceSolver.__init__`). The rest,
   Z0(s) = (K + Kc) + s C + s^2 (M - i G) with s = i w, is a quadratic matrix polynomial
   (a pencil in w^2 when the shaft is undamped, C = 0); its linearisation
   (A0 + s A1) z = [f; 0] has the eigen-decomposition A0 V = -A1 V Lambda, hence
   Z0(s)^-1 = V_top (s - Lambda)^-1 (A1 V)^-1 [I; 0]: every speed costs a diagonal scaling
   instead of a factorisation.
3. The bearing part D (4 x 4: x, y at two bearings) is added back exactly with the
   Woodbury identity: q = h - H_B (I + D A)^-1 D h_B, where h = Z0^-1 f, A = B^T Z0^-1 B.
4. The unbalance force is ROSS's: F_x = m w^2 e^{i phi}, F_y = -i m w^2 e^{i phi}. A location
   between nodes gets the consistent nodal loads of its Timoshenko element (the element's
   cubic shape functions with its shear parameter phi), so the response is continuous in
   location and equals the nodal one on nodes.

The result at a probe is the complex phasor X cos(a) + Y sin(a) along the probe angle a,
as ROSS's `Probe`; its modulus is the 0-peak amplitude.

Linear supports (`kind = "linear"` bearings) enter step 3 the same way with D = Kb + i w Cb - Kc,
their coefficients either the model file's or given per query (`unbalance_transfer`, for a
calibration of the supports); the rest of the decomposition does not depend on them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from threadpoolctl import ThreadpoolController

from . import journal_bearing
from .rotor_model import PARAMETER_NAMES, LinearBearing, RotorSpec

__all__ = [
    "SOLVER_VERSION",
    "Response",
    "ImbalanceSolver",
    "MIN_SPEED",
    "as_params",
    "validate_inputs",
    "shape_function_loads",
    "blas_single_thread",
]

SOLVER_VERSION = "modal-woodbury-2"
"""Changes whenever the solver's numbers could change; datasets record it."""

_C = ("c_left", "c_right")
_LAT = (0, 1, 3, 4)  # x, y, alpha, beta within ROSS's 6 DOF per node
_MIN_LOSS = 0.1  # least loss factor Im / Re of the reference support (see ImbalanceSolver.__init__)
_THREADS = ThreadpoolController()  # found once: a fresh threadpool_limits() costs ~0.3 ms per call


MIN_SPEED = 1e-6
"""rad/s. Speeds in [0, MIN_SPEED) return exactly 0, the limit at standstill. The response
falls like w^2 (probes between the bearings) to w^2.25 (probes at the bearings, whose film
stiffens as w -> 0), so at MIN_SPEED it is below 1e-18 of its peak (measured: 4e-20 on the
compressor, 4e-19 on the test rig). Far lower (< ~1e-20 rad/s) the film eccentricity rounds
to 1 and the short-bearing coefficients are no longer representable (NaN near 4e-30)."""


def _positive_int(name: str, value) -> int:
    """`value` as an int >= 1; ValueError naming `name` otherwise (bool and floats refused)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def blas_single_thread():
    """Context manager limiting BLAS to one thread (the solver's products are small, memory-bound)."""
    return _THREADS.limit(limits=1, user_api="blas")


@dataclass(frozen=True)
class Response:
    """1X response at the probes.

    complex_m: (n, n_speeds, n_probes) complex, metres (phasor along each probe's direction).
    """

    complex_m: np.ndarray

    @property
    def amplitude_um(self) -> np.ndarray:
        """0-peak amplitude, micrometres, (n, n_speeds, n_probes)."""
        return np.abs(self.complex_m) * 1e6


def _real_array(name: str, a) -> np.ndarray:
    """`a` as a float array; ValueError naming `name` for complex or non-numeric input."""
    arr = np.asarray(a)
    if np.iscomplexobj(arr):
        raise ValueError(f"{name} must be real, got complex values (dtype {arr.dtype})")
    try:
        return arr.astype(float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be numeric, got dtype {arr.dtype}: {err}") from err


def as_params(params) -> np.ndarray:
    """Parameter sets as a real (n, 4) array; one set may be given as (4,).

    ValueError, with the shape given, for any other shape and for complex input.
    """
    arr = _real_array("params", params)
    if arr.ndim == 1 and arr.size == len(PARAMETER_NAMES):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != len(PARAMETER_NAMES):
        raise ValueError(
            f"params must have shape (n, {len(PARAMETER_NAMES)}) for {PARAMETER_NAMES} "
            f"(or ({len(PARAMETER_NAMES)},) for one set), got shape {np.shape(params)}"
        )
    return arr


def validate_inputs(spec: RotorSpec, params: np.ndarray, speeds: np.ndarray | None = None) -> None:
    """Raise ValueError naming the first bad value: its row (and column), parameter, value and range.

    params: (n, 4) or (4,); speeds: (s,) shared or (n, s) per row, rad/s. Complex input and
    wrong shapes are refused with the shape given.
    """
    params = as_params(params)
    for j, name in enumerate(PARAMETER_NAMES):
        _check_column(spec, name, params[:, j], "params row {}")
    if speeds is not None:
        speeds = _real_array("speeds", speeds)
        if speeds.ndim > 2 or (speeds.ndim == 2 and speeds.shape[0] != params.shape[0]):
            raise ValueError(
                f"speeds must have shape (s,) or ({params.shape[0]}, s) for {params.shape[0]} parameter sets, "
                f"got shape {speeds.shape}"
            )
        if speeds.ndim == 2:
            s = speeds.shape[1]
            _check_column(spec, "speed", speeds.ravel(), "speeds row {}", lambda i: (i // s, i % s))
        else:
            _check_column(spec, "speed", speeds.ravel(), "speeds[{}]")


def _check_column(spec: RotorSpec, name: str, col: np.ndarray, where: str, index=lambda i: i) -> None:
    """Raise for the first non-finite or out-of-range value, prefixed with where.format(index(i))."""
    r = spec.ranges[name]
    bad = ~np.isfinite(col) | (col < r.low) | (col > r.high)
    if bad.any():
        i = int(np.argmax(bad))
        pos = index(i)
        label = where.format(pos if not isinstance(pos, tuple) else f"{pos[0]}, column {pos[1]}")
        try:
            r.check(float(col[i]))  # raises with the parameter, value and range
        except ValueError as err:
            raise ValueError(f"{label}: {err}") from None


def shape_function_loads(xi: np.ndarray, length: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Consistent nodal loads of a unit transverse point force in a Timoshenko element.

    xi: (n,) local position in [0, 1]; length: (n,) element length [m]; phi: (n,) shear
    parameter. Returns (n, 4) weights for [u0, L-scaled rotation 0, u1, rotation 1]: the
    element's displacement shape functions (Przemieniecki; Friswell 2010 eq. 5.47):
        N1 = (1 - 3xi^2 + 2xi^3 + phi (1 - xi)) / (1 + phi)
        N2 = L (xi - 2xi^2 + xi^3 + phi (xi - xi^2) / 2) / (1 + phi)
        N3 = (3xi^2 - 2xi^3 + phi xi) / (1 + phi)
        N4 = L (-xi^2 + xi^3 - phi (xi - xi^2) / 2) / (1 + phi)
    """
    x2, x3 = xi * xi, xi * xi * xi
    d = 1.0 + phi
    n1 = (1 - 3 * x2 + 2 * x3 + phi * (1 - xi)) / d
    n2 = length * (xi - 2 * x2 + x3 + phi * (xi - x2) / 2) / d
    n3 = (3 * x2 - 2 * x3 + phi * xi) / d
    n4 = length * (-x2 + x3 - phi * (xi - x2) / 2) / d
    return np.stack([n1, n2, n3, n4], axis=-1)


class ImbalanceSolver:
    """Batched exact 1X response for one rotor model. Build once (~1 s), query many times."""

    def __init__(self, spec: RotorSpec, matrices=None):
        self.spec = spec
        if matrices is None:
            from .matrix_cache import solver_matrices  # stored beside the model file; else ROSS (slow)

            matrices = solver_matrices(spec)
        nd = matrices.number_dof
        n_nodes = matrices.n_nodes
        lat = np.array([nd * k + d for k in range(n_nodes) for d in _LAT])
        idx = np.full(nd * n_nodes, -1)
        idx[lat] = np.arange(lat.size)
        M = matrices.M[np.ix_(lat, lat)]
        K = matrices.K[np.ix_(lat, lat)].astype(complex)
        C = matrices.C[np.ix_(lat, lat)]
        G = matrices.G[np.ix_(lat, lat)]
        n = lat.size
        self.lateral = {"M": M, "K": K.real.copy(), "C": C, "G": G}  # shaft + disks, lateral DOF only

        self._loads = spec.bearing_loads() if spec.bearing_kind == "journal" else {}  # film statics only
        self._bearing_dofs = np.array(
            [[idx[nd * spec.node_at(b.x, b.name) + d] for d in (0, 1)] for b in spec.bearings]
        )  # (2 bearings, 2)
        # Reference support Kc: a constant isotropic complex stiffness k_ref [N/m] at each
        # bearing, the mean direct film dynamic stiffness K + i w C at mid clearance and mid
        # speed. Its imaginary part (the film damping at mid speed, held constant like a loss
        # factor) keeps Z0 regular on the whole real speed axis: with a real k_ref the reference
        # system is undamped and singular at its own natural frequencies, where the Woodbury
        # correction cancels two huge terms (relative error ~1e-16 / |w / w_ref - 1|, up to 1
        # on the pole). The loss factor is at least _MIN_LOSS so that a support without film
        # damping cannot bring the poles back. Any constant is exact (D takes the rest); a
        # constant keeps Z0 a pencil in w^2, so the undamped-shaft path below still applies.
        # (a linear-support model has no clearances: its _film ignores them)
        mid_c = np.array([0.5 * (spec.ranges[c].low + spec.ranges[c].high) if c in spec.ranges else 1.0 for c in _C])
        mid_w = max(0.5 * (spec.ranges["speed"].low + spec.ranges["speed"].high), 1.0)
        k_mid = self._film(np.full((1, 1), mid_w), mid_c[None, None, :])[0, 0]  # (2, 2, 2)
        k_dir = np.array([0.5 * (k_mid[b, 0, 0] + k_mid[b, 1, 1]) for b in range(2)])
        self._k_ref = k_dir.real + 1j * np.maximum(k_dir.imag, _MIN_LOSS * np.abs(k_dir.real))
        for b in range(2):
            for d in (0, 1):
                i = self._bearing_dofs[b, d]
                K[i, i] += self._k_ref[b]

        # Symmetric diagonal scaling of the DOF, S = |diag K'|^-1/2, before the eigen-
        # decomposition: translations (diagonal 3e10-1e11 N/m on the compressor) and rotations
        # (4e7-2e8 N m/rad) then carry equal weight, which made the result 3x (compressor) and
        # 6x (rig) more accurate against a dense solve (docs/simulator.md). Z0^-1 = S (S Z0 S)^-1 S.
        S = 1.0 / np.sqrt(np.abs(np.diag(K)))
        Ks = S[:, None] * K * S[None, :]
        Ms = S[:, None] * (M - 1j * G) * S[None, :]  # synchronous mass Mc = M - i G, scaled
        if not C.any():
            # Undamped shaft: Z0 = K' - w^2 Mc is a linear pencil in w^2; K' v = mu Mc v gives
            # Z0^-1 = V (mu - w^2)^-1 (Mc V)^-1 at half the size of the general case.
            mu, Vs = sla.eig(Ks, Ms)
            W = np.linalg.solve(Ms @ Vs, np.eye(n, dtype=complex)) * S[None, :]
            self._quadratic = True
            self._lam = mu
        else:
            # General case: linearise in s = i w with the second block scaled by a typical
            # frequency sc [rad/s], which balances K' against sc^2 Mc; unscaled the
            # decomposition loses ~1e-4 of accuracy, scaled ~1e-10.
            sc = max(self.spec.ranges["speed"].high, 1.0)
            Cs = S[:, None] * C * S[None, :]
            Z = np.zeros((n, n), dtype=complex)
            A0 = np.block([[Ks, Z], [Z, -(sc**2) * Ms]])
            A1 = np.block([[Cs.astype(complex), sc * Ms], [sc * Ms, Z]])
            lam, Vs = sla.eig(A0, -A1)
            W = np.linalg.solve(A1 @ Vs, np.eye(2 * n, n, dtype=complex)) * S[None, :]  # (A1 V)^-1 [I; 0] S
            self._quadratic = False
            self._lam = lam
        V = S[:, None] * Vs[:n]  # modal shapes in physical lateral DOF (top block of the linearisation)
        probe_dofs = np.array(
            [[idx[nd * spec.node_at(p.x, p.name) + d] for d in (0, 1)] for p in spec.probes]
        )  # (n_probes, 2)
        ang = np.array([p.angle for p in spec.probes])
        # Output rows (in modal coordinates): probe directions, then the 4 bearing DOF.
        Vt = V
        self._V_out = np.concatenate(
            [
                np.cos(ang)[:, None] * Vt[probe_dofs[:, 0]] + np.sin(ang)[:, None] * Vt[probe_dofs[:, 1]],
                Vt[self._bearing_dofs.ravel()],
            ]
        )  # (n_probes + 4, 2n)
        self._W = W  # columns: lateral DOF
        self._W_b = W[:, self._bearing_dofs.ravel()]  # (modes, 4)
        # Speed-only transfer blocks as one matrix, so each (query, speed) costs one zgemm row:
        # [A | HB] = E @ T with T[k, (i, j)] = V_out[i, k] W_b[k, j]; i over bearings then probes.
        P = len(spec.probes)
        rows = np.concatenate([self._V_out[P:], self._V_out[:P]])  # (4 + P, modes)
        self._T = np.einsum("ik,kj->kij", rows, self._W_b).reshape(rows.shape[1], -1)  # (modes, (4+P)*4)
        self.n_probes = len(spec.probes)

        # Element data for consistent loads.
        xs = np.array(spec.nodes_x)
        self._nodes_x = xs
        self._elem_len = np.diff(xs)
        self._phi = np.asarray(matrices.phi, dtype=float)
        lat_of = lambda node, d: idx[nd * node + d]  # noqa: E731
        ne = xs.size - 1
        # DOF of each element for x-direction [x0, beta0, x1, beta1] and y [y0, alpha0, y1, alpha1].
        self._edofs_x = np.array([[lat_of(e, 0), lat_of(e, 4), lat_of(e + 1, 0), lat_of(e + 1, 4)] for e in range(ne)])
        self._edofs_y = np.array([[lat_of(e, 1), lat_of(e, 3), lat_of(e + 1, 1), lat_of(e + 1, 3)] for e in range(ne)])

    # --- pieces ----------------------------------------------------------------------------
    @property
    def bearing_dofs(self) -> np.ndarray:
        """(2 bearings, 2) indices of the bearing x, y DOF among the lateral DOF."""
        return self._bearing_dofs

    def film_coefficients(self, speed: float, c_left: float, c_right: float) -> tuple[np.ndarray, np.ndarray]:
        """Oil-film stiffness [N/m] and damping [N s/m] of both bearings, each (2, 2, 2), speed > 0 rad/s."""
        clear = {"c_left": c_left, "c_right": c_right}
        ks, cs = [], []
        for brg in self.spec.bearings:
            k, c = journal_bearing.dynamic_coefficients(
                speed,
                clear[brg.clearance_parameter],
                self._loads[brg.name],
                brg.length,
                brg.journal_diameter,
                brg.oil_viscosity,
            )
            ks.append(k)
            cs.append(c)
        return np.stack(ks), np.stack(cs)

    def _film(self, speed: np.ndarray, clearance: np.ndarray) -> np.ndarray:
        """Oil-film dynamic stiffness, complex (..., 2 bearings, 2, 2), N/m; speed > 0 rad/s.

        clearance: (..., 2) [c_left, c_right] m; bearings in axial order.
        """
        out = []
        for brg in self.spec.bearings:
            if isinstance(brg, LinearBearing):
                out.append(np.broadcast_to(brg.dynamic_stiffness(speed), clearance.shape[:-1] + (2, 2)))
                continue
            out.append(
                journal_bearing.dynamic_stiffness(
                    speed,
                    clearance[..., ("c_left", "c_right").index(brg.clearance_parameter)],
                    self._loads[brg.name],
                    brg.length,
                    brg.journal_diameter,
                    brg.oil_viscosity,
                )
            )
        return np.stack(out, axis=-3)

    def load_vectors(self, location: np.ndarray) -> np.ndarray:
        """Modal force coordinates g = W f of a unit (1 kg m, w = 1) imbalance, (n, modes) complex.

        Unit imbalance at phase 0: F_x = 1, F_y = -i (ROSS's convention), distributed with
        the consistent loads of the element containing each location [m].
        """
        location = np.asarray(location, dtype=float)
        e = np.clip(np.searchsorted(self._nodes_x, location, side="right") - 1, 0, self._elem_len.size - 1)
        xi = (location - self._nodes_x[e]) / self._elem_len[e]
        N = shape_function_loads(xi, self._elem_len[e], self._phi[e])  # (n, 4)
        # y-direction rotation alpha has dy/dz = -alpha in ROSS, so the rotational weights flip sign.
        Ny = N * np.array([1.0, -1.0, 1.0, -1.0])
        Wt = self._W.T  # (lateral DOF, 2n)
        g = np.einsum("nk,nkm->nm", N, Wt[self._edofs_x[e]])
        return g - 1j * np.einsum("nk,nkm->nm", Ny, Wt[self._edofs_y[e]])

    def _resolvent(self, w: np.ndarray) -> np.ndarray:
        """Modal resolvent diag(Z0(w)^-1) in modal coordinates, (..., modes) complex."""
        if self._quadratic:
            return 1.0 / (self._lam - (w * w)[..., None])
        return 1.0 / (1j * w[..., None] - self._lam)

    # --- public ----------------------------------------------------------------------------
    def response(self, params: np.ndarray, speeds: np.ndarray, *, check: bool = True, chunk: int = 256) -> Response:
        """Complex 1X probe response for every parameter set at its speeds.

        params: (n, 4) [magnitude kg m, location m, c_left m, c_right m], or (4,) for one set.
        speeds: (s,) rad/s shared by all parameter sets, or (n, s) one run-up per set. Speeds
            below MIN_SPEED (1e-6 rad/s) return exactly 0, the standstill limit (see MIN_SPEED).
        check: validate ranges (shapes, complex input and `chunk` are always checked).
        chunk: parameter sets per vectorised block (memory ~ chunk x s x modes), a positive int.
        Returns a :class:`Response` with complex_m (n, s, n_probes), metres.
        """
        if self.spec.bearing_kind != "journal":
            raise ValueError(
                f"model {self.spec.name!r} has linear supports and no clearances: use unbalance_transfer"
            )
        chunk = _positive_int("chunk", chunk)
        params = as_params(params)
        n = params.shape[0]
        raw_speeds = speeds
        speeds = _real_array("speeds", speeds)
        if speeds.ndim <= 1:
            speeds = np.broadcast_to(np.atleast_1d(speeds)[None, :], (n, np.atleast_1d(speeds).size))
        elif speeds.ndim > 2 or speeds.shape[0] != n:
            raise ValueError(
                f"speeds must have shape (s,) or ({n}, s) for {n} parameter sets, got shape {np.shape(raw_speeds)}"
            )
        if check:
            validate_inputs(self.spec, params, raw_speeds)
        out = np.empty((n, speeds.shape[1], self.n_probes), dtype=complex)
        # One BLAS thread: the products here are small and memory-bound; OpenBLAS threads make
        # them 3-20x slower (measured: docs/simulator.md), worst when other work shares the cores.
        with blas_single_thread():
            for a in range(0, n, chunk):
                p = params[a : a + chunk]
                out[a : a + chunk] = self._solve(p, speeds[a : a + chunk], self.load_vectors(p[:, 1]))
        return Response(out)

    def _solve(self, params: np.ndarray, w: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Core: params (n, 4), w (n, s) rad/s, g (n, 2n) -> (n, s, n_probes) complex, m."""
        n, s = w.shape
        live = w >= MIN_SPEED  # below it the standstill limit 0 (see MIN_SPEED)
        w_safe = np.where(live, w, 1.0)
        film = self._film(w_safe, params[:, None, 2:4])  # (n, s, 2, 2, 2)
        q = self._woodbury(w_safe, g[:, None, :], film)
        scale = params[:, 0][:, None] * w_safe**2 * live  # magnitude [kg m] * w^2
        return q * scale[..., None]

    def _woodbury(self, w: np.ndarray, g: np.ndarray, bearing_z: np.ndarray) -> np.ndarray:
        """Probe response to modal loads g (n, s or 1, modes) at speeds w (n, s) > 0 rad/s with bearing
        dynamic stiffness bearing_z (n, s, 2 bearings, 2, 2) complex N/m -> (n, s, n_probes) complex."""
        n, s = w.shape
        E = self._resolvent(w)  # (n, s, modes)
        P = self.n_probes
        h = (E * g) @ self._V_out.T  # (n, s, P + 4): Z0^-1 f at probes, bearings
        AH = (E @ self._T).reshape(n, s, 4 + P, 4)
        A, HB = AH[:, :, :4], AH[:, :, 4:]  # B^T Z0^-1 B (4, 4) and probe rows of Z0^-1 B (P, 4)
        D = np.zeros((n, s, 4, 4), dtype=complex)
        for b in range(2):
            D[:, :, 2 * b : 2 * b + 2, 2 * b : 2 * b + 2] = bearing_z[:, :, b] - self._k_ref[b] * np.eye(2)
        rhs = D @ h[..., P:, None]
        corr = np.linalg.solve(np.eye(4) + D @ A, rhs)
        return h[..., :P] - (HB @ corr)[..., 0]

    def unbalance_transfer(
        self, locations: np.ndarray, speeds: np.ndarray, supports: np.ndarray | None = None
    ) -> np.ndarray:
        """Probe response to a unit unbalance (1 kg m at phase 0) at each location, linear supports.

        locations: (L,) axial positions, m. speeds: (s,) rad/s, > 0.
        supports: (n, 2 bearings, 4) [kxx N/m, kyy N/m, cxx N s/m, cyy N s/m] per query, bearings in
        axial order; None uses the model file's values (n = 1).
        Returns (n, s, n_probes, L) complex, metres per kg m (the response is linear in the unbalance:
        an unbalance u [kg m, complex] at location l gives u times column l).
        """
        if self.spec.bearing_kind != "linear":
            raise ValueError(f"model {self.spec.name!r} has journal bearings: unbalance_transfer needs linear supports")
        speeds = np.atleast_1d(np.asarray(speeds, dtype=float))
        if speeds.ndim != 1 or not np.all(np.isfinite(speeds)) or np.any(speeds <= 0):
            raise ValueError(f"speeds must be a 1-D array of finite speeds > 0 rad/s, got {speeds}")
        if supports is None:
            supports = np.array([[[b.kxx, b.kyy, b.cxx, b.cyy] for b in self.spec.bearings]])
        supports = np.asarray(supports, dtype=float)
        if supports.ndim != 3 or supports.shape[1:] != (2, 4):
            raise ValueError(f"supports must have shape (n, 2, 4) [kxx, kyy, cxx, cyy], got {supports.shape}")
        if not np.all(np.isfinite(supports)) or np.any(supports < 0):
            raise ValueError("support stiffness and damping must be finite and >= 0")
        n, s = supports.shape[0], speeds.size
        w = np.broadcast_to(speeds, (n, s))
        z = np.zeros((n, s, 2, 2, 2), dtype=complex)
        z[..., 0, 0] = supports[:, None, :, 0] + 1j * w[..., None] * supports[:, None, :, 2]
        z[..., 1, 1] = supports[:, None, :, 1] + 1j * w[..., None] * supports[:, None, :, 3]
        g = self.load_vectors(np.asarray(locations, dtype=float).ravel())  # (L, modes)
        with blas_single_thread():
            cols = [self._woodbury(w, gl[None, None, :], z) * (w * w)[..., None] for gl in g]
        return np.stack(cols, axis=-1)
