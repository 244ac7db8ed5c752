"""Seconds per Adam iteration of the GP hyperparameter fit: GPyTorch's autograd MLL vs ours.

    python docs/surrogates/gp_mll_timing.py [--sizes 1000,2000,3000] [--iterations 3]

Both run the same GPyTorch ScaleKernel(RBF, ARD) on float64 random 5-D inputs, one torch thread,
Cholesky path (no CG/Lanczos). "gpytorch": `-ExactMarginalLogLikelihood(...)` and autograd through
the Cholesky factorisation (the fit before this change); "closed_form": `_ExactNegMLL`, whose
backward is (K^-1 - a a^T) / 2n. Prints one JSON object as its last stdout line.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import torch

from offline_tools.surrogates.gaussian_process import _exact_gp_class, _ExactNegMLL


def _per_iteration(n: int, iterations: int, closed_form: bool) -> float:
    import gpytorch

    g = torch.Generator().manual_seed(n)
    x = torch.randn(n, 5, generator=g, dtype=torch.float64)
    y = torch.sin(x.sum(1))
    lik = gpytorch.likelihoods.GaussianLikelihood().double()
    lik.noise = 0.1
    lik.raw_noise.requires_grad_(False)
    model = _exact_gp_class()(x, y, lik).double()
    model.train()
    mll = gpytorch.mlls.ExactMarginalLogLikelihood(lik, model)
    opt = torch.optim.Adam(list(model.covar_module.parameters()), lr=0.1)

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        if closed_form:
            loss = _ExactNegMLL.apply(model.covar_module(x).to_dense(), y, 0.1)
        else:
            with gpytorch.settings.max_cholesky_size(10**9):
                loss = -mll(model(x), y)
        loss.backward()
        opt.step()

    step()  # warm-up
    t0 = time.perf_counter()
    for _ in range(iterations):
        step()
    return (time.perf_counter() - t0) / iterations


def _cpu_name() -> str | None:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        return None
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1000,2000,3000")
    ap.add_argument("--iterations", type=int, default=3)
    a = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    for n in (int(s) for s in a.sizes.split(",")):
        row = {"n": n, **{k: _per_iteration(n, a.iterations, k == "closed_form") for k in ("gpytorch", "closed_form")}}
        row["speedup"] = row["gpytorch"] / row["closed_form"]
        rows.append(row)
        print(f"n={n}: gpytorch {row['gpytorch']:.2f} s, ours {row['closed_form']:.2f} s per iteration", flush=True)
    machine = _cpu_name() or platform.machine()
    print(json.dumps({"seconds_per_iteration": rows, "threads": 1, "machine": machine}))


if __name__ == "__main__":
    main()
