"""Measuring surrogates: test RMSE (micrometres), query time, peak memory.

One query = one parameter set evaluated at the 50 speeds of a run-up (a batch of 50 rows),
timed single-threaded (`torch.set_num_threads(1)`), mean wall time over repeats after warm-up.
Peak memory is the process's peak resident set (VmHWM), reset before each measured step by
writing 5 to /proc/self/clear_refs (Linux); it includes the Python + torch baseline and whatever
the process held already, so the increase over the RSS at the start is reported too.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from ..physics.dataset import Dataset

__all__ = ["rmse", "accuracy", "query_rows", "query_time", "single_thread", "PeakMemory"]


def rmse(pred: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Root-mean-square error per output (p,), micrometres."""
    return np.sqrt(((np.asarray(pred) - np.asarray(Y)) ** 2).mean(axis=0))


def accuracy(mean: np.ndarray, test: Dataset, prefix: str) -> dict:
    """{prefix}_rmse_<output>_um and {prefix}_nrmse_<output> (RMSE / test output std)."""
    r = rmse(mean, test.Y)
    std = test.Y.std(axis=0)
    names = test.meta.get("outputs") or [f"y{k}" for k in range(test.Y.shape[1])]
    out = {}
    for k, name in enumerate(names):
        out[f"{prefix}_rmse_{name}_um"] = float(r[k])
        out[f"{prefix}_nrmse_{name}"] = float(r[k] / std[k])
    return out


def query_rows(test: Dataset, query_index: int = 0) -> np.ndarray:
    """The (50, 5) rows of one run-up of `test` (a query)."""
    q = np.unique(test.query)[query_index]
    return test.X[test.query == q]


@contextmanager
def single_thread():
    """torch on one thread inside the block (restored after)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def query_time(
    predict: Callable[[np.ndarray], object], X_query: np.ndarray, repeats: int = 50, warmup: int = 3
) -> dict:
    """Mean and min wall time (s) of `predict(X_query)`, single thread, over `repeats` after warm-up."""
    with single_thread():
        for _ in range(warmup):
            predict(X_query)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            predict(X_query)
            times.append(time.perf_counter() - t0)
    return {"mean_s": float(np.mean(times)), "min_s": float(np.min(times)), "repeats": repeats, "rows": len(X_query)}


class PeakMemory:
    """Peak RSS (bytes) of this process within a `with` block; `.peak_bytes`, `.peak_gib` after it."""

    _STATUS, _CLEAR = Path("/proc/self/status"), Path("/proc/self/clear_refs")

    def __enter__(self) -> PeakMemory:
        try:
            self._CLEAR.write_text("5")  # resets VmHWM to the current RSS
            self.method = "VmHWM after clear_refs"
        except OSError:
            self.method = "VmHWM (not resettable: process-lifetime peak)"
        self.peak_bytes = 0
        self.start_bytes = self._read("VmRSS:")
        return self

    def __exit__(self, *exc) -> None:
        self.peak_bytes = self._read("VmHWM:")

    def _read(self, key: str) -> int:
        for line in self._STATUS.read_text().splitlines():
            if line.startswith(key):
                return int(line.split()[1]) * 1024
        return 0

    @property
    def peak_gib(self) -> float:
        return self.peak_bytes / 2**30

    @property
    def increase_gib(self) -> float:
        """Peak minus the RSS at entry: what the block itself needed (memory held before excluded)."""
        return max(self.peak_bytes - self.start_bytes, 0) / 2**30
