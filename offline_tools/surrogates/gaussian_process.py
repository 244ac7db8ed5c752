"""Exact Gaussian-process baseline: one GPyTorch ExactGP per output, with a memory guard.

Model (per output k, on normalised data, see `surrogates.data.Normaliser`):
  inputs  x_n = (x - mean) / std per column (training mean/std);
  outputs y_n = (y - mean) / std per output (so a zero prior mean fits);
  f ~ GP(0, s^2 exp(-0.5 sum_d (x_d - x'_d)^2 / l_d^2))   ScaleKernel(RBFKernel, ARD over the 5 inputs)
  y_n = f + e,  e ~ N(0, jitter)   GaussianLikelihood with its noise fixed to the jitter
The jitter (on normalised outputs) is the tuned hyperparameter, from {0.1, 0.5, 0.75}; l_d and s
are fitted by Adam on the exact marginal log-likelihood (Cholesky, no CG/Lanczos), with the
ensemble's early-stopping rule applied to the training loss -MLL/n.

Hyperparameters may be fitted on a subset (`fit_points` random rows, or whole run-ups) and the
posterior then conditioned on every training row; prediction is the exact posterior of f written out:
  K = k(X, X) + jitter I = L L^T,  alpha = K^-1 y_n,
  mean(x*) = k*^T alpha,  var(x*) = s^2 - |L^-1 k*|^2          (Rasmussen & Williams Alg. 2.1)
returned in micrometres and micrometres^2 (latent f; add `noise=True` for y).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from ..physics.dataset import Dataset
from .data import EarlyStopping, Normaliser, read_saved
from .gp_memory import check_gp_memory

__all__ = [
    "GPSettings",
    "GPSurrogate",
    "fit_hyperparameters",
    "train_gp",
    "save_gp",
    "load_gp",
    "JITTERS",
    "FIT_SUBSETS",
]

JITTERS = (0.1, 0.5, 0.75)
FIT_SUBSETS = ("rows", "runups")
FORMAT_VERSION = 1


@dataclass(frozen=True)
class GPSettings:
    jitter: float = 0.1
    lr: float = 0.1
    max_iter: int = 1000
    patience: int = 10
    min_delta: float = 1e-4
    fit_points: int | None = None  # None: fit the hyperparameters on every training row
    fit_subset: str = "rows"  # how a fit_points subset is drawn: "rows" (random rows) or "runups" (whole run-ups)
    seed: int = 0
    memory_limit_bytes: int | None = None  # None: MemAvailable from /proc/meminfo

    def __post_init__(self) -> None:
        if self.fit_subset not in FIT_SUBSETS:
            raise ValueError(f"fit_subset must be one of {', '.join(FIT_SUBSETS)}, got {self.fit_subset!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def _kernel(n_inputs: int):
    """ScaleKernel(RBF with one length scale per input), GPyTorch's default initialisation."""
    import gpytorch  # lazy: gpytorch takes a while to import

    return gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel(ard_num_dims=n_inputs))


def _exact_gp_class():
    import gpytorch

    class ExactGP(gpytorch.models.ExactGP):
        def __init__(self, x, y, likelihood):
            super().__init__(x, y, likelihood)
            self.mean_module = gpytorch.means.ZeroMean()
            self.covar_module = _kernel(x.shape[1])

        def forward(self, x):
            return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))

    return ExactGP


class _ExactNegMLL(torch.autograd.Function):
    """-log N(y | 0, K + jitter I) / n with the closed-form gradient dL/dK = (K^-1 - a a^T) / (2n).

    Same value as GPyTorch's `ExactMarginalLogLikelihood` on the Cholesky path (no priors are
    registered), but the backward pass is one `cholesky_inverse` instead of autograd through the
    Cholesky factorisation: measured here at n = 2000 (float64, one thread) 3.4 s -> 0.8 s per
    Adam iteration, which is what lets the hyperparameters be fitted on more rows.
    """

    @staticmethod
    def forward(ctx, K: torch.Tensor, y: torch.Tensor, jitter: float) -> torch.Tensor:
        n = y.shape[0]
        Kj = K.detach().clone()
        Kj.diagonal().add_(jitter)
        L, info = torch.linalg.cholesky_ex(Kj)
        del Kj
        if int(info) != 0:
            raise ValueError(
                f"K + jitter I is not positive definite (jitter {jitter}, n {n}, leading minor {int(info)}); "
                "use a larger jitter"
            )
        alpha = torch.cholesky_solve(y.reshape(n, 1), L)
        ctx.save_for_backward(L, alpha)
        quad = (y.reshape(n, 1) * alpha).sum()
        logdet = 2.0 * torch.log(torch.diagonal(L)).sum()
        return 0.5 * (quad + logdet + n * math.log(2.0 * math.pi)) / n

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        L, alpha = ctx.saved_tensors
        n = L.shape[0]
        G = torch.cholesky_inverse(L)  # (K + jitter I)^-1
        G.sub_(alpha @ alpha.T).mul_(0.5 * grad / n)
        return G, None, None


def fit_hyperparameters(x: torch.Tensor, y: torch.Tensor, s: GPSettings) -> tuple[dict[str, torch.Tensor], dict]:
    """Fit l (d,) and s^2 of one output by Adam on the exact MLL; returns (best hyperparameters, report).

    GPyTorch's ScaleKernel(RBF) and its positivity constraints give K(theta); the MLL and its
    gradient in K are `_ExactNegMLL` (exact Cholesky, never CG/Lanczos).
    """
    kernel = _kernel(x.shape[1]).to(x.dtype)
    opt = torch.optim.Adam(list(kernel.parameters()), lr=s.lr)
    stop = EarlyStopping(1, s.patience, s.min_delta)
    best = None
    it = 0
    for it in range(1, s.max_iter + 1):
        opt.zero_grad(set_to_none=True)
        loss = _ExactNegMLL.apply(kernel(x).to_dense(), y, float(s.jitter))
        if stop.update(np.array([loss.item()]), it)[0]:
            best = _hyper(kernel, s.jitter)
        if stop.stopped[0]:
            break
        loss.backward()
        opt.step()
    return best, {"iterations": it, "best_iteration": int(stop.best_epoch[0]), "neg_mll_per_point": float(stop.best[0])}


def _hyper(k, jitter: float) -> dict[str, torch.Tensor]:
    return {
        "lengthscale": k.base_kernel.lengthscale.detach().reshape(-1).clone(),
        "outputscale": k.outputscale.detach().reshape(()).clone(),
        "noise": torch.tensor(float(jitter), dtype=k.outputscale.dtype),
    }


def _rbf(a: torch.Tensor, b: torch.Tensor, h: dict[str, torch.Tensor]) -> torch.Tensor:
    a, b = a / h["lengthscale"], b / h["lengthscale"]
    # in place after the one addmm: a single (n_a, n_b) matrix alive, which the memory guard counts on
    d2 = torch.addmm((a * a).sum(1)[:, None] + (b * b).sum(1)[None, :], a, b.T, alpha=-2.0)
    return d2.clamp_min_(0.0).mul_(-0.5).exp_().mul_(h["outputscale"])


class GPSurrogate:
    """A fitted exact GP per output, conditioned on X_n (n, 5); predicts micrometres."""

    def __init__(self, norm: Normaliser, X_n: torch.Tensor, Y_n: torch.Tensor, hypers: list[dict], meta: dict):
        self.norm, self.X_n, self.Y_n, self.hypers, self.meta = norm, X_n, Y_n, hypers, meta
        self.L, self.alpha = [], []
        n = X_n.shape[0]
        for k, h in enumerate(hypers):
            K = _rbf(X_n, X_n, h)
            K.diagonal().add_(h["noise"])
            L = torch.linalg.cholesky(K)
            del K  # only L is kept: one n x n matrix per output
            self.L.append(L)
            self.alpha.append(torch.cholesky_solve(Y_n[:, k : k + 1], L).reshape(n))

    def predict(self, X: np.ndarray, noise: bool = False, var: bool = True, chunk: int = 2048):
        """Mean (q, p) micrometres and variance (q, p) micrometres^2 (None with var=False)."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        xq_all = torch.as_tensor(self.norm.x(X), dtype=self.X_n.dtype)
        p = len(self.hypers)
        mean = np.empty((X.shape[0], p))
        v = np.empty((X.shape[0], p)) if var else None
        for a in range(0, X.shape[0], chunk):
            xq = xq_all[a : a + chunk]
            for k, h in enumerate(self.hypers):
                ks = _rbf(xq, self.X_n, h)  # (q, n)
                mean[a : a + chunk, k] = (ks @ self.alpha[k]).numpy()
                if var:
                    w = torch.linalg.solve_triangular(self.L[k], ks.T, upper=False)
                    f = (h["outputscale"] - (w * w).sum(0)).clamp_min(0.0)
                    v[a : a + chunk, k] = (f + (h["noise"] if noise else 0.0)).numpy()
        mean = self.norm.y_inverse(mean)
        return mean, (v * self.norm.y_std**2 if var else None)


def _fit_rows(train: Dataset, n_fit: int, s: GPSettings) -> np.ndarray:
    """The rows the hyperparameters are fitted on, sorted.

    "rows": n_fit random rows, which spread over (almost) every run-up's parameter set; "runups":
    whole run-ups, so only n_fit / (speeds per run-up) parameter sets. Measured on the compressor's 10k set (jitter
    0.1, 1000 rows): test RMSE q1 / q2 0.56 / 0.59 um from random rows vs 0.93 / 0.52 um from
    whole run-ups (docs/surrogates.md), so random rows are the default.
    """
    rng = np.random.default_rng(s.seed)
    if s.fit_subset == "rows":
        return np.sort(rng.permutation(len(train))[:n_fit])
    qs = rng.permutation(np.unique(train.query))
    counts = np.bincount(train.query)[qs]
    chosen = qs[: max(1, int(np.searchsorted(np.cumsum(counts), n_fit, side="right")))]
    return np.flatnonzero(np.isin(train.query, chosen))


def train_gp(train: Dataset, s: GPSettings, progress: Callable[[int], None] | None = None) -> tuple[GPSurrogate, dict]:
    """Memory check, hyperparameter fit per output, conditioning on all rows; returns (gp, report)."""
    n = len(train)
    n_fit = n if s.fit_points is None else min(s.fit_points, n)
    # raises before any n x n allocation
    memory = check_gp_memory(n_fit, n, limit_bytes=s.memory_limit_bytes, n_outputs=train.Y.shape[1])
    norm = Normaliser.fit(train.X, train.Y)
    X_n = torch.as_tensor(norm.x(train.X), dtype=torch.float64)
    Y_n = torch.as_tensor(norm.y(train.Y), dtype=torch.float64)
    rows = np.arange(n) if n_fit == n else _fit_rows(train, n_fit, s)
    t0 = time.perf_counter()
    hypers, fits = [], []
    for k in range(Y_n.shape[1]):
        h, rep = fit_hyperparameters(X_n[rows], Y_n[rows, k].contiguous(), s)
        hypers.append(h)
        fits.append(rep)
        if progress is not None:
            progress(1)
    fit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    meta = {
        "settings": s.to_dict(),
        "n_fit_rows": int(rows.size),
        "n_condition_rows": n,
        "memory_estimate": memory,
        "fit_s": fit_s,
        "fits": fits,
        "inputs": train.meta.get("inputs"),
        "outputs": train.meta.get("outputs"),
        "dataset": {k: train.meta.get(k) for k in ("name", "n_points", "seed", "model", "solver_version")},
    }
    gp = GPSurrogate(norm, X_n, Y_n, hypers, meta)
    meta["condition_s"] = time.perf_counter() - t0
    meta["train_s"] = fit_s + meta["condition_s"]
    return gp, meta


def save_gp(gp: GPSurrogate, directory: str | Path) -> Path:
    """`gp.pt` (normaliser, conditioning data, hyperparameters; a plain tensor dict) + `gp.json`."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    state = {**gp.norm.tensors(torch.float64), "X_n": gp.X_n, "Y_n": gp.Y_n}
    for k, h in enumerate(gp.hypers):
        state.update({f"{name}_{k}": t for name, t in h.items()})
    torch.save(state, d / "gp.pt")
    meta = {"format_version": FORMAT_VERSION, "kind": "exact_gp", "n_outputs": len(gp.hypers), **gp.meta}
    (d / "gp.json").write_text(json.dumps(meta, indent=2, default=str))
    return d


def load_gp(directory: str | Path) -> GPSurrogate:
    """Read `save_gp` output (weights_only=True) and refactorise K (memory-checked)."""
    d = Path(directory)
    meta, st = read_saved(d, "gp.json", "gp.pt", "GP")
    if meta.get("kind") != "exact_gp":
        raise ValueError(f"{d}: not an exact GP")
    check_gp_memory(0, st["X_n"].shape[0], n_outputs=meta["n_outputs"])
    hypers = [{n: st[f"{n}_{k}"] for n in ("lengthscale", "outputscale", "noise")} for k in range(meta["n_outputs"])]
    return GPSurrogate(Normaliser.from_tensors(st), st["X_n"], st["Y_n"], hypers, meta)
