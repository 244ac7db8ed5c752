"""The exact mixture posterior: real form, recovery, honest P(loaded), calibrated 95 % regions."""

from __future__ import annotations

import numpy as np
import pytest
from rig_fixtures import assert_honest

from offline_tools.rig.posterior import PriorSettings, condition_posterior, to_real_design


def _rig(rng):
    return rng.normal(size=(4, 2)) * 0.2 + 1j * rng.normal(size=(4, 2)) * 0.2  # um per g mm


def _records(rng, A, u, sigma_e, tau, repeats=6):
    delta = tau / np.sqrt(2) * (rng.normal(size=2) + 1j * rng.normal(size=2))
    e = sigma_e / np.sqrt(2) * (rng.normal(size=(repeats, 4)) + 1j * rng.normal(size=(repeats, 4)))
    return (A @ (u + delta))[None, :] + e, np.repeat(A[None], repeats, axis=0), np.zeros((repeats, 4), complex)


def test_real_design_is_the_complex_product():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 2)) + 1j * rng.normal(size=(3, 2))
    u = rng.normal(size=2) + 1j * rng.normal(size=2)
    y = to_real_design(A) @ np.column_stack([u.real, u.imag]).ravel()
    np.testing.assert_allclose(y[0::2] + 1j * y[1::2], A @ u, rtol=1e-12)


def test_recovers_a_single_loaded_disk_and_calls_it():
    rng = np.random.default_rng(1)
    A = _rig(rng)
    u = np.array([30 * np.exp(1j * 0.7), 0])
    y, design, offset = _records(rng, A, u, 0.05, 0.0)
    post = condition_posterior(y, design, offset, PriorSettings(sigma_e_um=0.05, tau_gmm=0.5), rng)
    assert abs(post.mean[0] - u[0]) < 1.0 and abs(post.mean[1]) < 1.0
    assert post.p_loaded[0] > 0.99 and post.p_loaded[1] < 0.01
    assert post.covers(u).all()
    lo, hi = post.magnitude_interval()[0]
    assert lo < 30 < hi


def test_95_percent_regions_cover_95_percent_when_the_model_is_right():
    """Data simulated from the prior and the likelihood: the regions must be calibrated."""
    rng = np.random.default_rng(2)
    prior = PriorSettings(sigma_e_um=0.05, tau_gmm=8.0, s0_gmm=3.0, s1_gmm=30.0, p_loaded=0.5)
    hits, p_called, truth_loaded = [], [], []
    for _ in range(150):
        A = _rig(rng)
        loaded = rng.random(2) < prior.p_loaded
        scale = np.where(loaded, prior.s1_gmm, prior.s0_gmm) / np.sqrt(2)
        u = scale * (rng.normal(size=2) + 1j * rng.normal(size=2))
        post = condition_posterior(*_records(rng, A, u, prior.sigma_e_um, prior.tau_gmm), prior, rng, n_draws=2000)
        hits.append(post.covers(u))
        p_called.append(post.p_loaded)
        truth_loaded.append(np.abs(u) >= 6)
    assert_honest(hits, p_called, truth_loaded)


def test_bad_inputs_are_refused():
    rng = np.random.default_rng(3)
    with pytest.raises(ValueError, match="p_loaded"):
        PriorSettings(sigma_e_um=0.05, tau_gmm=1.0, p_loaded=1.0)
    with pytest.raises(ValueError, match="sigma_e_um"):
        PriorSettings(sigma_e_um=0.0, tau_gmm=1.0)
    with pytest.raises(ValueError, match="need y"):
        condition_posterior(np.zeros((3, 4)), np.zeros((3, 4, 3)), np.zeros((3, 4)), PriorSettings(0.05, 1.0), rng)


def test_pooled_posteriors_are_an_equal_weight_mixture():
    rng = np.random.default_rng(4)
    A = _rig(rng)
    y, design, offset = _records(rng, A, np.array([20.0, 0.0]), 0.05, 2.0)
    parts = [condition_posterior(y, design, offset, PriorSettings(0.05, tau), rng, n_draws=500) for tau in (1.0, 4.0)]
    pooled = type(parts[0]).pool(parts)
    assert pooled.weights.sum() == pytest.approx(1.0) and pooled.draws.shape == (1000, 2)
    np.testing.assert_allclose(pooled.mean, 0.5 * (parts[0].mean + parts[1].mean), rtol=1e-12)
