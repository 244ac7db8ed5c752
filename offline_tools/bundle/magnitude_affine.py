"""The magnitude-affine constants of a `linear_in_magnitude` ensemble graph, read from its initializers.

A deep ensemble exported with ``linear_in_magnitude`` (``surrogates/onnx_export.py``) computes per
member y_m = (h_L(xn[:, 1:]) * s) * y_std + y_mean with s = (x_0 - x_mean_0) / x_std_0, so per
output the ensemble mean is s gbar + y_mean and the variance s^2 v, with gbar and v functions of
the other inputs only. The edge uses this to evaluate a grid of magnitudes at one location with
one network row (``edge_runtime/surrogate.py``); it needs x_mean_0, x_std_0 and y_mean exactly as
the graph holds them, which this module reads (float32 values, written as the float64 numbers
they are) and writes into ``surrogate.architecture.magnitude_affine``:

    {"input": <name of input 0>, "x_mean": x_mean_0, "x_std": x_std_0, "y_mean": [per output], "unit": "um"}

``export-bundle`` calls `magnitude_affine_from_onnx` on the graph it writes. For a bundle exported
before the key existed (the committed default bundle: its training run is not on this machine, so
it cannot be re-exported), ``python -m offline_tools.bundle.magnitude_affine exported/NAME`` adds the
key to its calibration.json, leaving ensemble.onnx untouched (its sha256 is checked first).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from edge_runtime.bundle import BundleError, sha256_of

__all__ = ["magnitude_affine_from_onnx", "add_to_bundle", "main"]


def _graph_is_linear_in_magnitude(graph) -> bool:
    """True if the graph slices xn[:, 0:1] into ``xn_mag`` and multiplies the last layer by it (onnx_export)."""
    ops = {(n.op_type, tuple(n.input), tuple(n.output)) for n in graph.node}
    sliced = ("Slice", ("xn", "zero", "one", "axis1"), ("xn_mag",)) in ops
    scaled = any(op == "Mul" and len(inp) == 2 and inp[1] == "xn_mag" and out == ("scaled",) for op, inp, out in ops)
    return sliced and scaled


def magnitude_affine_from_onnx(onnx_path: str | Path, input_names: list[str]) -> dict:
    """The ``magnitude_affine`` entry for the ONNX graph at `onnx_path`; ValueError if it is not linear in x_0.

    `input_names` are the bundle's input names in column order (the magnitude is column 0).
    """
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(onnx_path))
    if not _graph_is_linear_in_magnitude(model.graph):
        raise ValueError(f"{onnx_path}: the graph is not linear in its first input (no xn_mag slice and scaling)")
    inits = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    missing = [k for k in ("x_mean", "x_std", "y_mean") if k not in inits]
    if missing:
        raise ValueError(f"{onnx_path}: initializers {missing} not found")
    x_mean, x_std = inits["x_mean"].reshape(-1), inits["x_std"].reshape(-1)
    y_mean = inits["y_mean"].reshape(-1)
    if x_mean.size != len(input_names) or x_std.size != len(input_names):
        raise ValueError(f"{onnx_path}: x_mean/x_std have {x_mean.size}/{x_std.size} entries, "
                         f"the bundle has {len(input_names)} inputs")
    if not (np.isfinite(x_std[0]) and x_std[0] != 0):
        raise ValueError(f"{onnx_path}: x_std[0] = {x_std[0]} cannot scale the magnitude")
    return {"input": input_names[0], "x_mean": float(x_mean[0]), "x_std": float(x_std[0]),
            "y_mean": [float(v) for v in y_mean], "unit": "um"}


def add_to_bundle(directory: str | Path) -> dict:
    """Add ``magnitude_affine`` to `directory`/calibration.json from its ensemble.onnx; returns the entry.

    The ONNX file is only read (its sha256 must match calibration.json); the new JSON passes
    jsonschema and the edge's validator, and the bundle is loaded back, before this returns.
    """
    from .export import write_bundle_files  # export imports this module

    d = Path(directory)
    cal = d / "calibration.json"
    doc = json.loads(cal.read_text())
    sur = doc["surrogate"]
    onnx_path = d / sur["file"]
    if sha256_of(onnx_path) != sur["sha256"]:
        raise ValueError(f"{onnx_path}: sha256 does not match calibration.json (not this bundle's graph)")
    if sur.get("kind") != "deep_ensemble" or not sur["architecture"].get("linear_in_magnitude"):
        raise ValueError(f"{cal}: not a deep ensemble declared linear_in_magnitude")
    entry = magnitude_affine_from_onnx(onnx_path, [i["name"] for i in doc["inputs"]])
    if len(entry["y_mean"]) != len(doc["outputs"]):
        raise ValueError(f"{onnx_path}: y_mean has {len(entry['y_mean'])} entries, {len(doc['outputs'])} outputs")
    sur["architecture"]["magnitude_affine"] = entry
    write_bundle_files(d, None, doc)
    return entry


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m offline_tools.bundle.magnitude_affine",
        description="Add surrogate.architecture.magnitude_affine (read from ensemble.onnx) to a bundle's "
        "calibration.json; ensemble.onnx is left as it is.",
    )
    p.add_argument("bundle", help="bundle directory (e.g. exported/six_stage_compressor)")
    args = p.parse_args(argv)
    try:
        entry = add_to_bundle(args.bundle)
    except (ValueError, OSError, KeyError, BundleError) as err:
        print(f"magnitude_affine: error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(entry))
    return 0


if __name__ == "__main__":
    sys.exit(main())
