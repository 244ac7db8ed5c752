"""The cv variant's candidate models on synthetic rigs drawn from them: scale-mixture prior, discrepancy forms
(slope, heavy tails, drift in time), the median rule, empirical-Bayes weights and the inner-CV selection."""

from __future__ import annotations

import numpy as np
import pytest
from rig_fixtures import assert_honest

from offline_tools.rig.dataset import SPEEDS, RigRecords
from offline_tools.rig.drift import fit_drift
from offline_tools.rig.estimators import affine_influence, diagnose_conditions, tail_classes
from offline_tools.rig.model_selection import Candidate, eb_weights, posterior_scores, select_candidate
from offline_tools.rig.posterior import Posterior, PriorSettings, condition_posterior

SCALES = (3.0, 12.0, 48.0)


def _cn(rng, scale, size):
    """Circular complex normal draws, E|z|^2 = scale^2."""
    return scale / np.sqrt(2) * (rng.normal(size=size) + 1j * rng.normal(size=size))


def _rig(rng):
    return {s: _cn(rng, 0.3, (4, 2)) for s in SPEEDS}  # um per g mm


def _records(rng, A, m, units, deltas, sigma_e=0.05, hours=None) -> RigRecords:
    """RigRecords of conditions C000.. with unbalance units (C, 2) and offsets deltas (C, 2) g mm, 3 repeats
    per speed; acquisition times hours (C,) h (None: file order)."""
    cond, speed, u_rows, x1, t = [], [], [], [], []
    for c, (u, d) in enumerate(zip(units, deltas, strict=True)):
        for s in SPEEDS:
            for _ in range(3):
                cond.append(f"C{c:03d}")
                speed.append(s)
                u_rows.append(u)
                x1.append(m[s] + A[s] @ (u + d) + _cn(rng, sigma_e, 4))
                t.append(np.nan if hours is None else hours[c] * 3600.0)
    n = len(cond)
    x1 = np.array(x1)
    return RigRecords(np.array(cond), np.full(n, "A_severity"), np.full(n, "D1"), np.array(speed),
                      np.where(np.array(speed) == "N1", 1005.0, 1206.0), np.ones(n, bool), np.array(u_rows), x1,
                      x1 - x1.mean(axis=0), "synthetic", np.array(t))


def _draw_units(rng, n, weights=(0.4, 0.3, 0.3)):
    k = rng.choice(len(SCALES), size=(n, 2), p=weights)
    return np.array(SCALES)[k] / np.sqrt(2) * (rng.normal(size=(n, 2)) + 1j * rng.normal(size=(n, 2))), k


def test_scale_mixture_slope_and_tails_posterior_covers_at_the_nominal_rate():
    """Data drawn from the K-component prior and the heavy-tailed, unbalance-dependent discrepancy."""
    rng = np.random.default_rng(11)
    prior = PriorSettings(sigma_e_um=0.05, tau_gmm=3.0, scales_gmm=SCALES, weights=(0.4, 0.3, 0.3), tau_slope=0.1,
                          p_out=0.1, tau_out_gmm=20.0)
    hits, p_called, truth = [], [], []
    for _ in range(150):
        A = _cn(rng, 0.3, (4, 2))
        u, k = _draw_units(rng, 1)
        out = rng.random() < prior.p_out
        tau_class = prior.tau_out_gmm if out else prior.tau_gmm
        tau = np.sqrt(tau_class**2 + prior.tau_slope**2 * np.array(SCALES)[k[0]] ** 2)
        y = (A @ (u[0] + _cn(rng, 1.0, 2) * tau))[None, :] + _cn(rng, prior.sigma_e_um, (6, 4))
        post = condition_posterior(y, np.repeat(A[None], 6, axis=0), np.zeros((6, 4), complex), prior, rng, 2000)
        hits.append(post.covers(u[0]))
        p_called.append(post.p_loaded)
        truth.append(np.abs(u[0]) >= 6)
    assert_honest(hits, p_called, truth)


def test_median_rule_takes_the_median_magnitude_at_the_means_angle():
    rng = np.random.default_rng(12)
    # a ring of radius 30 around angle 0.5 rad with a wide phase spread: its mean is well inside the ring
    draws = 30 * np.exp(1j * (0.5 + rng.normal(size=(4000, 2)) * 1.0))
    m = np.array([[draws[:, 0].real.mean(), draws[:, 0].imag.mean(), draws[:, 1].real.mean(), draws[:, 1].imag.mean()]])
    post = Posterior(np.array([1.0]), m, np.eye(4)[None], draws, "median")
    assert np.all(np.abs(post.mean) < 22)
    np.testing.assert_allclose(np.abs(post.estimate), 30, rtol=1e-9)
    np.testing.assert_allclose(np.angle(post.estimate), np.angle(post.mean), rtol=1e-12)
    assert np.array_equal(Posterior(post.weights, m, post.covs, draws).estimate, post.mean)
    with pytest.raises(ValueError, match="point"):
        PriorSettings(sigma_e_um=0.05, tau_gmm=1.0, point="mode")
    with pytest.raises(ValueError, match="weights"):
        PriorSettings(sigma_e_um=0.05, tau_gmm=1.0, scales_gmm=(3.0, 30.0), weights=(0.5, 0.6))


def test_eb_weights_recover_a_known_scale_mixture():
    rng = np.random.default_rng(13)
    u, _ = _draw_units(rng, 3000, weights=(0.5, 0.2, 0.3))
    np.testing.assert_allclose(eb_weights(u, SCALES), (0.5, 0.2, 0.3), atol=0.04)


def test_affine_influence_recovers_the_slope_and_the_tails_of_the_discrepancy():
    rng = np.random.default_rng(14)
    A, m = _rig(rng), {s: _cn(rng, 1.0, 4) for s in SPEEDS}
    n = 300
    u, _ = _draw_units(rng, n)
    # slope: sd^2 = 2^2 + (0.2 |U|)^2 per disk
    deltas = _cn(rng, 1.0, (n, 2)) * np.sqrt(4.0 + 0.04 * np.abs(u) ** 2)
    model = affine_influence(_records(rng, A, m, u, deltas), [f"C{c:03d}" for c in range(n)], "slope")
    assert model.prior.tau_slope == pytest.approx(0.2, rel=0.25) and model.prior.tau_gmm == pytest.approx(2.0, rel=0.4)
    for s in SPEEDS:
        assert np.abs(model.A[s] - A[s]).max() < 0.05 * np.abs(A[s]).max()
    # tails: 10 % of the conditions with sd 25 g mm, the rest 3 g mm
    out = rng.random(n) < 0.1
    deltas = _cn(rng, 1.0, (n, 2)) * np.where(out, 25.0, 3.0)[:, None]
    model = affine_influence(_records(rng, A, m, u, deltas), [f"C{c:03d}" for c in range(n)], "tails")
    assert model.prior.p_out == pytest.approx(0.1, abs=0.05)
    assert model.prior.tau_gmm == pytest.approx(3.0, rel=0.2) and model.prior.tau_out_gmm == pytest.approx(25, rel=0.25)
    with pytest.raises(ValueError, match="discrepancy"):
        affine_influence(_records(rng, A, m, u[:3], deltas[:3]), ["C000", "C001", "C002"], "wobble")
    with pytest.raises(ValueError, match="tail_classes"):
        tail_classes(np.ones((1, 2)), np.ones((1, 2)))


def _ou(rng, hours, sigma_f, ell):
    """An Ornstein-Uhlenbeck path (2 disks, complex) at sorted times [h]."""
    f = np.empty((hours.size, 2), complex)
    f[0] = _cn(rng, sigma_f, 2)
    for i in range(1, hours.size):
        a = np.exp(-(hours[i] - hours[i - 1]) / ell)
        f[i] = a * f[i - 1] + np.sqrt(1 - a**2) * _cn(rng, sigma_f, 2)
    return f


def test_drift_model_learns_the_offsets_time_course_and_beats_the_constant_discrepancy():
    rng = np.random.default_rng(15)
    hours = np.sort(rng.uniform(0, 60, 160))
    f = _ou(rng, hours, 20.0, 8.0)
    fit = fit_drift(hours, f + _cn(rng, 2.0, f.shape), np.array([0.01, 0.01]))
    assert fit.sigma_f == pytest.approx(20.0, rel=0.4) and fit.ell == pytest.approx(8.0, rel=0.6)
    assert fit.tau_w == pytest.approx(2.0, rel=0.5)
    with pytest.raises(ValueError, match="fit_drift"):
        fit_drift(hours[:2], f[:2], np.zeros(2))

    A, m = _rig(rng), {s: _cn(rng, 1.0, 4) for s in SPEEDS}
    u, _ = _draw_units(rng, hours.size)
    rec = _records(rng, A, m, u, f + _cn(rng, 2.0, f.shape), hours=hours)
    names = [f"C{c:03d}" for c in range(hours.size)]
    test, train = names[1::4], [c for k, c in enumerate(names) if k % 4 != 1]
    scores, rms = {}, {}
    for form in ("const", "drift"):
        posts = diagnose_conditions(affine_influence(rec, train, form), rec, test, rng, 2000)
        scores[form] = posterior_scores(posts, u[1::4])
        rms[form] = np.sqrt(np.mean(np.abs(np.array([p.mean for p in posts]) - u[1::4]) ** 2))
    # the drift's prediction from the neighbours in time removes most of the offset (sd 20 g mm; white part 2)
    assert rms["drift"] < 0.6 * rms["const"], rms
    assert scores["drift"]["mae_gmm"] < 0.8 * scores["const"]["mae_gmm"]
    assert scores["drift"]["coverage_95"] >= 0.85
    # the inner cross-validation on the training conditions alone picks the drift
    cands = (Candidate("eb", "const", "mean"), Candidate("eb", "drift", "mean"))
    best, table = select_candidate(rec, train, np.random.default_rng(0), rng, candidates=cands)
    assert best.discrepancy == "drift" and set(table) == {c.name for c in cands}, table
