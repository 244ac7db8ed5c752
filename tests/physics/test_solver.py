"""The exact solver: equal to ROSS, between-node loads, standstill, damping, validation."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg as sla

from offline_tools.physics.solver import ImbalanceSolver, shape_function_loads

ross = pytest.importorskip("ross", reason="ROSS (offline extra) is needed for the cross-checks")


@pytest.mark.ross
def test_equals_ross_on_nodes(spec, solver):
    """A few random on-node cases against ROSS run_unbalance_response (the benchmark runs 20+)."""
    from offline_tools.physics import ross_model
    from offline_tools.physics.benchmark import random_node_cases

    rng = np.random.default_rng(7)
    speeds = np.array([0.0, 37.0, 470.0, 2150.0, 3999.0])
    for p in random_node_cases(spec, 3, rng):
        ref = ross_model.ross_unbalance_response(spec, p[0], spec.node_at(p[1], "x"), p[2], p[3], speeds)
        ours = solver.response(p[None, :], speeds).complex_m[0]
        assert np.abs(ours - ref).max() / np.abs(ref).max() <= 1e-8
        assert np.all(ours[0] == 0)


@pytest.mark.ross
def test_second_rotor_equals_ross(rig_spec, rig_solver):
    """The same code on a different model file (four probes, none at a bearing)."""
    from offline_tools.physics import ross_model

    speeds = np.array([50.0, 200.0, 550.0])
    p = np.array([3e-6, 0.40, 3e-5, 7e-5])
    ref = ross_model.ross_unbalance_response(rig_spec, p[0], rig_spec.node_at(p[1], "x"), p[2], p[3], speeds)
    ours = rig_solver.response(p[None, :], speeds).complex_m[0]
    assert ours.shape == (3, 4)
    assert np.abs(ours - ref).max() / np.abs(ref).max() <= 1e-8


@pytest.mark.ross
def test_between_nodes_close_to_refined_ross_mesh(spec, solver):
    """Consistent loads inside an element vs ROSS with a node inserted at that point.

    Not identical (the refined mesh is a different discretisation), but within 5e-4,
    whereas snapping the imbalance to the nearest node is off by about 1 %.
    """
    from offline_tools.physics import ross_model

    x = 0.70
    speeds = np.array([480.0, 2100.0])
    ref = ross_model.ross_unbalance_response(spec, 3e-4, 0, 9e-5, 1.3e-4, speeds, split_at=x)
    ours = solver.response(np.array([[3e-4, x, 9e-5, 1.3e-4]]), speeds).complex_m[0]
    assert np.abs(ours - ref).max() / np.abs(ref).max() < 5e-4
    e, _ = spec.element_at(x)
    snapped = solver.response(np.array([[3e-4, spec.nodes_x[e], 9e-5, 1.3e-4]]), speeds).complex_m[0]
    assert np.abs(snapped - ref).max() / np.abs(ref).max() > 10 * np.abs(ours - ref).max() / np.abs(ref).max()


def test_location_is_continuous_and_nodal_on_nodes(spec, solver):
    xs = spec.nodes_x
    e, _ = spec.element_at(0.80)
    speeds = np.array([500.0, 2000.0])
    a, b = xs[e], xs[e + 1]
    locs = np.array([a, a + 1e-9, 0.5 * (a + b), b - 1e-9, b])
    P = np.column_stack([np.full(5, 3e-4), locs, np.full(5, 1e-4), np.full(5, 1e-4)])
    r = solver.response(P, speeds).complex_m
    scale = np.abs(r).max()
    assert np.abs(r[1] - r[0]).max() < 1e-6 * scale
    assert np.abs(r[3] - r[4]).max() < 1e-6 * scale
    # shape functions: partition of unity in translation and exact nodal values
    N = shape_function_loads(np.array([0.0, 0.3, 1.0]), np.full(3, 0.04), np.full(3, 0.2))
    assert np.allclose(N[:, 0] + N[:, 2], 1.0)
    assert np.allclose(N[0], [1, 0, 0, 0]) and np.allclose(N[2], [0, 0, 1, 0])


def test_speed_zero_is_exactly_zero(solver):
    r = solver.response(np.array([[1e-3, 0.636, 5e-5, 1.5e-4]]), np.array([0.0, 0.0])).complex_m
    assert np.all(r == 0)


def test_linear_in_magnitude_and_batch_equals_single(solver):
    speeds = np.linspace(10, 4000, 7)
    P = np.array([[1e-4, 0.6, 6e-5, 1.4e-4], [5e-4, 0.6, 6e-5, 1.4e-4], [2e-4, 1.0, 1e-4, 8e-5]])
    batch = solver.response(P, speeds).complex_m
    for i in range(3):
        single = solver.response(P[i : i + 1], speeds).complex_m[0]
        np.testing.assert_allclose(single, batch[i], rtol=1e-12, atol=0)
    np.testing.assert_allclose(batch[1], 5 * batch[0], rtol=1e-12)
    # per-query speeds: row i of a (n, s) speed array is row i's run-up
    own = solver.response(P, np.vstack([speeds, speeds[::-1], speeds])).complex_m
    np.testing.assert_allclose(own[1], batch[1][::-1], rtol=1e-12)


def _dense_probe_response(solver: ImbalanceSolver, p: np.ndarray, w: float) -> np.ndarray:
    """Probe phasors (n_probes,) [m] from one dense solve of Z(w) q = f, imbalance p on a node."""
    spec, lat = solver.spec, solver.lateral
    nd = 6
    idx = {k: i for i, k in enumerate([nd * n + d for n in range(len(spec.nodes_x)) for d in (0, 1, 3, 4)])}
    K = lat["K"].astype(complex)
    Cw = lat["C"] + w * lat["G"]
    k, c = solver.film_coefficients(w, p[2], p[3])
    for b in range(2):
        dofs = solver.bearing_dofs[b]
        K[np.ix_(dofs, dofs)] += k[b]
        Cw[np.ix_(dofs, dofs)] += c[b]
    Z = K - w**2 * lat["M"] + 1j * w * Cw
    node = spec.node_at(p[1], "imbalance")
    f = np.zeros(K.shape[0], dtype=complex)
    f[idx[nd * node]] = p[0] * w**2
    f[idx[nd * node + 1]] = -1j * p[0] * w**2
    q = np.linalg.solve(Z, f)
    out = []
    for pr in spec.probes:
        n = spec.node_at(pr.x, "probe")
        out.append(q[idx[nd * n]] * np.cos(pr.angle) + q[idx[nd * n + 1]] * np.sin(pr.angle))
    return np.array(out)


def test_general_damped_path_equals_direct_solve(spec):
    """With shaft damping the solver uses the 2n linearisation; compare with a dense solve."""
    from offline_tools.physics.ross_model import RotorMatrices, rotor_matrices

    m = rotor_matrices(spec)
    C = 1e-5 * m.K + 2.0 * m.M  # Rayleigh damping, N s/m
    damped = RotorMatrices(M=m.M, K=m.K, C=C, G=m.G, number_dof=m.number_dof, n_nodes=m.n_nodes, phi=m.phi)
    s = ImbalanceSolver(spec, matrices=damped)
    assert not s._quadratic
    p = np.array([4e-4, spec.disks[3].x, 7e-5, 1.2e-4])
    speeds = np.array([300.0, 2500.0])
    ours = s.response(p[None, :], speeds).complex_m[0]
    for j, w in enumerate(speeds):
        ref = _dense_probe_response(s, p, w)
        assert np.abs(ours[j] - ref).max() <= 1e-8 * np.abs(ref).max()


def _undamped_reference_poles(solver: ImbalanceSolver) -> np.ndarray:
    """Natural frequencies [rad/s] in the speed range of shaft + disks on real isotropic springs.

    The springs are the mean direct film stiffness at mid clearance and mid speed: the
    reference system of solver version 1, singular at these speeds (issue 14).
    """
    spec, lat = solver.spec, solver.lateral
    r = spec.ranges
    mid_w = 0.5 * (r["speed"].low + r["speed"].high)
    mid_c = [0.5 * (r[c].low + r[c].high) for c in ("c_left", "c_right")]
    k, _ = solver.film_coefficients(mid_w, *mid_c)
    K = lat["K"].astype(complex)
    for b in range(2):
        for d in solver.bearing_dofs[b]:
            K[d, d] += 0.5 * (k[b, 0, 0] + k[b, 1, 1])
    mu = sla.eigvals(K, lat["M"] - 1j * lat["G"])  # synchronous: Z0(w) = K' - w^2 (M - i G)
    w = np.sqrt(mu.real[mu.real > 0])
    return np.sort(w[w <= r["speed"].high])


def _own_reference_poles(solver: ImbalanceSolver) -> np.ndarray:
    """|Re| of the current reference system's poles on the speed axis [rad/s], in range."""
    lam = solver._lam
    w = np.sqrt(np.maximum(lam.real, 0.0)) if solver._quadratic else np.abs(lam.imag)  # mu = w^2 or s = i w
    return np.sort(w[(w >= 1.0) & (w <= solver.spec.ranges["speed"].high)])


@pytest.mark.parametrize("which", ["compressor", "rig"])
def test_exact_at_and_around_every_reference_pole(which, solver, rig_solver):
    """<= 1e-8 of the dense direct solve at, and within 1e-12..1e-3 relative of, every pole of
    the reference system (old undamped springs and the solver's own), where a Woodbury
    correction on an undamped reference cancels huge terms (1.2e-3 error at 2647.4 rad/s)."""
    s = solver if which == "compressor" else rig_solver
    r = s.spec.ranges
    poles = np.concatenate([_undamped_reference_poles(s), _own_reference_poles(s)])
    assert _undamped_reference_poles(s).size >= 4  # both files have reference poles in range
    offsets = np.array([0.0, 1e-12, -1e-12, 1e-9, -1e-9, 1e-6, -1e-6, 1e-3, -1e-3])
    speeds = np.clip((poles[:, None] * (1 + offsets)).ravel(), 1.0, r["speed"].high)
    speeds = np.concatenate([speeds, np.nextafter(poles, np.inf), np.nextafter(poles, 0)])
    xs = np.array(s.spec.nodes_x)
    node_x = xs[(xs >= r["location"].low) & (xs <= r["location"].high)][1]
    for cl, cr in ((r["c_left"].low, r["c_right"].high), (0.5 * (r["c_left"].low + r["c_left"].high),) * 2):
        p = np.array([0.5 * r["magnitude"].high, node_x, cl, cr])
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no division by zero on a pole
            ours = s.response(p[None, :], speeds).complex_m[0]
        for j, w in enumerate(speeds):
            ref = _dense_probe_response(s, p, w)
            err = np.abs(ours[j] - ref).max() / np.abs(ref).max()
            assert err <= 1e-8, f"{which}: rel. error {err:.2e} at {w!r} rad/s, c = {cl}, {cr}"


def test_tiny_positive_speeds_give_the_standstill_limit(solver, rig_solver):
    """Positive speeds far below 1 rad/s are exactly 0 without warnings (they gave NaN below
    ~4e-30); from MIN_SPEED = 1e-6 rad/s up the response is finite and already negligible."""
    for s in (solver, rig_solver):
        r = s.spec.ranges
        mid_x = 0.5 * (r["location"].low + r["location"].high)
        p = np.array([[r["magnitude"].high, mid_x, r["c_left"].low, r["c_right"].low]])
        tiny = np.array([5e-324, 1e-300, 4e-30, 1e-30, 1e-20, 5e-7])
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert np.all(s.response(p, tiny).complex_m == 0)
            low = s.response(p, np.array([1e-6, 2e-6])).complex_m[0]
        assert np.all(np.isfinite(low)) and np.all(np.abs(low) > 0)
        # w^2 (force) to w^2.25 (stiffening film at a bearing probe): the low-speed regime is resolved
        ratio = np.abs(low[1]) / np.abs(low[0])
        assert np.all((ratio > 3.99) & (ratio < 4.8))
        peak = np.abs(s.response(p, np.linspace(1.0, r["speed"].high, 400)).complex_m).max()
        assert np.abs(low[0]).max() < 1e-18 * peak
    from offline_tools.physics.solver import MIN_SPEED

    assert MIN_SPEED == 1e-6  # the value the docs and the checks above use


@pytest.mark.parametrize(
    "column,value,name",
    [(0, 2e-3, "magnitude"), (1, 0.3, "location"), (2, 1e-5, "c_left"), (3, np.nan, "c_right")],
)
def test_out_of_range_input_names_parameter_value_and_range(solver, column, value, name):
    p = np.array([[3e-4, 0.636, 1e-4, 1e-4]])
    p[0, column] = value
    with pytest.raises(ValueError, match=rf"{name} = .* outside the allowed range \["):
        solver.response(p, np.array([100.0]))


def test_bad_speed_and_shapes(solver):
    p = np.array([[3e-4, 0.636, 1e-4, 1e-4]])
    with pytest.raises(ValueError, match=r"speed = 5000.0 rad/s is outside the allowed range \[0.0, 4000.0\]"):
        solver.response(p, np.array([100.0, 5000.0]))
    with pytest.raises(ValueError, match="shape"):
        solver.response(np.ones((2, 3)), np.array([100.0]))


@pytest.mark.ross
def test_damped_modes_equal_ross_modal(spec, solver):
    """Our lateral modal analysis (Campbell, log decrements) against ROSS run_modal at one speed."""
    from offline_tools.physics import ross_model
    from offline_tools.physics.modal_analysis import damped_modes

    wd, ld = damped_modes(solver, 1000.0, 1e-4, 1e-4, n_modes=6)
    ref_wd, ref_ld = ross_model.ross_modal(spec, 1e-4, 1e-4, 1000.0, num_modes=16)
    # ROSS also lists axial/torsional modes; each lateral mode of ours must appear in its list
    for f, d in zip(wd, ld, strict=True):
        k = int(np.argmin(np.abs(ref_wd - f)))
        assert ref_wd[k] == pytest.approx(f, rel=1e-6)
        assert ref_ld[k] == pytest.approx(d, rel=1e-4, abs=1e-6)
