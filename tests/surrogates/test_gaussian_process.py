"""Exact GP baseline: memory guard, fit/predict against GPyTorch's own posterior, save/load."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from surrogate_fixtures import synthetic

from offline_tools.surrogates.gaussian_process import GPSettings, load_gp, save_gp, train_gp
from offline_tools.surrogates.gp_memory import (
    InsufficientMemoryError,
    available_memory_bytes,
    check_gp_memory,
    gp_memory_bytes,
)

TINY = GPSettings(jitter=0.1, max_iter=30, lr=0.1)


pytestmark = pytest.mark.usefixtures("torch_one_thread")


@pytest.fixture(scope="module")
def fitted():
    ds = synthetic(n_queries=12, speeds=15)
    gp, meta = train_gp(ds, TINY)
    return ds, gp, meta


def test_memory_guard_trips_with_a_fake_limit_before_training():
    ds = synthetic(n_queries=12, speeds=15)
    with pytest.raises(InsufficientMemoryError, match=r"needs about .* GiB .* only 0\.0 GiB is available"):
        train_gp(ds, replace(TINY, memory_limit_bytes=1000))


def test_memory_guard_refuses_the_seed_50k_case_on_24_gib():
    with pytest.raises(InsufficientMemoryError) as err:
        check_gp_memory(50_000, 50_000, limit_bytes=24 * 2**30)
    msg = str(err.value)
    assert "50000 points" in msg and "24.0 GiB" in msg
    assert gp_memory_bytes(50_000, 50_000) > 24 * 2**30 > gp_memory_bytes(1_000, 10_000)
    rec = check_gp_memory(100, 100, limit_bytes=2**30)
    assert rec["needed_gib"] < rec["available_gib"] == 1.0


def test_available_memory_reads_meminfo(tmp_path):
    f = tmp_path / "meminfo"
    f.write_text("MemTotal:       1000 kB\nMemAvailable:    2048 kB\n")
    assert available_memory_bytes(f) == 2048 * 1024
    assert available_memory_bytes() > 0


def test_gp_fits_and_matches_gpytorch_posterior(fitted):
    import gpytorch

    ds, gp, meta = fitted
    assert meta["fits"][0]["iterations"] <= 30 and gp.hypers[0]["noise"].item() == pytest.approx(0.1)
    Xq = ds.X[:25]
    mean, var = gp.predict(Xq)
    assert mean.shape == var.shape == (25, 2) and np.all(var >= 0)
    # the same hyperparameters in a GPyTorch ExactGP give the same posterior of f
    from offline_tools.surrogates.gaussian_process import _exact_gp_class

    h = gp.hypers[0]
    lik = gpytorch.likelihoods.GaussianLikelihood().double()
    lik.noise = h["noise"]
    m = _exact_gp_class()(gp.X_n, gp.Y_n[:, 0].contiguous(), lik).double()
    m.covar_module.base_kernel.lengthscale = h["lengthscale"]
    m.covar_module.outputscale = h["outputscale"]
    m.eval()
    with torch.no_grad(), gpytorch.settings.max_cholesky_size(10**9), gpytorch.settings.fast_pred_var(False):
        f = m(torch.as_tensor(gp.norm.x(Xq)))
    ref_mean = f.mean.numpy() * gp.norm.y_std[0] + gp.norm.y_mean[0]
    ref_var = f.variance.numpy() * gp.norm.y_std[0] ** 2
    np.testing.assert_allclose(mean[:, 0], ref_mean, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(var[:, 0], ref_var, rtol=1e-4, atol=1e-8)


def test_gp_save_load_round_trip(fitted, tmp_path):
    ds, gp, _ = fitted
    save_gp(gp, tmp_path / "gp")
    back = load_gp(tmp_path / "gp")
    for a, b in zip(gp.predict(ds.X[:10]), back.predict(ds.X[:10]), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12)


def test_fit_subset_is_whole_runups():
    ds = synthetic(n_queries=12, speeds=15)
    _, meta = train_gp(ds, replace(TINY, fit_points=50, max_iter=3, fit_subset="runups"))
    assert meta["n_fit_rows"] % 15 == 0 and meta["n_fit_rows"] <= 50 and meta["n_condition_rows"] == len(ds)


def test_closed_form_mll_gradient_equals_gpytorch_autograd():
    """`_ExactNegMLL` (value and dL/dtheta via (K^-1 - a a^T)/2n) against GPyTorch's exact MLL."""
    import gpytorch

    from offline_tools.surrogates.gaussian_process import _exact_gp_class, _ExactNegMLL

    g = torch.Generator().manual_seed(0)
    x = torch.randn(120, 5, generator=g, dtype=torch.float64)
    y = torch.sin(x.sum(1)) + 0.1 * torch.randn(120, generator=g, dtype=torch.float64)
    lik = gpytorch.likelihoods.GaussianLikelihood().double()
    lik.noise = 0.1
    m = _exact_gp_class()(x, y, lik).double()
    m.covar_module.base_kernel.lengthscale = torch.tensor([0.7, 1.1, 1.5, 0.9, 2.0], dtype=torch.float64)
    m.covar_module.outputscale = 1.3
    m.train()
    params = [m.covar_module.raw_outputscale, m.covar_module.base_kernel.raw_lengthscale]
    with gpytorch.settings.max_cholesky_size(10**9):
        ref = -gpytorch.mlls.ExactMarginalLogLikelihood(lik, m)(m(x), y)
    ref_grad = torch.autograd.grad(ref, params)
    ours = _ExactNegMLL.apply(m.covar_module(x).to_dense(), y, float(lik.noise))
    grad = torch.autograd.grad(ours, params)
    assert ours.item() == pytest.approx(ref.item(), rel=1e-7)
    for a, b in zip(grad, ref_grad, strict=True):
        np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-6, atol=1e-9)


def test_non_positive_definite_kernel_is_a_clear_error():
    from offline_tools.surrogates.gaussian_process import _ExactNegMLL

    K = -torch.eye(4, dtype=torch.float64)
    with pytest.raises(ValueError, match="not positive definite .*jitter 0.1"):
        _ExactNegMLL.apply(K, torch.ones(4, dtype=torch.float64), 0.1)


def test_fit_subset_random_rows_spread_over_runups():
    ds = synthetic(n_queries=12, speeds=15)
    _, meta = train_gp(ds, replace(TINY, fit_points=50, max_iter=3))  # default: random rows
    assert meta["n_fit_rows"] == 50 and meta["settings"]["fit_subset"] == "rows"
    from offline_tools.surrogates.gaussian_process import _fit_rows

    rows = _fit_rows(ds, 50, TINY)
    assert len(np.unique(ds.query[rows])) > 50 // 15 + 1  # more parameter sets than whole run-ups give
    with pytest.raises(ValueError, match="fit_subset must be one of rows, runups"):
        GPSettings(fit_subset="queries")
