"""Deep-ensemble surrogate: M MLPs stored as stacked weights, evaluated with one batched matmul.

Layer l holds W_l (M, in_l, out_l) and b_l (M, 1, out_l); the forward pass is
`h = act(baddbmm(b_l, h, W_l))` over all members at once, so the ensemble exports to ONE
graph (a later issue's ONNX export) with the normaliser inside:

    x_n = (x - x_mean) / x_std                     inputs in SI units (kg m, m, m, m, rad/s)
    y_m = MLP_m(x_n) * y_std + y_mean              member m's prediction, micrometres
    mean = (1/M) sum_m y_m,  var = (1/M) sum_m (y_m - mean)^2   (population variance, seed Eq. 4.2)

With `linear_in_magnitude` (structure the model declares: the 1X response is linear in the
imbalance magnitude) the MLP sees the other four inputs and its output is multiplied by
x_n[0] = m / m_scale (the normaliser's magnitude column then has x_mean = 0, x_std = m_scale), so
y = 0 exactly at magnitude 0 and the variance scales with magnitude^2; y_mean is 0 then.
Activation: ReLU between layers, none after the last one.

Saved as `model.pt` (a plain state dict: load with `torch.load(weights_only=True)`) plus
`model.json` (architecture, names/units, normaliser, training settings and report, dataset meta).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .data import Normaliser, read_saved

__all__ = ["DeepEnsemble", "save_ensemble", "load_ensemble", "FORMAT_VERSION"]

FORMAT_VERSION = 1
_NORM_KEYS = ("x_mean", "x_std", "y_mean", "y_std")


class DeepEnsemble(nn.Module):
    """M stacked MLPs with the normaliser as buffers.

    n_members : M; hidden : widths of the hidden layers, e.g. (256, 256, 256);
    n_inputs : 5 (magnitude, location, c_left, c_right, speed); n_outputs : probes (q1, q2).
    """

    def __init__(
        self,
        n_members: int,
        hidden: tuple[int, ...],
        n_inputs: int = 5,
        n_outputs: int = 2,
        linear_in_magnitude: bool = False,
    ):
        super().__init__()
        if n_members < 1 or not hidden or min(hidden) < 1:
            raise ValueError(f"need >= 1 member and >= 1 hidden layer of width >= 1, got {n_members}, {hidden}")
        self.n_members, self.hidden = int(n_members), tuple(int(h) for h in hidden)
        self.n_inputs, self.n_outputs = int(n_inputs), int(n_outputs)
        self.linear_in_magnitude = bool(linear_in_magnitude)
        sizes = [self.net_inputs, *self.hidden, self.n_outputs]
        self.weights = nn.ParameterList(
            nn.Parameter(torch.zeros(n_members, a, b)) for a, b in zip(sizes[:-1], sizes[1:], strict=True)
        )
        self.biases = nn.ParameterList(nn.Parameter(torch.zeros(n_members, 1, b)) for b in sizes[1:])
        for k, n in zip(_NORM_KEYS, (n_inputs, n_inputs, n_outputs, n_outputs), strict=True):
            self.register_buffer(k, torch.zeros(n) if "mean" in k else torch.ones(n))

    @property
    def net_inputs(self) -> int:
        """Inputs of each MLP: all 5, or the 4 besides magnitude in the linear option."""
        return self.n_inputs - 1 if self.linear_in_magnitude else self.n_inputs

    def init_members(self, generators: list[torch.Generator]) -> None:
        """PyTorch's nn.Linear default init, U(-1/sqrt(in), 1/sqrt(in)), member m drawn from generators[m]."""
        if len(generators) != self.n_members:
            raise ValueError(f"need {self.n_members} generators, got {len(generators)}")
        with torch.no_grad():
            for W, b in zip(self.weights, self.biases, strict=True):
                bound = 1.0 / math.sqrt(W.shape[1])
                for m, g in enumerate(generators):
                    W[m].copy_(torch.rand(W.shape[1:], generator=g, dtype=W.dtype) * 2 * bound - bound)
                    b[m].copy_(torch.rand(b.shape[1:], generator=g, dtype=b.dtype) * 2 * bound - bound)

    def set_normaliser(self, norm: Normaliser) -> None:
        """Store `norm`; in the linear option its magnitude column must have x_mean[0] = 0 and y_mean = 0."""
        if self.linear_in_magnitude and (norm.x_mean[0] != 0 or np.any(norm.y_mean != 0)):
            raise ValueError("linear_in_magnitude needs x_mean[0] = 0 and y_mean = 0 (pure scaling)")
        with torch.no_grad():
            for k, t in norm.tensors(self.x_mean.dtype).items():
                getattr(self, k).copy_(t)

    @property
    def normaliser(self) -> Normaliser:
        return Normaliser.from_tensors({k: getattr(self, k) for k in _NORM_KEYS})

    def forward_normalised(self, xn: torch.Tensor, weights=None, biases=None) -> torch.Tensor:
        """Normalised outputs (M', B, p) from normalised inputs xn (B, 5) or (M', B, 5).

        `weights`/`biases` default to the stored ones; the trainer passes its working stacks.
        """
        weights = self.weights if weights is None else weights
        biases = self.biases if biases is None else biases
        M = weights[0].shape[0]
        if xn.dim() == 2:
            xn = xn.expand(M, *xn.shape)
        h = xn[..., 1:] if self.linear_in_magnitude else xn
        last = len(weights) - 1
        for i, (W, b) in enumerate(zip(weights, biases, strict=True)):
            h = torch.baddbmm(b, h, W)
            if i < last:
                h = torch.relu(h)
        if self.linear_in_magnitude:
            h = h * xn[..., :1]  # column 0 is m / m_scale exactly (x_mean[0] = 0)
        return h

    def forward(self, X: torch.Tensor) -> torch.Tensor:
        """Member predictions (M, B, p) in micrometres from physical inputs X (B, 5)."""
        xn = (X - self.x_mean) / self.x_std
        return self.forward_normalised(xn) * self.y_std + self.y_mean

    @torch.no_grad()
    def predict(self, X: np.ndarray, chunk: int = 65536) -> tuple[np.ndarray, np.ndarray]:
        """Mean (n, p) micrometres and population variance over members (n, p) micrometres^2."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        if X.shape[1] != self.n_inputs:
            raise ValueError(f"X must have {self.n_inputs} columns, got shape {X.shape}")
        dtype, device = self.weights[0].dtype, self.weights[0].device  # wherever the model was moved
        means, vars_ = [], []
        for a in range(0, X.shape[0], chunk):
            y = self(torch.as_tensor(X[a : a + chunk], dtype=dtype, device=device)).double()
            means.append(y.mean(0))
            vars_.append(y.var(0, unbiased=False))
        return torch.cat(means).cpu().numpy(), torch.cat(vars_).cpu().numpy()

    @torch.no_grad()
    def predict_members(self, X: np.ndarray) -> np.ndarray:
        """Every member's prediction (M, n, p), micrometres."""
        w = self.weights[0]
        return self(torch.as_tensor(np.atleast_2d(X), dtype=w.dtype, device=w.device)).double().cpu().numpy()

    def architecture(self) -> dict:
        return {
            "n_members": self.n_members,
            "hidden": list(self.hidden),
            "n_inputs": self.n_inputs,
            "n_outputs": self.n_outputs,
            "linear_in_magnitude": self.linear_in_magnitude,
            "activation": "relu",
            "layout": "W_l (M, in, out), b_l (M, 1, out); h = relu(baddbmm(b_l, h, W_l)), no activation last",
            "dtype": str(self.weights[0].dtype).removeprefix("torch."),
            "n_parameters_per_member": sum(p[0].numel() for p in self.parameters()),
        }


def save_ensemble(model: DeepEnsemble, directory: str | Path, metadata: dict | None = None) -> Path:
    """Write `model.pt` (state dict) and `model.json` into `directory`; returns the directory."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    weights = d / "model.pt"
    torch.save(model.state_dict(), weights)
    norm = model.normaliser
    meta = {
        "format_version": FORMAT_VERSION,
        "kind": "deep_ensemble",
        "architecture": model.architecture(),
        "normaliser": {
            "x_mean": norm.x_mean.tolist(),
            "x_std": norm.x_std.tolist(),
            "y_mean": norm.y_mean.tolist(),
            "y_std": norm.y_std.tolist(),
            "rule": "x_n = (x - x_mean) / x_std; y = y_n * y_std + y_mean (tensors in model.pt)",
        },
        "weights_sha256": hashlib.sha256(weights.read_bytes()).hexdigest(),
        "torch_version": torch.__version__,
        **(metadata or {}),
    }
    (d / "model.json").write_text(json.dumps(meta, indent=2))
    return d


def load_ensemble(directory: str | Path) -> DeepEnsemble:
    """Read a directory written by :func:`save_ensemble` (weights_only=True: no pickle)."""
    d = Path(directory)
    meta, state = read_saved(d, "model.json", "model.pt", "deep-ensemble")
    if meta.get("kind") != "deep_ensemble" or meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{d}: not a deep ensemble of format {FORMAT_VERSION}")
    a = meta["architecture"]
    model = DeepEnsemble(a["n_members"], tuple(a["hidden"]), a["n_inputs"], a["n_outputs"], a["linear_in_magnitude"])
    model.to(getattr(torch, a.get("dtype", "float32")))
    model.load_state_dict(state)
    model.metadata = meta  # type: ignore[attr-defined]  # names, units, training record
    return model.eval()
