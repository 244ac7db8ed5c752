"""What every surrogate shares: the normaliser, the query-wise validation split, early stopping.

The normaliser is stored *inside* each saved surrogate (plain tensors in its state dict), so a
caller always passes physical inputs and gets physical outputs (micrometres) back.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..physics.dataset import Dataset

__all__ = ["Normaliser", "split_by_query", "subset", "EarlyStopping", "read_saved"]


def read_saved(directory: Path, json_name: str, weights_name: str, what: str) -> tuple[dict, dict]:
    """(metadata, state dict) of a saved surrogate, weights read with weights_only=True (no pickle).

    ValueError naming the directory when either file is missing or unreadable.
    """
    try:
        meta = json.loads((directory / json_name).read_text())
        state = torch.load(directory / weights_name, weights_only=True, map_location="cpu")
    except (OSError, json.JSONDecodeError, RuntimeError) as err:
        raise ValueError(f"{directory} is not a readable {what} directory: {err}") from err
    return meta, state


@dataclass(frozen=True)
class Normaliser:
    """Affine standardisation of inputs and outputs: x_n = (x - x_mean) / x_std, same for y.

    x_mean, x_std : (5,) in the inputs' SI units (kg m, m, m, m, rad/s);
    y_mean, y_std : (p,) micrometres.
    """

    x_mean: np.ndarray
    x_std: np.ndarray
    y_mean: np.ndarray
    y_std: np.ndarray

    @classmethod
    def fit(cls, X: np.ndarray, Y: np.ndarray, centre_outputs: bool = True) -> Normaliser:
        """Fit on training data; `centre_outputs=False` keeps y_mean = 0 (output stays 0 where Y is 0)."""
        x_std = X.std(axis=0)
        y_std = Y.std(axis=0) if centre_outputs else np.sqrt((Y**2).mean(axis=0))
        # a constant column (e.g. one location only) must not divide by zero
        x_std = np.where(x_std > 0, x_std, 1.0)
        y_std = np.where(y_std > 0, y_std, 1.0)
        y_mean = Y.mean(axis=0) if centre_outputs else np.zeros(Y.shape[1])
        return cls(X.mean(axis=0), x_std, y_mean, y_std)

    def x(self, X: np.ndarray) -> np.ndarray:
        return (X - self.x_mean) / self.x_std

    def y(self, Y: np.ndarray) -> np.ndarray:
        return (Y - self.y_mean) / self.y_std

    def y_inverse(self, Yn: np.ndarray) -> np.ndarray:
        """Normalised outputs back to micrometres."""
        return Yn * self.y_std + self.y_mean

    def tensors(self, dtype: torch.dtype = torch.float32) -> dict[str, torch.Tensor]:
        """The four vectors as tensors, for a state dict."""
        return {k: torch.as_tensor(getattr(self, k), dtype=dtype) for k in ("x_mean", "x_std", "y_mean", "y_std")}

    @classmethod
    def from_tensors(cls, t: dict[str, torch.Tensor]) -> Normaliser:
        return cls(*(t[k].detach().double().numpy() for k in ("x_mean", "x_std", "y_mean", "y_std")))


def split_by_query(ds: Dataset, fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Row indices (train, validation): whole run-ups go to validation, never single points.

    Points of one run-up are strongly correlated, so a point-wise split would leak and make the
    validation loss (and early stopping) optimistic.
    """
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"validation fraction must lie in (0, 1), got {fraction}")
    queries = np.unique(ds.query)
    if queries.size < 2:
        raise ValueError("a query-wise validation split needs at least 2 run-ups")
    n_val = min(max(1, round(fraction * queries.size)), queries.size - 1)
    val_q = rng.choice(queries, n_val, replace=False)
    is_val = np.isin(ds.query, val_q)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def subset(ds: Dataset, rows: np.ndarray) -> Dataset:
    """The dataset restricted to `rows` (meta shared)."""
    return Dataset(X=ds.X[rows], Y=ds.Y[rows], Yc=ds.Yc[rows], query=ds.query[rows], meta=ds.meta)


class EarlyStopping:
    """Per-member early stopping: stop when the loss has not improved by `min_delta` for `patience` checks.

    Vectorised over M members; `update(losses)` returns the boolean mask of members whose loss
    improved (their current weights become the best ones) and updates `stopped`.
    """

    def __init__(self, n_members: int, patience: int = 10, min_delta: float = 1e-4):
        self.patience, self.min_delta = patience, min_delta
        self.best = np.full(n_members, np.inf)
        self.best_epoch = np.full(n_members, -1)
        self.wait = np.zeros(n_members, dtype=int)
        self.stopped = np.zeros(n_members, dtype=bool)

    def update(self, losses: np.ndarray, epoch: int, members: np.ndarray | None = None) -> np.ndarray:
        """Record `losses` of `members` (default: all) at `epoch`; returns the improved mask over `members`."""
        idx = np.arange(self.best.size) if members is None else np.asarray(members)
        losses = np.asarray(losses, dtype=float)
        improved = losses < self.best[idx] - self.min_delta
        # a non-finite loss never counts as an improvement, so a diverged member stops
        improved &= np.isfinite(losses)
        self.best[idx[improved]] = losses[improved]
        self.best_epoch[idx[improved]] = epoch
        self.wait[idx[improved]] = 0
        self.wait[idx[~improved]] += 1
        self.stopped[idx] |= self.wait[idx] >= self.patience
        return improved
