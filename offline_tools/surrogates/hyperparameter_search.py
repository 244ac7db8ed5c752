"""Hyperparameter search of the deep ensemble, as in the seed, resumable.

Stage 1: one network (M = 1) for every hidden layers x width x batch size of the grid;
stage 2: ensemble sizes with the best stage-1 architecture. Lowest test RMSE wins (the seed's
rule; the RMSE over both outputs, micrometres). Every finished configuration is appended to a
JSON-lines file at once (`offline_tools.common`: flushed and fsynced), and a restart skips the configurations whose
record is there with the same settings, so an interrupted search loses at most one training.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..common import append_record, read_records
from ..physics.dataset import Dataset
from .deep_ensemble_training import TrainSettings, train_ensemble
from .evaluation import rmse

__all__ = ["Grid", "run_search", "results_table"]


@dataclass(frozen=True)
class Grid:
    """The seed's grid (defaults) or a smaller one."""

    layers: tuple[int, ...] = (2, 3, 4, 5)
    widths: tuple[int, ...] = (256, 512, 1024)
    batches: tuple[int, ...] = (256, 512, 1024)
    members: tuple[int, ...] = (5, 10, 25, 50)


def _context(base: TrainSettings, train: Dataset, test: Dataset) -> dict:
    """What must match for a stored record to count as this configuration's."""
    keep = ("lr", "max_epochs", "patience", "min_delta", "val_fraction", "linear_in_magnitude", "seed", "dtype")
    d = {k: v for k, v in base.to_dict().items() if k in keep}
    return {**d, "train": train.meta.get("name"), "n_train": len(train), "test": test.meta.get("name")}


def _run_one(train, test, s: TrainSettings, stage: str, ctx: dict) -> dict:
    t0 = time.perf_counter()
    model, rep = train_ensemble(train, s)
    mean, _ = model.predict(test.X)
    r = rmse(mean, test.Y)
    return {
        "stage": stage,
        "layers": len(s.hidden),
        "width": s.hidden[0],
        "batch": s.batch_size,
        "members": s.n_members,
        "test_rmse_um": float(np.sqrt((r**2).mean())),
        "test_rmse_q_um": r.tolist(),
        "val_mse_normalised": float(np.mean(rep["best_val_mse_normalised"])),
        "epochs": rep["epochs_run"],
        "best_epoch": rep["best_epoch"],
        "train_s": time.perf_counter() - t0,
        "context": ctx,
    }


def run_search(
    train: Dataset,
    test: Dataset,
    results: str | Path,
    grid: Grid = Grid(),
    base: TrainSettings | None = None,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Run (or resume) the two-stage search; returns a summary with the best configurations."""
    base = base or TrainSettings()
    path = Path(results)
    path.parent.mkdir(parents=True, exist_ok=True)
    ctx = _context(base, train, test)
    done = [r for r in read_records(path) if r.get("context") == ctx]

    def find(stage, L, W, B, M):
        for r in done:
            if (r["stage"], r["layers"], r["width"], r["batch"], r["members"]) == (stage, L, W, B, M):
                return r
        return None

    ran = skipped = 0

    def get(stage, L, W, B, M):
        nonlocal ran, skipped
        r = find(stage, L, W, B, M)
        if r is not None:
            skipped += 1
            return r
        s = replace(base, hidden=(W,) * L, batch_size=B, n_members=M, mode="batched")
        r = _run_one(train, test, s, stage, ctx)
        append_record(path, r)
        done.append(r)
        ran += 1
        if log is not None:
            log(f"{stage} L={L} W={W} B={B} M={M}: test RMSE {r['test_rmse_um']:.4f} um in {r['train_s']:.0f} s")
        return r

    arch = [get("architecture", L, W, B, 1) for L in grid.layers for W in grid.widths for B in grid.batches]
    best = min(arch, key=lambda r: r["test_rmse_um"])
    ens = [get("ensemble", best["layers"], best["width"], best["batch"], M) for M in grid.members]
    best_ens = min(ens, key=lambda r: r["test_rmse_um"])
    table = path.with_suffix(".md")
    table.write_text(results_table([*arch, *ens]))
    return {
        "results": str(path),
        "table": str(table),
        "ran": ran,
        "skipped": skipped,
        "best_architecture": {k: best[k] for k in ("layers", "width", "batch", "test_rmse_um")},
        "best_ensemble": {k: best_ens[k] for k in ("layers", "width", "batch", "members", "test_rmse_um")},
    }


def results_table(records: list[dict]) -> str:
    """Markdown table of search records, in grid order."""
    head = (
        "| stage | layers | width | batch | members | test RMSE q1 [um] | test RMSE q2 [um] | RMSE [um] "
        "| epochs | train [s] |"
    )
    rows = [head, "|" + "---|" * 10]
    for r in records:
        q = r["test_rmse_q_um"]
        rows.append(
            f"| {r['stage']} | {r['layers']} | {r['width']} | {r['batch']} | {r['members']} | {q[0]:.4f} | "
            f"{q[-1]:.4f} | {r['test_rmse_um']:.4f} | {max(r['epochs'])} | {r['train_s']:.1f} |"
        )
    return "\n".join(rows) + "\n"
