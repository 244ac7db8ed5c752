"""Benchmark: deep ensemble vs exact GP on one training set, evaluated on the 10k test set.

`measure_de` / `measure_gp` train one surrogate and return its figures (test RMSE in
micrometres, RMSE / test std, query time for one run-up of 50 speeds single-threaded - the
DE's through torch and through its ONNX graph in onnxruntime -, training time, peak RSS);
`run_benchmark` adds the linear-in-magnitude DE, the batched vs sequential training speed-up
(same members, same shuffles, a fixed number of epochs without early stopping so both do
identical work), and the ratios the issue's targets are stated in: `query_speedup` (DE through
torch) and `query_speedup_onnx` (DE as the edge runs it), each against the GP's exact query.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import torch

from ..physics.dataset import Dataset
from .deep_ensemble import DeepEnsemble
from .deep_ensemble_training import TrainSettings, train_ensemble
from .evaluation import PeakMemory, accuracy, query_rows, query_time, rmse
from .gaussian_process import JITTERS, GPSettings, GPSurrogate, train_gp

__all__ = ["measure_de", "measure_gp", "measure_speedup", "onnx_query_s", "run_benchmark"]


def measure_de(train: Dataset, test: Dataset, s: TrainSettings, prefix: str = "de", repeats: int = 200):
    """Train, evaluate and time one ensemble; returns (model, record)."""
    with PeakMemory() as mem:
        model, rep = train_ensemble(train, s)
    mean, var = model.predict(test.X)
    rows = query_rows(test)
    q = query_time(model.predict, rows, repeats=repeats)
    rec = {
        **accuracy(mean, test, prefix),
        f"{prefix}_query_s": q["mean_s"],
        f"{prefix}_onnx_query_s": onnx_query_s(model, rows, repeats),  # as the edge runs it
        f"{prefix}_train_s": rep["train_s"],
        f"{prefix}_peak_rss_gib": mem.peak_gib,
        f"{prefix}_peak_increase_gib": mem.increase_gib,
        f"{prefix}_epochs": rep["epochs_run"],
        f"{prefix}_mean_test_var_um2": var.mean(axis=0).tolist(),
    }
    return model, rec


def measure_gp(
    train: Dataset, test: Dataset, s: GPSettings, jitters=JITTERS, prefix: str = "gp", repeats: int = 20, log=None
) -> tuple[GPSurrogate, dict]:
    """Fit one GP per jitter, keep the lowest test RMSE (the seed's rule); returns (gp, record)."""
    tried, best, best_r = {}, None, np.inf
    total_s = 0.0
    with PeakMemory() as mem:
        for j in jitters:
            gp, meta = train_gp(train, replace(s, jitter=j))
            mean, _ = gp.predict(test.X, var=False)
            r = rmse(mean, test.Y)
            total_s += meta["train_s"]
            tried[str(j)] = {"test_rmse_q_um": r.tolist(), "train_s": meta["train_s"], "fits": meta["fits"]}
            if log is not None:
                log(f"GP jitter {j}: test RMSE {r.round(4).tolist()} um, {meta['train_s']:.0f} s")
            score = float(np.sqrt((r**2).mean()))
            if score < best_r:
                best, best_r, best_mean = gp, score, mean
            else:
                del gp
    q = query_time(best.predict, query_rows(test), repeats=repeats)
    rec = {
        **accuracy(best_mean, test, prefix),
        f"{prefix}_query_s": q["mean_s"],
        f"{prefix}_jitter": best.hypers[0]["noise"].item(),
        f"{prefix}_train_s": best.meta["train_s"],
        f"{prefix}_tuning_s": total_s,
        f"{prefix}_peak_rss_gib": mem.peak_gib,
        f"{prefix}_peak_increase_gib": mem.increase_gib,
        f"{prefix}_fit_rows": best.meta["n_fit_rows"],
        f"{prefix}_fit_subset": best.meta["settings"]["fit_subset"],
        f"{prefix}_condition_rows": best.meta["n_condition_rows"],
        f"{prefix}_memory_estimate_gib": best.meta["memory_estimate"]["needed_gib"],
        f"{prefix}_jitters": tried,
    }
    return best, rec


def onnx_query_s(model: DeepEnsemble, X_query: np.ndarray, repeats: int = 200) -> float:
    """Mean wall time (s) of one query through the ensemble's ONNX graph, onnxruntime on one thread."""
    from .onnx_export import ensemble_session

    sess, _ = ensemble_session(model, threads=1)
    x32 = X_query.astype(np.float32)
    return query_time(lambda X: sess.run(None, {"x": X}), x32, repeats=repeats)["mean_s"]


def _max_weight_diff(a: DeepEnsemble, b: DeepEnsemble) -> float:
    return max(
        float((p - q).abs().max()) for p, q in zip(a.state_dict().values(), b.state_dict().values(), strict=True)
    )


def measure_speedup(train: Dataset, s: TrainSettings, epochs: int) -> dict:
    """Batched vs sequential training time, `epochs` epochs each, no early stopping (identical work)."""
    fixed = replace(s, max_epochs=epochs, patience=10**9)
    bat, rb = train_ensemble(train, replace(fixed, mode="batched"))
    seq, rs = train_ensemble(train, replace(fixed, mode="sequential"))
    return {
        "speedup_epochs": epochs,
        "batched_train_s": rb["train_s"],
        "sequential_train_s": rs["train_s"],
        "batched_speedup": rs["train_s"] / rb["train_s"],
        "batched_vs_sequential_max_weight_diff": _max_weight_diff(bat, seq),
    }


def run_benchmark(
    train: Dataset,
    test: Dataset,
    de: TrainSettings,
    gp: GPSettings,
    jitters=JITTERS,
    speedup_epochs: int = 5,
    linear: bool = True,
    log: Callable[[str], None] | None = None,
) -> dict:
    """All figures of `offline-tools bench surrogate` (see module docstring)."""
    t0 = time.perf_counter()
    say = log or (lambda m: None)
    out: dict = {"n_train": len(train), "n_test": len(test), "torch_threads_train": torch.get_num_threads()}
    model, rec = measure_de(train, test, replace(de, linear_in_magnitude=False), "de")
    out.update(rec)
    say(f"DE: {rec['de_rmse_q1_um']:.4f} / {rec['de_rmse_q2_um']:.4f} um, {rec['de_train_s']:.0f} s")
    if linear:
        lin, rec = measure_de(train, test, replace(de, linear_in_magnitude=True), "de_linear")
        out.update(rec)
        say(f"DE linear: {rec['de_linear_rmse_q1_um']:.4f} / {rec['de_linear_rmse_q2_um']:.4f} um")
    if speedup_epochs > 0:
        out.update(measure_speedup(train, de, speedup_epochs))
        say(f"batched speed-up x{out['batched_speedup']:.2f}")
    _, rec = measure_gp(train, test, gp, jitters, log=say)
    out.update(rec)
    ratio = [out["gp_rmse_q1_um"] / out["de_rmse_q1_um"], out["gp_rmse_q2_um"] / out["de_rmse_q2_um"]]
    out["rmse_ratio_gp_over_de"] = ratio
    out["query_speedup"] = out["gp_query_s"] / out["de_query_s"]  # both through torch, one thread
    # the DE as the edge runs it (onnxruntime, one thread); the GP has no such deployment path
    out["query_speedup_onnx"] = out["gp_query_s"] / out["de_onnx_query_s"]
    out["targets_met"] = {
        "rmse_ratio_ge_2": bool(min(ratio) >= 2),
        "query_speedup_ge_1000": bool(out["query_speedup"] >= 1000),
        "onnx_query_speedup_ge_1000": bool(out["query_speedup_onnx"] >= 1000),
    }
    if linear:
        lr = [out["gp_rmse_q1_um"] / out["de_linear_rmse_q1_um"], out["gp_rmse_q2_um"] / out["de_linear_rmse_q2_um"]]
        out["rmse_ratio_gp_over_de_linear"] = lr
        out["query_speedup_linear"] = out["gp_query_s"] / out["de_linear_query_s"]
        out["targets_met"]["linear_rmse_ratio_ge_2"] = bool(min(lr) >= 2)
        out["query_speedup_linear_onnx"] = out["gp_query_s"] / out["de_linear_onnx_query_s"]
        out["targets_met"]["linear_query_speedup_ge_1000"] = bool(out["query_speedup_linear"] >= 1000)
        out["targets_met"]["linear_onnx_query_speedup_ge_1000"] = bool(out["query_speedup_linear_onnx"] >= 1000)
    out["de_settings"] = de.to_dict()
    out["gp_settings"] = gp.to_dict()
    out["wall_s"] = time.perf_counter() - t0
    return out
