"""The clearance-independent FE matrices of a model, stored beside its model file.

ROSS assembles the shaft-and-disk matrices (M, K, C, G) in ~10 s, most of it importing ROSS.
They depend only on the model file, so they are stored once, next to it, as
``<model>.matrices.npz`` keyed by the model file's SHA-256; the solver loads them in a few
milliseconds and paths that only need the exact solver (datasets, ``sim-sensor``) never import
ROSS. A stored file whose key does not match the model is ignored (never used for another model).
``python -m offline_tools.physics.matrix_cache [--model FILE]`` (re)writes it with ROSS;
a test checks that the shipped file equals what ROSS assembles.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .ross_model import RotorMatrices
from .rotor_model import RotorSpec, load_model

__all__ = ["matrices_path", "load_matrices", "save_matrices", "solver_matrices", "main"]

_KEYS = ("M", "K", "C", "G", "phi")


def matrices_path(spec: RotorSpec) -> Path | None:
    """Where the matrices of ``spec`` are stored (beside its model file), None without a file."""
    if not spec.source_path:
        return None
    p = Path(spec.source_path)
    return p.with_name(p.stem + ".matrices.npz")


def load_matrices(spec: RotorSpec, path: str | Path | None = None) -> RotorMatrices | None:
    """The stored matrices of ``spec``; None when there are none or they belong to another model file."""
    path = matrices_path(spec) if path is None else Path(path)
    if path is None or not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as z:
        if str(z["model_sha256"]) != spec.source_sha256:
            return None
        arrays = {k: np.array(z[k]) for k in _KEYS}
        return RotorMatrices(number_dof=int(z["number_dof"]), n_nodes=int(z["n_nodes"]), **arrays)


def save_matrices(spec: RotorSpec, matrices: RotorMatrices, path: str | Path | None = None) -> Path:
    """Store ``matrices`` of ``spec`` (compressed npz, keyed by the model file's SHA-256)."""
    path = matrices_path(spec) if path is None else Path(path)
    if path is None:
        raise ValueError(f"model {spec.name} has no file to store its matrices beside; pass a path")
    with open(path, "wb") as f:  # np.savez_compressed would append .npz to a str path
        np.savez_compressed(
            f,
            model_sha256=np.array(spec.source_sha256),
            number_dof=np.array(matrices.number_dof),
            n_nodes=np.array(matrices.n_nodes),
            **{k: getattr(matrices, k) for k in _KEYS},
        )
    return path


def solver_matrices(spec: RotorSpec) -> RotorMatrices:
    """Stored matrices when they match the model file, else assembled by ROSS (slow import)."""
    stored = load_matrices(spec)
    if stored is not None:
        return stored
    from .ross_model import rotor_matrices

    return rotor_matrices(spec)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Assemble a model's FE matrices with ROSS and store them beside it.")
    p.add_argument("--model", default=None, help="model file (default: the embedded six-stage compressor)")
    args = p.parse_args(argv)
    from .ross_model import rotor_matrices

    spec = load_model(args.model)
    print(save_matrices(spec, rotor_matrices(spec)), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
