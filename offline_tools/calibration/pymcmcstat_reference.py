"""Reference DRAM run with pymcmcstat, for `offline-tools bench dram`. Standalone script.

pymcmcstat imports only with numpy<2 and scipy<1.12, so this file runs in its own virtual
environment and imports nothing from this project: it reads the problem (ensemble weights,
normaliser, BVS factors, observed run-up, noise, priors, starts) from an .npz, evaluates the
same log-likelihood with numpy, and writes the chains and timing to another .npz.

    python pymcmcstat_reference.py problem.npz result.npz
"""

from __future__ import annotations

import sys
import time

import numpy as np


def main(problem_path: str, result_path: str) -> int:
    from pymcmcstat.MCMC import MCMC

    p = np.load(problem_path, allow_pickle=False)
    n_layers = int(p["n_layers"])
    Ws = [p[f"W{i}"] for i in range(n_layers)]
    bs = [p[f"b{i}"] for i in range(n_layers)]
    x_mean, x_std, y_mean, y_std = p["x_mean"], p["x_std"], p["y_mean"], p["y_std"]
    linear = bool(p["linear"])
    speeds, y_obs, noise2 = p["speeds"], p["y_obs"], float(p["noise_um"]) ** 2
    bvs_max = [p[f"bvs_max{j}"] for j in range(y_obs.shape[1])]
    bvs_fac = [p[f"bvs_fac{j}"] for j in range(y_obs.shape[1])]
    low, high = p["low"], p["high"]
    starts, cov0 = p["starts"], p["cov0"]
    n_burn, n_keep = int(p["n_burn"]), int(p["n_keep"])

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

    def ssfun(theta, data):
        # pymcmcstat's likelihood is exp(-ss / (2 sigma2)); with sigma2 = 1 fixed, ss = -2 ln L
        mu, var = predict(np.asarray(theta, dtype=float).ravel())
        v = var + noise2
        return float(np.sum(np.log(2 * np.pi * v) + (y_obs - mu) ** 2 / v))

    names = ["magnitude", "location", "c_left", "c_right"]
    chains, walls = [], []
    for c in range(starts.shape[0]):
        mc = MCMC()
        mc.data.add_data_set(speeds.reshape(-1, 1), y_obs)
        mc.model_settings.define_model_settings(sos_function=ssfun, sigma2=1.0)
        for i, n in enumerate(names):
            mc.parameters.add_model_parameter(
                name=n, theta0=float(starts[c, i]), minimum=float(low[i]), maximum=float(high[i])
            )
        mc.simulation_options.define_simulation_options(
            nsimu=n_burn + n_keep,
            updatesigma=False,
            method="dram",
            adaptint=100,
            adaptend=n_burn,
            ntry=2,
            drscale=[2.0],
            qcov=cov0,
            verbosity=0,
            waitbar=False,
            save_to_json=False,
            save_to_txt=False,
        )
        t0 = time.perf_counter()
        mc.run_simulation()
        walls.append(time.perf_counter() - t0)
        chains.append(np.asarray(mc.simulation_results.results["chain"])[n_burn:])
    np.savez(result_path, chains=np.stack(chains), walls=np.array(walls))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
