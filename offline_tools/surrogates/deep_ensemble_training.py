"""Training the deep ensemble: all members at once (batched) or one after another (sequential).

Both modes run the same loop over a stack of members; batched uses one stack of M, sequential
M stacks of one. Each member m owns a torch.Generator (seeded from SeedSequence(seed).spawn)
that draws its initial weights and then its shuffle of the training rows every epoch, and Adam
acts element-wise, so member m follows the same trajectory in both modes (up to float rounding
of the batched matmul): `tests/surrogates/test_deep_ensemble.py` checks this.

Early stopping per member (validation MSE on normalised outputs not improved by `min_delta`
for `patience` epochs); an improved member's weights are copied into the model (best weights
kept); a stopped member is removed from the working stack together with its Adam state, so
finished members cost nothing while the others go on.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from ..physics.dataset import Dataset
from .data import EarlyStopping, Normaliser, split_by_query
from .deep_ensemble import DeepEnsemble

__all__ = ["TrainSettings", "train_ensemble", "member_generators", "fit_normaliser", "dataset_record"]


@dataclass(frozen=True)
class TrainSettings:
    """Ensemble and optimiser settings (defaults: the issue's; lr for Adam, epochs upper bound)."""

    n_members: int = 10
    hidden: tuple[int, ...] = (256, 256, 256)
    batch_size: int = 256
    lr: float = 1e-3
    max_epochs: int = 1000
    patience: int = 10
    min_delta: float = 1e-4
    val_fraction: float = 0.1
    linear_in_magnitude: bool = False
    seed: int = 0
    dtype: str = "float32"
    mode: str = "batched"  # or "sequential"
    val_chunk: int = 4096
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


def member_generators(seed: int, n_members: int) -> tuple[np.random.Generator, list[torch.Generator]]:
    """The split rng and one torch.Generator per member; member m's stream does not depend on M."""
    split_ss, *member_ss = np.random.SeedSequence(seed).spawn(n_members + 1)
    gens = []
    for ss in member_ss:
        g = torch.Generator()
        g.manual_seed(int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1)))
        gens.append(g)
    return np.random.default_rng(split_ss), gens


def fit_normaliser(X: np.ndarray, Y: np.ndarray, linear_in_magnitude: bool) -> Normaliser:
    """Standardisation; in the linear option magnitude and outputs are only scaled (0 stays 0)."""
    if not linear_in_magnitude:
        return Normaliser.fit(X, Y)
    n = Normaliser.fit(X, Y, centre_outputs=False)
    x_mean, x_std = n.x_mean.copy(), n.x_std.copy()
    x_mean[0], x_std[0] = 0.0, float(np.abs(X[:, 0]).max()) or 1.0
    return Normaliser(x_mean, x_std, n.y_mean, n.y_std)


def dataset_record(ds: Dataset) -> dict:
    """What a saved surrogate records about its training set."""
    m = ds.meta
    return {k: m.get(k) for k in ("name", "n_points", "n_queries", "seed", "model", "solver_version", "ranges")}


def _val_loss(model, weights, biases, Xv, Yv, chunk: int) -> torch.Tensor:
    with torch.no_grad():
        sse = sum(
            ((model.forward_normalised(Xv[a : a + chunk], weights, biases) - Yv[a : a + chunk]) ** 2).sum(dim=(1, 2))
            for a in range(0, Xv.shape[0], chunk)
        )
    return sse / Yv.numel()


def _train_stack(model, members, gens, data, s: TrainSettings, stopper: EarlyStopping, progress) -> int:
    """Train model members `members` (indices) as one stack; returns the epochs run."""
    Xt, Yt, Xv, Yv = data
    n = Xt.shape[0]
    work_w = [W[members].detach().clone().requires_grad_() for W in model.weights]
    work_b = [b[members].detach().clone().requires_grad_() for b in model.biases]
    opt = torch.optim.Adam([*work_w, *work_b], lr=s.lr)
    active = np.asarray(members)  # model indices of the members still training
    epoch = 0
    for epoch in range(1, s.max_epochs + 1):
        perms = torch.stack([torch.randperm(n, generator=gens[m]) for m in active])
        for a in range(0, n, s.batch_size):
            idx = perms[:, a : a + s.batch_size]  # (A, bs): member m's own batch
            pred = model.forward_normalised(Xt[idx], work_w, work_b)
            # sum over members of each member's mean MSE: member gradients stay independent
            loss = ((pred - Yt[idx]) ** 2).mean(dim=(1, 2)).sum()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        val = _val_loss(model, work_w, work_b, Xv, Yv, s.val_chunk).double().numpy()
        improved = stopper.update(val, epoch, members=active)
        with torch.no_grad():
            for store, work in zip([*model.weights, *model.biases], [*work_w, *work_b], strict=True):
                store[active[improved]] = work[torch.as_tensor(improved)]
        if progress is not None:
            progress(epoch, int((~stopper.stopped[active]).sum()))
        keep = ~stopper.stopped[active]
        if not keep.any():
            break
        if not keep.all():
            # drop finished members from the stack, with their slice of Adam's state
            keep_t = torch.as_tensor(keep)
            old = opt.state
            new_params = [p.detach()[keep_t].clone().requires_grad_() for p in [*work_w, *work_b]]
            opt = torch.optim.Adam(new_params, lr=s.lr)
            for p_old, p_new in zip([*work_w, *work_b], new_params, strict=True):
                st = old[p_old]
                opt.state[p_new] = {
                    "step": st["step"].clone(),
                    "exp_avg": st["exp_avg"][keep_t].clone(),
                    "exp_avg_sq": st["exp_avg_sq"][keep_t].clone(),
                }
            k = len(work_w)
            work_w, work_b = new_params[:k], new_params[k:]
            active = active[keep]
    return epoch


def train_ensemble(
    train: Dataset,
    settings: TrainSettings,
    progress: Callable[[int, int], None] | None = None,
    metadata: dict | None = None,
) -> tuple[DeepEnsemble, dict]:
    """Train a deep ensemble on `train` (validation split by query from it); returns (model, report).

    progress(epoch, n_members_still_training) is called after every epoch.
    """
    s = settings
    if s.mode not in ("batched", "sequential"):
        raise ValueError(f"mode must be 'batched' or 'sequential', got {s.mode!r}")
    if s.batch_size < 1 or s.max_epochs < 1:
        raise ValueError("batch_size and max_epochs must be >= 1")
    dtype = getattr(torch, s.dtype)
    split_rng, gens = member_generators(s.seed, s.n_members)
    tr, va = split_by_query(train, s.val_fraction, split_rng)
    norm = fit_normaliser(train.X[tr], train.Y[tr], s.linear_in_magnitude)
    data = tuple(
        torch.as_tensor(a, dtype=dtype)
        for a in (norm.x(train.X[tr]), norm.y(train.Y[tr]), norm.x(train.X[va]), norm.y(train.Y[va]))
    )
    model = DeepEnsemble(s.n_members, s.hidden, train.X.shape[1], train.Y.shape[1], s.linear_in_magnitude).to(dtype)
    model.init_members(gens)
    model.set_normaliser(norm)
    stopper = EarlyStopping(s.n_members, s.patience, s.min_delta)
    t0 = time.perf_counter()
    if s.mode == "batched":
        epochs = [_train_stack(model, np.arange(s.n_members), gens, data, s, stopper, progress)]
    else:
        epochs = [_train_stack(model, np.array([m]), gens, data, s, stopper, progress) for m in range(s.n_members)]
    train_s = time.perf_counter() - t0
    report = {
        "mode": s.mode,
        "train_s": train_s,
        "epochs_run": epochs,
        "best_epoch": stopper.best_epoch.tolist(),
        "best_val_mse_normalised": stopper.best.tolist(),
        "stopped_early": stopper.stopped.tolist(),
        "n_train_rows": int(tr.size),
        "n_val_rows": int(va.size),
        "val_queries": np.unique(train.query[va]).tolist(),
        "threads": torch.get_num_threads(),
    }
    model.metadata = {  # type: ignore[attr-defined]
        "inputs": train.meta.get("inputs"),
        "input_units": train.meta.get("input_units"),
        "outputs": train.meta.get("outputs"),
        "output_units": "micrometres, 0-peak 1X amplitude (variance: micrometres^2)",
        "training": {"settings": s.to_dict(), "report": report, "optimiser": "Adam", "loss": "MSE (normalised)"},
        "dataset": dataset_record(train),
        **(metadata or {}),
    }
    return model.eval(), report
