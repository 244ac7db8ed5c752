"""The primary's discrepancy linear in the unbalance: E_s learned from the trial runs (estimators.py)."""

from __future__ import annotations

import numpy as np
from rig_fixtures import synthetic_rig, write_csv

from offline_tools.rig.dataset import SPEEDS, load_rig_data
from offline_tools.rig.estimators import linear_discrepancy_influence
from offline_tools.rig.icm import fit_icm


def _wrong_physics(A: dict, rng: np.random.Generator, rel: float) -> np.ndarray:
    """H (speeds, 4, 2): the true A with a relative complex error of size ~rel per entry (a physics model's)."""
    return np.stack([A[s] * (1 + rel * (rng.normal(size=(4, 2)) + 1j * rng.normal(size=(4, 2)))) for s in SPEEDS])


def test_without_mounting_offsets_the_trial_runs_set_the_matrices(tmp_path):
    """tau ~ 0: nothing but E can explain the trial runs' misfit, so A = H + E is the ICM's measured matrix."""
    rng = np.random.default_rng(3)
    rig = synthetic_rig(rng, offset_gmm=0.0, noise_um=0.002)
    rec = load_rig_data(write_csv(tmp_path / "f.csv", rig, rng))
    H = _wrong_physics(rig[0], rng, 0.2)
    models = linear_discrepancy_influence(H, rec, 1e-3, 2.0, rng, 50)
    icm = fit_icm(rec)
    for s in SPEEDS:
        A = np.mean([m.A[s] for m in models], axis=0)
        assert np.linalg.norm(A - icm.A[s]) < 2e-3 * np.linalg.norm(icm.A[s])
        # the physics model's own error is 10x that: the trial runs corrected it
        assert np.linalg.norm(H[SPEEDS.index(s)] - icm.A[s]) > 0.05 * np.linalg.norm(icm.A[s])
    assert all(m.sigma_d_um == 0.0 and m.prior.tau_gmm == 1e-3 for m in models)


def test_the_discrepancy_posterior_covers_the_truth_when_the_model_is_right(tmp_path):
    """E_s and the trial runs' mounting offsets drawn from the model's own priors: the posterior draws of E
    cover the true E at the nominal rate (pooled z-scores of every real coordinate). E is small against H
    (~9 %), where stage 2's delta through H (not H + E) is accurate: the fixture's data pass delta through the
    true A; with E at ~35 % of H (sigma_d 1.2 um) the coverage measured 0.90."""
    rng = np.random.default_rng(11)
    tau, sigma_d, noise = 8.0, 0.3, 0.03  # g mm, um, um (per real part: noise; E|e|^2 = 2 noise^2)
    z = []
    for k in range(40):
        A, V0, conds, _, _ = synthetic_rig(rng)
        H = np.stack([A[s] for s in SPEEDS])
        E = sigma_d / 48 * (rng.normal(size=H.shape) + 1j * rng.normal(size=H.shape)) / np.sqrt(2)
        true = {s: H[i] + E[i] for i, s in enumerate(SPEEDS)}
        # write_csv's offset: offset * (N + iN) per disk, E|delta|^2 = 2 offset^2 = tau^2
        rec = load_rig_data(write_csv(tmp_path / f"f{k}.csv", (true, V0, conds, tau / np.sqrt(2), noise), rng))
        models = linear_discrepancy_influence(H, rec, tau, sigma_d, rng, 400)
        draws = np.stack([np.stack([m.A[s] for s in SPEEDS]) for m in models]) - H  # (400, S, 4, 2)
        for part in (np.real, np.imag):
            d = part(draws)
            z.append(((part(E) - d.mean(axis=0)) / d.std(axis=0)).ravel())
    z = np.concatenate(z)
    assert 0.92 <= np.mean(np.abs(z) < 1.96) <= 0.98, np.mean(np.abs(z) < 1.96)
