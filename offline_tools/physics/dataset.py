"""Datasets of simulated 1X responses, in a portable and self-describing file format.

File format (`.npz`, numpy's zip of `.npy` arrays, readable without pickle by numpy and by
any zip + npy reader):

- `X` (n, 5) float64: magnitude [kg m], location [m], c_left [m], c_right [m], speed [rad/s];
- `Y` (n, p) float64: 0-peak 1X amplitude at each probe [micrometres];
- `Y_re`, `Y_im` (n, p) float64: the complex 1X phasor along each probe [micrometres]
  (phase relative to the imbalance at phase 0), for models that measure phase too;
- `query` (n,) int64: which run-up (parameter set) a point belongs to;
- `meta` () str: JSON with the column names and units, ranges, sampling settings, seed
  (entropy and spawn key), model name and model-file sha256, solver version, timing.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .critical_speeds import peak_response_speeds
from .design_of_experiments import DesignSettings, sample_design
from .rotor_model import INPUT_UNITS, RotorSpec
from .solver import SOLVER_VERSION, ImbalanceSolver

__all__ = ["Dataset", "STANDARD_SETS", "build_dataset", "save_dataset", "load_dataset", "set_seed"]

INPUT_NAMES = tuple(INPUT_UNITS)
FORMAT_VERSION = 1

STANDARD_SETS: dict[str, tuple[int, int]] = {
    # name: (points, spawn key) -- the spawn key makes every set's random stream independent
    "train_10k": (10_000, 0),
    "train_20k": (20_000, 1),
    "train_50k": (50_000, 2),
    "test_10k": (10_000, 3),
    "correction_10k": (10_000, 4),
}


@dataclass(frozen=True)
class Dataset:
    """Inputs X (n, 5) SI units, amplitudes Y (n, p) um, complex phasors Yc (n, p) um."""

    X: np.ndarray
    Y: np.ndarray
    Yc: np.ndarray
    query: np.ndarray
    meta: dict

    def __len__(self) -> int:
        return self.X.shape[0]


def set_seed(seed: int, spawn_key: int) -> np.random.SeedSequence:
    """The seed sequence of one dataset: independent streams for different spawn keys."""
    return np.random.SeedSequence(entropy=seed, spawn_key=(spawn_key,))


def build_dataset(
    spec: RotorSpec,
    solver: ImbalanceSolver,
    n_points: int,
    seed: int,
    spawn_key: int,
    settings: DesignSettings | None = None,
    name: str = "",
    criticals: np.ndarray | None = None,
    progress=None,
    chunk_queries: int = 200,
) -> Dataset:
    """Sample a design and simulate it with the exact solver."""
    settings = settings or DesignSettings()
    rng = np.random.default_rng(set_seed(seed, spawn_key))
    if criticals is None:
        criticals = peak_response_speeds(solver)
    t0 = time.perf_counter()
    params, speeds = sample_design(spec, n_points, criticals, rng, settings)
    q, s = speeds.shape
    Yc = np.empty((q, s, len(spec.probes)), dtype=complex)
    for a in range(0, q, chunk_queries):
        Yc[a : a + chunk_queries] = solver.response(
            params[a : a + chunk_queries], speeds[a : a + chunk_queries]
        ).complex_m
        if progress is not None:
            progress(min(chunk_queries, q - a) * s)
    elapsed = time.perf_counter() - t0
    X = np.column_stack([np.repeat(params, s, axis=0), speeds.reshape(-1)])
    Yc_um = Yc.reshape(q * s, -1) * 1e6
    meta = {
        "format_version": FORMAT_VERSION,
        "name": name,
        "inputs": list(INPUT_NAMES),
        "input_units": list(INPUT_UNITS.values()),
        "outputs": [p.name for p in spec.probes],
        "output_units": "micrometres, 0-peak 1X amplitude",
        "probe_angles_deg": [float(np.degrees(p.angle)) for p in spec.probes],
        "ranges": {k: [v.low, v.high] for k, v in spec.ranges.items()},
        "n_points": int(q * s),
        "n_queries": int(q),
        "seed": {"entropy": int(seed), "spawn_key": [int(spawn_key)]},
        "design": settings.to_dict(),
        "critical_speeds_rad_s": [float(c) for c in criticals],
        "model": {"name": spec.name, "sha256": spec.source_sha256},
        "solver_version": SOLVER_VERSION,
        "wall_time_s": elapsed,
    }
    return Dataset(X=X, Y=np.abs(Yc_um), Yc=Yc_um, query=np.repeat(np.arange(q), s), meta=meta)


def save_dataset(ds: Dataset, path: str | Path) -> Path:
    """Write `ds` to `path` (.npz); returns the path written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp, X=ds.X, Y=ds.Y, Y_re=ds.Yc.real, Y_im=ds.Yc.imag, query=ds.query, meta=np.array(json.dumps(ds.meta))
    )
    tmp.replace(path)  # never leave a half-written dataset under the real name
    return path


def load_dataset(path: str | Path) -> Dataset:
    """Read a dataset written by :func:`save_dataset`; ValueError naming the file if it is not one."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in ("X", "Y", "Y_re", "Y_im", "query", "meta")}
    except (OSError, KeyError, ValueError) as err:
        raise ValueError(f"{path} is not a readable dataset file: {err}") from err
    meta = json.loads(str(arrays["meta"]))
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: unsupported dataset format_version {meta.get('format_version')!r}")
    X = arrays["X"]
    if X.ndim != 2 or X.shape[1] != len(INPUT_NAMES) or arrays["Y"].shape[0] != X.shape[0]:
        raise ValueError(f"{path}: inconsistent array shapes X {X.shape}, Y {arrays['Y'].shape}")
    return Dataset(X=X, Y=arrays["Y"], Yc=arrays["Y_re"] + 1j * arrays["Y_im"], query=arrays["query"], meta=meta)
