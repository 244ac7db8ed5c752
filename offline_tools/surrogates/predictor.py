"""The surrogate's predictor: one callable (mean, variance) of a trained ensemble, for the later stages.

Uncertainty validation, calibration and their benchmarks all query the ensemble through this one
factory, through onnxruntime (what the edge runs) or through torch on a chosen device.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["surrogate_predictor", "DEVICE_HELP"]

DEVICE_HELP = "where the ensemble runs: onnx (onnxruntime, 1 CPU thread; default) or a torch device (cpu, cuda)"


def surrogate_predictor(de_dir: str | Path, device: str = "onnx", threads: int = 1):
    """(predict, output names, model): predict(X) -> (mean um, var um^2) of the trained ensemble
    in `de_dir`, through its ONNX graph in onnxruntime (`device="onnx"`, what the edge runs) or
    through torch on a torch device ("cpu", "cuda", "cuda:1", ...: a GPU makes the samplers'
    batched likelihood cheap); `threads` CPU threads either way."""
    import torch

    from .deep_ensemble import load_ensemble
    from .onnx_export import ensemble_session

    dev = None
    if device != "onnx":  # check the device before loading anything
        try:
            dev = torch.device(device)
        except RuntimeError as err:
            raise ValueError(f"--device: {err} (use onnx, cpu or cuda[:N])") from err
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"--device {device}: this torch build or machine has no CUDA device")
    model = load_ensemble(de_dir)
    outputs = list(getattr(model, "metadata", {}).get("outputs", ["q1", "q2"]))
    if dev is not None:
        if dev.type == "cpu":
            torch.set_num_threads(threads)
        return model.to(dev).predict, outputs, model
    sess, _ = ensemble_session(model, outputs, threads)

    def predict(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean, var = sess.run(["mean", "var"], {"x": np.asarray(X, dtype=np.float32)})
        return mean.astype(np.float64), var.astype(np.float64)

    return predict, outputs, model
