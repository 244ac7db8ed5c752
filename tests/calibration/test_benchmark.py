"""`bench dram`: the pymcmcstat reference runs our kernel in both phases."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from offline_tools.calibration.dram import DramSettings, init, sample, step
from offline_tools.calibration.pymcmcstat_reference import WindowedAdaptation, make_predict

REF_SCRIPT = Path(__file__).parents[2] / "offline_tools" / "calibration" / "pymcmcstat_reference.py"


def _gauss(d=4, seed=0):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(d, d))
    cov = 1e-3 * (A @ A.T + d * np.eye(d))
    P = np.linalg.inv(cov)
    mean = np.full(d, 0.5)
    return lambda x: -0.5 * np.einsum("ci,ij,cj->c", x - mean, P, x - mean)


class _Covariance:
    """The part of pymcmcstat's CovarianceProcedures that run_adaptation touches."""

    def __init__(self, R):
        self._R, self._covchain, self._meanchain, self._wsum = R, None, None, None

    def _update_covariance_from_adaptation(self, R, covchain, meanchain, wsum, last, iiadapt):
        self._R = R

    def _update_covariance_for_delayed_rejection_from_adaptation(self, RDR=None, invR=None):
        self._RDR, self._invR = RDR, invR


@pytest.mark.parametrize("window", [0.5, 1.0])
def test_reference_adaptation_equals_ours(window):
    """Replaying our burn-in history through the reference's adaptation, in SI coordinates
    (prior widths W), gives our proposal covariance W Sigma W at every adaptation."""
    d, c, n_iter = 4, 2, 1200
    settings = DramSettings(n_burn=n_iter, n_keep=0, adapt_window=window, eps=1e-6)
    logp = _gauss(d)
    rng = np.random.default_rng(1)
    low, width = np.array([1e-4, 0.5, 6e-5, 6e-5]), np.array([8e-4, 0.6, 8e-5, 8e-5])
    cov0 = 0.05**2 * np.eye(d)
    state = init(0.5 + 0.05 * rng.normal(size=(c, d)), logp, cov0)
    history = [state.x.copy()]
    ref = [WindowedAdaptation(window, settings.eps * width**2, settings.dr_scale) for _ in range(c)]
    cov_r = [_Covariance(np.linalg.cholesky(cov0 * np.outer(width, width)).T) for _ in range(c)]
    checked = 0
    for it in range(n_iter):
        state, _ = step(state, logp, rng, settings, True, it)
        history.append(state.x.copy())
        if (it + 1) % settings.adapt_interval:
            continue
        chain_si = low + np.stack(history, axis=1) * width  # (c, n, d)
        for k in range(c):
            cov_r[k] = ref[k].run_adaptation(cov_r[k], None, it + 1, 100, None, chain_si[k], it + 1, None, d, None)
            ours_si = state.chol[k] @ state.chol[k].T * np.outer(width, width)
            np.testing.assert_allclose(cov_r[k]._R.T @ cov_r[k]._R, ours_si, rtol=1e-7, atol=0)
            np.testing.assert_allclose(cov_r[k]._RDR[1], settings.dr_scale * cov_r[k]._R)
            checked += 1
    assert checked == c * n_iter // 100


def test_ours_evaluates_once_per_kept_iteration():
    d, c = 4, 3
    logp, points = _gauss(d), []

    def counted(x):
        points.append(len(x))
        return logp(x)

    res = sample(counted, np.full((c, d), 0.5), 1e-3 * np.eye(d), np.random.default_rng(2), DramSettings(500, 700))
    assert res.dr_tries.sum() > 0  # delayed rejection worked during burn-in
    assert sum(points) == c * (1 + 500 + 700) + res.dr_tries.sum()
    assert points[-700:] == [c] * 700  # kept phase: one batch of all chains per iteration, no second stage


def _reference_python() -> str | None:
    """A python with pymcmcstat: $PYMCMCSTAT_PYTHON or the venv `bench dram` makes (runs/venv-pymcmcstat)."""
    env = os.environ.get("PYMCMCSTAT_PYTHON")
    cand = Path(env) if env else Path(__file__).parents[2] / "runs" / "venv-pymcmcstat" / "bin" / "python"
    return str(cand) if cand.exists() else None


def _tiny_problem(path: Path, n_burn: int, n_keep: int) -> None:
    """A 2-member, 1-hidden-layer ensemble on 6 speeds, observed at its own prediction at the
    centre of the box with little noise (a posterior well inside the box: no proposal leaves it)."""
    rng = np.random.default_rng(3)
    M, H, S = 2, 8, 6
    low, high = np.array([1e-4, 0.5, 6e-5, 6e-5]), np.array([9e-4, 1.1, 1.4e-4, 1.4e-4])
    arrays = {
        "n_layers": np.array(2),
        "W0": rng.normal(size=(M, 5, H)).astype(np.float32),
        "b0": rng.normal(size=(M, 1, H)).astype(np.float32),
        "W1": rng.normal(size=(M, H, 2)).astype(np.float32),
        "b1": rng.normal(size=(M, 1, 2)).astype(np.float32),
        "x_mean": np.r_[0.5 * (low + high), 2000.0],
        "x_std": np.r_[0.3 * (high - low), 1000.0],
        "y_mean": np.array([5.0, 5.0]),
        "y_std": np.array([1.0, 1.0]),
        "linear": np.array(False),
        "speeds": np.linspace(500, 3500, S),
        "noise_um": np.array(0.05),
        "low": low,
        "high": high,
        "starts": np.stack([0.5 * (low + high)] * 2),
        "cov0": np.diag((0.05 * (high - low)) ** 2),
        "n_burn": np.array(n_burn),
        "n_keep": np.array(n_keep),
        "adapt_interval": np.array(100),
        "dr_scale": np.array(0.5),
        "adapt_window": np.array(0.5),
        "eps": np.array(1e-8),
        "seed": np.array(7),
    }
    arrays.update({"bvs_max0": np.array([1e9]), "bvs_fac0": np.array([1.0])})
    arrays.update({"bvs_max1": np.array([1e9]), "bvs_fac1": np.array([1.0])})
    arrays["y_obs"] = make_predict(arrays)(0.5 * (low + high))[0]
    np.savez(path, **arrays)


@pytest.mark.skipif(_reference_python() is None, reason="no python with pymcmcstat (set PYMCMCSTAT_PYTHON)")
def test_reference_kept_phase_is_one_stage_metropolis(tmp_path):
    """pymcmcstat's side: delayed rejection during burn-in only, one evaluation per kept iteration
    (pymcmcstat 1.9.1 ignores `adaptend`, so a single "dram" run would try a second stage to the end)."""
    n_burn, n_keep = 400, 600
    _tiny_problem(tmp_path / "p.npz", n_burn, n_keep)
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    cmd = [_reference_python(), str(REF_SCRIPT), str(tmp_path / "p.npz"), str(tmp_path / "r.npz")]
    subprocess.run(cmd, check=True, env=env, timeout=300)
    r = np.load(tmp_path / "r.npz")
    assert r["chains"].shape == (2, n_keep, 4)
    assert r["cpu"].shape == r["walls"].shape == (2, 2) and np.all(r["cpu"] > 0)
    # (chains, [burn-in, kept]); each phase evaluates its start once; a proposal outside the box
    # is rejected without an evaluation
    ev, out = r["evaluations"], r["outside"]
    assert np.all(ev[:, 1] - 1 + out[:, 1] == n_keep), (ev, out)
    assert np.all(ev[:, 0] - 1 + out[:, 0] > 1.2 * n_burn), (ev, out)  # the second stage ran during burn-in
    # kept draws move (Metropolis accepts) and stay inside the prior box
    assert np.all(np.ptp(r["chains"], axis=1) > 0)
    p = np.load(tmp_path / "p.npz")
    assert np.all((r["chains"] >= p["low"]) & (r["chains"] <= p["high"]))
    # the same seed gives the same chains
    subprocess.run([*cmd[:-1], str(tmp_path / "r2.npz")], check=True, env=env, timeout=300)
    np.testing.assert_array_equal(np.load(tmp_path / "r2.npz")["chains"], r["chains"])


if __name__ == "__main__":
    sys.exit(pytest.main([__file__]))
