"""Reference DRAM run with pymcmcstat, for `offline-tools bench dram`. Standalone script.

pymcmcstat imports only with numpy<2 and scipy<1.12, so this file runs in its own virtual
environment and imports nothing from this project: it reads the problem (ensemble weights,
normaliser, BVS factors, observed run-up, noise, priors, starts, sampler settings) from an .npz,
evaluates the same log-likelihood with numpy, and writes the chains, timing and evaluation
counts to another .npz.

    python pymcmcstat_reference.py problem.npz result.npz

The kernel is ours (offline_tools/calibration/dram.py), phase by phase, with pymcmcstat's own
Metropolis and delayed-rejection steps:
- burn-in: pymcmcstat "dram", 2 stages, second-stage scale `dr_scale` (pymcmcstat's
  drscale = 1 / dr_scale), covariance adapted every `adapt_interval` iterations by our rule
  (`WindowedAdaptation`: Sigma = s_d Cov(window) + s_d eps W^2, the window the most recent
  `adapt_window` share of the chain, W the prior widths because ours adapts in the unit cube);
  pymcmcstat's own rule keeps the whole history and adds eps only to a singular matrix;
- kept phase: a second pymcmcstat run, "mh" (one stage, no adaptation), from the last burn-in
  state with the final burn-in proposal covariance. pymcmcstat 1.9.1 itself has no switch for
  this: its `adaptend` and `lastadapt` options are read but never used, so one "dram" run
  keeps adapting and keeps the second stage to the end.
The module imports only numpy, so the adaptation rule is tested against ours in our environment.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import numpy as np

__all__ = ["window_start", "window_proposal_cov", "WindowedAdaptation", "make_predict", "main"]


def window_start(marks: list[int], n: int, window: float) -> int:
    """First sample of the adaptation window: the latest mark (sample count at a past adaptation,
    0 = the start) at or before (1 - window) n, as ours (dram.step)."""
    return max(m for m in marks if m <= (1.0 - window) * n)


def window_proposal_cov(history: np.ndarray, start: int, eps_diag: np.ndarray) -> np.ndarray | None:
    """s_d Cov(history[start:]) + s_d diag(eps_diag), s_d = 2.4^2 / d (Haario et al. 2001);
    None when the window has d + 1 samples or fewer (ours then keeps the previous proposal).

    history : (n, d) chain so far, start included; eps_diag : (d,) regularisation per parameter
    (ours: eps times the squared prior width, its eps being in unit-cube coordinates).
    """
    x = history[start:]
    nw, d = x.shape
    if nw <= d + 1:
        return None
    sd = 2.4**2 / d
    return sd * np.cov(x, rowvar=False, ddof=1) + sd * np.diag(eps_diag)


class WindowedAdaptation:
    """Drop-in for pymcmcstat's `Adaptation` (same `run_adaptation` call) with our covariance rule."""

    def __init__(self, window: float, eps_diag: np.ndarray, dr_scale: float) -> None:
        self.window, self.eps_diag, self.dr_scale = window, np.asarray(eps_diag, dtype=float), dr_scale
        self.marks = [0]

    def run_adaptation(self, covariance, options, isimu, iiadapt, rejected, chain, chainind, u, npar, alpha):
        n = chainind + 1  # chain[0] is the start, chain[chainind] the current state
        self.marks.append(n)
        start = window_start(self.marks, n, self.window)
        self.marks = self.marks[self.marks.index(start) :]  # older marks can never start a window again
        cov = window_proposal_cov(np.asarray(chain[:n], dtype=float), start, self.eps_diag)
        R = covariance._R
        if cov is not None:
            try:
                R = np.linalg.cholesky(cov).T  # pymcmcstat's R is the upper factor: y = x + e R
            except np.linalg.LinAlgError:
                pass  # not positive definite: keep the previous proposal, as ours
        RDR = [R, R * self.dr_scale]
        invR = [np.linalg.solve(r, np.eye(npar)) for r in RDR]  # what pymcmcstat's DR stage expects
        covariance._update_covariance_from_adaptation(
            R, covariance._covchain, covariance._meanchain, covariance._wsum, isimu, iiadapt
        )
        covariance._update_covariance_for_delayed_rejection_from_adaptation(RDR=RDR, invR=invR)
        return covariance


def make_predict(p) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """The ensemble's mean and BVS-corrected variance (S, P) um at theta (4,) SI, from the problem
    arrays (what ours computes through ONNX, here in numpy)."""
    n_layers = int(p["n_layers"])
    Ws = [p[f"W{i}"] for i in range(n_layers)]
    bs = [p[f"b{i}"] for i in range(n_layers)]
    x_mean, x_std, y_mean, y_std = p["x_mean"], p["x_std"], p["y_mean"], p["y_std"]
    linear, speeds = bool(p["linear"]), p["speeds"]
    n_out = p["y_mean"].size
    bvs_max = [p[f"bvs_max{j}"] for j in range(n_out)]
    bvs_fac = [p[f"bvs_fac{j}"] for j in range(n_out)]

    def predict(theta):
        X = np.column_stack([np.tile(theta, (speeds.size, 1)), speeds])
        xn = ((X - x_mean) / x_std).astype(np.float32)
        h = xn[:, 1:] if linear else xn
        for i, (W, b) in enumerate(zip(Ws, bs, strict=True)):
            h = np.matmul(h, W) + b
            if i < n_layers - 1:
                h = np.maximum(h, 0)
        if linear:
            h = h * xn[:, :1]
        y = (h * y_std + y_mean).astype(np.float64)  # (M, S, P)
        mu = y.mean(axis=0)
        var = ((y - mu) ** 2).mean(axis=0)
        for j in range(var.shape[1]):
            k = np.minimum(np.searchsorted(bvs_max[j], var[:, j], side="left"), bvs_fac[j].size - 1)
            var[:, j] = var[:, j] * bvs_fac[j][k]
        return mu, var

    return predict


def main(problem_path: str, result_path: str) -> int:
    from pymcmcstat.MCMC import MCMC

    p = np.load(problem_path, allow_pickle=False)
    predict = make_predict(p)
    speeds, y_obs, noise2 = p["speeds"], p["y_obs"], float(p["noise_um"]) ** 2
    low, high = p["low"], p["high"]
    starts, cov0 = p["starts"], p["cov0"]
    n_burn, n_keep = int(p["n_burn"]), int(p["n_keep"])
    adapt_interval, dr_scale = int(p["adapt_interval"]), float(p["dr_scale"])
    adapt_window, eps = float(p["adapt_window"]), float(p["eps"])
    seed = int(p["seed"])
    eps_diag = eps * (high - low) ** 2

    evaluations = [0]

    def ssfun(theta, data):
        # pymcmcstat's likelihood is exp(-ss / (2 sigma2)); with sigma2 = 1 fixed, ss = -2 ln L
        evaluations[0] += 1
        mu, var = predict(np.asarray(theta, dtype=float).ravel())
        v = var + noise2
        return float(np.sum(np.log(2 * np.pi * v) + (y_obs - mu) ** 2 / v))

    names = ["magnitude", "location", "c_left", "c_right"]

    def run(theta0, qcov, nsimu, method, rngseed, adaptation=None):
        """One pymcmcstat run of nsimu - 1 iterations (its chain row 0 is the start)."""
        mc = MCMC(rngseed=rngseed)
        mc.data.add_data_set(speeds.reshape(-1, 1), y_obs)
        mc.model_settings.define_model_settings(sos_function=ssfun, sigma2=1.0)
        for i, n in enumerate(names):
            mc.parameters.add_model_parameter(
                name=n, theta0=float(theta0[i]), minimum=float(low[i]), maximum=float(high[i])
            )
        options = dict(nsimu=nsimu, updatesigma=False, method=method, qcov=qcov, verbosity=0, waitbar=False)
        if method == "dram":
            options.update(adaptint=adapt_interval, ntry=2, drscale=np.array([1.0 / dr_scale]))
        else:
            options.update(adaptint=0, ntry=1)
        mc.simulation_options.define_simulation_options(**options, save_to_json=False, save_to_txt=False)
        if adaptation is not None:
            mc._sampling_methods.adaptation = adaptation
        e0, t0, c0 = evaluations[0], time.perf_counter(), time.process_time()
        mc.run_simulation()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        res = mc.simulation_results.results
        R = np.asarray(res["R"])
        outside = int(round(res["rejected_outside_bounds"] * nsimu))  # iterations rejected without evaluation
        return np.asarray(res["chain"]), R.T @ R, (wall, cpu), evaluations[0] - e0, outside

    chains, walls, evals, outside = [], [], [], []
    for c in range(starts.shape[0]):
        if n_burn > 0:
            adapt = WindowedAdaptation(adapt_window, eps_diag, dr_scale)
            burn, cov, wall_b, ev_b, out_b = run(starts[c], cov0, n_burn + 1, "dram", seed + 2 * c, adapt)
            x_end = burn[-1]
        else:
            x_end, cov, wall_b, ev_b, out_b = starts[c], cov0, (0.0, 0.0), 0, 0
        keep, _, wall_k, ev_k, out_k = run(x_end, cov, n_keep + 1, "mh", seed + 2 * c + 1)
        chains.append(keep[1:])
        walls.append([wall_b, wall_k])  # (wall, cpu) each
        evals.append([ev_b, ev_k])
        outside.append([out_b, out_k])
    # per chain and phase (burn-in, kept): wall and CPU time s, log-likelihood evaluations (the
    # start's included), iterations rejected because the proposal left the prior box (not evaluated)
    times = np.array(walls)  # (chains, 2 phases, [wall, cpu])
    np.savez(
        result_path,
        chains=np.stack(chains),
        walls=times[..., 0],
        cpu=times[..., 1],
        evaluations=np.array(evals),
        outside=np.array(outside),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
