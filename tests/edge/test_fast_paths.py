"""The per-frame fast paths equal their plain forms: synchronous 1X, the one-value BVS correction, mixture quantiles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edge_runtime.spectrum import synchronous_1x
from edge_runtime.variance_scaling import BinwiseVarianceScaler


def _synchronous_reference(acc: np.ndarray, fs: float, edges: np.ndarray) -> tuple[np.ndarray, float]:
    """spectrum.synchronous_1x's equation sample by sample: each sample's revolution by its own search."""
    t0, t1, revs = float(edges[0]), float(edges[-1]), edges.size - 1
    i0, i1 = int(math.ceil(t0 * fs)), min(int(math.floor(t1 * fs)), acc.shape[0] - 1)
    x = np.zeros(acc.shape[1], dtype=complex)
    for i in range(i0, i1 + 1):
        t = i / fs
        k = min(max(int(np.searchsorted(edges, t, side="right")) - 1, 0), revs - 1)
        period = edges[k + 1] - edges[k]
        theta = 2.0 * math.pi * (t - edges[k]) / period
        dtheta = 2.0 * math.pi / (fs * period)
        if i == i0:
            dtheta *= (t - t0) * fs + 0.5
        if i == i1:
            dtheta *= (t1 - t) * fs + 0.5
        x += acc[i] * np.exp(-1j * theta) * dtheta
    return x / (math.pi * revs), 2.0 * math.pi * revs / (t1 - t0)


@pytest.mark.parametrize("layout", ["random", "on_samples", "two_in_one_sample", "one_revolution"])
def test_synchronous_1x_equals_the_per_sample_sum(layout):
    rng = np.random.default_rng(["random", "on_samples", "two_in_one_sample", "one_revolution"].index(layout))
    for _ in range(40):
        n, fs = int(rng.integers(40, 400)), float(rng.uniform(200.0, 5000.0))
        T = n / fs
        count = 2 if layout == "one_revolution" else int(rng.integers(3, 30))
        edges = np.sort(rng.uniform(0.0, T, count))
        if layout == "on_samples":
            edges = np.round(edges * fs) / fs
        if layout == "two_in_one_sample":
            edges[1] = edges[0] + 0.3 / fs
        edges = np.unique(edges[edges < T])
        if edges.size < 2 or math.floor(edges[-1] * fs) - math.ceil(edges[0] * fs) < 4:
            continue
        acc = rng.normal(size=(n, 2))
        x, speed = synchronous_1x(acc, fs, edges)
        x_ref, speed_ref = _synchronous_reference(acc, fs, edges)
        # float32 cos/sin in synchronous_1x: rounding < 5e-7 rad per sample
        np.testing.assert_allclose(x, x_ref, rtol=0, atol=2e-6 * np.abs(x_ref).max())
        assert speed == pytest.approx(speed_ref, rel=1e-14)


def test_synchronous_1x_when_the_first_sample_is_a_rounding_before_the_first_edge():
    # ceil(t0 fs) / fs < t0 for this t0 (float rounding): that sample belongs to the first revolution
    fs, t0 = 1000.0, float(np.nextafter(0.043, 1.0))
    assert math.ceil(t0 * fs) / fs < t0
    edges = np.array([t0, 0.1, 0.17])
    acc = np.random.default_rng(1).normal(size=(200, 2))
    x, _ = synchronous_1x(acc, fs, edges)
    x_ref, _ = _synchronous_reference(acc, fs, edges)
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=2e-6 * np.abs(x_ref).max())


def test_bvs_transform_one_equals_transform():
    bvs = BinwiseVarianceScaler(n_bins=4, output="q", bin_max_var=np.array([1e-3, 2e-3, 2e-3, 5e-2]),
                                factors=np.array([0.5, 1.3, 1.7, 2.1]))
    rng = np.random.default_rng(0)
    values = np.concatenate([[0.0, 1e-3, 2e-3, 5e-2, np.nextafter(1e-3, 1), 7.0], rng.uniform(0, 0.08, 200)])
    for v in values:
        assert bvs.transform_one(float(v)) == bvs.transform(np.array([v]))[0]
    for bad in (math.nan, math.inf, -1e-9):
        with pytest.raises(ValueError, match="finite and >= 0"):
            bvs.transform_one(bad)
    with pytest.raises(RuntimeError, match="not fitted"):
        BinwiseVarianceScaler().transform_one(1.0)


def test_erf_is_exactly_one_beyond_the_saturation_point():
    from edge_runtime.estimate import ERF_SATURATES

    z = np.concatenate((np.linspace(ERF_SATURATES, 40.0, 20001), np.geomspace(40.0, 1e300, 200), [np.inf]))
    assert all(math.erf(v) == 1.0 and math.erf(-v) == -1.0 for v in z.tolist())


def _quantile_alone(q, w, mu, sd, low, high):
    """One mixture quantile by its own bisection, each cdf with math.erf on every component (the plain form)."""
    scale = np.sqrt(2.0) * np.maximum(sd, 1e-300)

    def cdf(t):
        return float(w @ (0.5 * (1.0 + np.array([math.erf(v) for v in ((t - mu) / scale).tolist()]))))

    if cdf(low) >= q:
        return low
    if cdf(high) <= q:
        return high
    lo, hi = low, high
    while hi - lo > 1e-9 * (high - low):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cdf(mid) < q else (lo, mid)
    return 0.5 * (lo + hi)


def test_mixture_summary_quantiles_equal_each_bisected_alone():
    """The 2n quantiles bisected side by side, erf skipped where it saturates: bit for bit each one's own bisection."""
    from edge_runtime.acquire import Mixture
    from edge_runtime.estimate import mixture_summary

    rng = np.random.default_rng(11)
    low, high = np.array([0.0, 0.1]), np.array([1e-3, 1.3])
    for _ in range(60):
        k = int(rng.integers(1, 60))
        w = rng.dirichlet(np.full(k, 0.3))
        means = low + rng.uniform(-0.05, 1.05, (k, 2)) * (high - low)
        L = rng.normal(size=(k, 2, 2)) * (rng.uniform(1e-4, 0.2, (k, 1, 1)) * (high - low)[None, :, None])
        covs = L @ L.transpose(0, 2, 1)
        mix = Mixture(w, means, covs, np.ones(k, dtype=bool), 0.1)
        out = mixture_summary(["a", "b"], ["u", "u"], mix, means.mean(axis=0), np.eye(2), low, high)
        for i, name in enumerate(["a", "b"]):
            sd = np.sqrt(np.clip(covs[:, i, i], 0.0, None))
            assert out[name]["lo95"] == _quantile_alone(0.025, w, means[:, i], sd, low[i], high[i])
            assert out[name]["hi95"] == _quantile_alone(0.975, w, means[:, i], sd, low[i], high[i])


def _spd2(rng: np.random.Generator) -> np.ndarray:
    """A 2x2 symmetric positive definite matrix, condition number up to ~1e8, scale 1e-6..1e6."""
    V = np.linalg.qr(rng.normal(size=(2, 2)))[0]
    w = 10.0 ** rng.uniform(-6, 6) * np.array([1.0, 10.0 ** -rng.uniform(0, 8)])
    S = (V * w) @ V.T
    return 0.5 * (S + S.T)


def test_two_by_two_spd_solve_equals_numpy():
    from edge_runtime.ekf import _spd_solve

    rng = np.random.default_rng(21)
    for _ in range(2000):
        S = _spd2(rng)
        B = rng.normal(size=(2, 5)) * 10.0 ** rng.uniform(-3, 3)
        x, logdet = _spd_solve(S, B)
        ref = np.linalg.solve(S, B)
        cond = np.linalg.cond(S)
        np.testing.assert_allclose(x, ref, rtol=0, atol=1e-15 * cond * np.abs(ref).max())
        # against the factor numpy's Cholesky gives (what the update used before): both lose cond * eps
        ref_logdet = 2.0 * float(np.log(np.linalg.cholesky(S).diagonal()).sum())
        assert logdet == pytest.approx(ref_logdet, rel=1e-14, abs=1e-15 * cond)
    for bad in (np.array([[1.0, 2.0], [2.0, 1.0]]), np.array([[0.0, 0.0], [0.0, 1.0]]), np.full((2, 2), np.nan)):
        with pytest.raises(np.linalg.LinAlgError):
            _spd_solve(bad, np.ones((2, 1)))


def test_two_by_two_nearest_psd_equals_the_eigendecomposition():
    from edge_runtime.ekf import _nearest_psd

    rng = np.random.default_rng(22)
    # the window means of the growth scenario: one eigenvalue 6e-12 beside -3.6e-5 (mid + rad alone lost 1e-9 of it)
    cases = [np.array([[2.28590098e-12, 1.12719827e-08], [1.12719827e-08, -3.58822838e-05]]),
             np.zeros((2, 2)), np.diag([1.0, -1.0]), np.diag([-1.0, 1.0]), np.diag([2.0, 2.0]), -np.eye(2)]
    for _ in range(3000):
        V = np.linalg.qr(rng.normal(size=(2, 2)))[0]
        w = rng.choice([-1.0, 1.0], 2) * 10.0 ** rng.uniform(-14, -4, 2)
        M = (V * w) @ V.T
        cases.append(M + rng.normal(size=(2, 2)) * 1e-18 * np.abs(M).max())  # not quite symmetric, as a sum is
    for M in cases:
        w, V = np.linalg.eigh(0.5 * (M + M.T))
        ref = (V * np.maximum(w, 0.0)) @ V.T
        np.testing.assert_allclose(_nearest_psd(M), ref, rtol=0, atol=1e-14 * max(np.abs(w).max(), 1e-300))
    with pytest.raises(np.linalg.LinAlgError):
        _nearest_psd(np.full((2, 2), np.nan))


def test_grid_cells_2x2_solve_equals_numpy():
    from edge_runtime.acquire import _solve_2x2

    rng = np.random.default_rng(23)
    M = np.stack([_spd2(rng) for _ in range(3000)])
    b = rng.normal(size=(3000, 2)) * 10.0 ** rng.uniform(-3, 3, (3000, 1))
    off, half_logdet, cov = _solve_2x2(M, b, True)
    cond = np.linalg.cond(M)
    ref = np.linalg.solve(M, b[..., None])[..., 0]
    scale = np.abs(ref).max(axis=1)
    assert np.all(np.abs(off - ref).max(axis=1) <= 1e-15 * cond * scale)
    ref_cov = np.linalg.solve(M, np.broadcast_to(np.eye(2), M.shape))
    assert np.all(np.abs(cov - ref_cov).max(axis=(1, 2)) <= 1e-15 * cond * np.abs(ref_cov).max(axis=(1, 2)))
    ref_half = np.log(np.diagonal(np.linalg.cholesky(M), axis1=1, axis2=2)).sum(axis=1)
    assert np.all(np.abs(half_logdet - ref_half) <= 1e-14 * np.abs(ref_half) + 1e-15 * cond)
    assert _solve_2x2(M, b, False)[2] is None
    bad = M.copy()
    bad[7] = [[1.0, 2.0], [2.0, 1.0]]
    with pytest.raises(np.linalg.LinAlgError):
        _solve_2x2(bad, b, False)


def test_grid_gradients_equal_np_gradient():
    from edge_runtime.acquire import _gradients

    rng = np.random.default_rng(24)
    for shape in [(3, 32, 32, 2), (1, 5, 5, 5, 5, 8), (2, 3, 3, 1)]:
        f = rng.normal(size=shape)
        f[0, 1] = np.nan  # the grid's points not evaluated are NaN
        spacing = rng.uniform(0.01, 2.0, len(shape) - 2)
        ref = np.gradient(f, *spacing, axis=tuple(range(1, len(shape) - 1)))
        for g, r in zip(_gradients(f, spacing), ref if isinstance(ref, list | tuple) else [ref], strict=True):
            np.testing.assert_array_equal(g, r)


def test_two_state_adapt_q_equals_the_eigendecomposition_floored():
    from edge_runtime.ekf import FilterConfig, adapt_q, initial_state

    rng = np.random.default_rng(25)
    floor = np.array([1e-12, 4e-6])
    cfg = FilterConfig(np.zeros(2), np.ones(2), floor, np.zeros((2, 1)), 1.0, window=4)
    state = initial_state(np.zeros(2), np.eye(2), 1, floor)
    terms = []
    for _ in range(300):
        A = rng.normal(size=(2, 2)) * 10.0 ** rng.uniform(-7, -2)
        q = A @ A.T - rng.uniform(0, 2) * np.diag(np.diag(A @ A.T))
        state = adapt_q(state, q, cfg)
        terms.append(q)
        mean = sum(terms[-4:]) / 4
        w, V = np.linalg.eigh(0.5 * (mean + mean.T))
        Q = (V * np.maximum(w, 0.0)) @ V.T
        np.fill_diagonal(Q, np.maximum(np.diag(Q), floor))
        np.testing.assert_allclose(state.Q, Q, rtol=0, atol=1e-14 * max(np.abs(w).max(), floor.max()))
