"""A small synthetic dataset shaped like the compressor's (5 inputs, 2 outputs, run-ups), no solver needed."""

from __future__ import annotations

import numpy as np

from offline_tools.physics.dataset import Dataset


def synthetic(n_queries: int = 20, speeds: int = 20, seed: int = 0, name: str = "synthetic") -> Dataset:
    """Y = magnitude x g(location, c_left, c_right, speed), one resonance per output; micrometres."""
    rng = np.random.default_rng(seed)
    p = np.column_stack(
        [
            rng.uniform(0, 1e-3, n_queries),
            rng.uniform(0.5, 1.1, n_queries),
            rng.uniform(5e-5, 1.5e-4, n_queries),
            rng.uniform(5e-5, 1.5e-4, n_queries),
        ]
    )
    w = np.sort(rng.uniform(0, 4000, (n_queries, speeds)), axis=1)
    X = np.column_stack([np.repeat(p, speeds, axis=0), w.reshape(-1)])
    m, x, cl, cr, s = X.T
    out = []
    for c, shift in ((cl, 0.0), (cr, 300.0)):
        w0 = 1500 + shift + 5e6 * (c - 1e-4)
        g = s**2 / np.sqrt((w0**2 - s**2) ** 2 + (0.3 * w0 * s) ** 2)
        out.append(m * 5e3 * g * (1 + 0.5 * x))
    Y = np.column_stack(out)
    meta = {
        "name": name,
        "inputs": ["magnitude", "location", "c_left", "c_right", "speed"],
        "input_units": ["kg m", "m", "m", "m", "rad/s"],
        "outputs": ["q1", "q2"],
        "n_points": int(X.shape[0]),
        "n_queries": n_queries,
        "seed": {"entropy": seed},
        "model": {"name": "synthetic", "sha256": "0" * 64},
        "format_version": 1,
    }
    return Dataset(X=X, Y=Y, Yc=Y.astype(complex), query=np.repeat(np.arange(n_queries), speeds), meta=meta)
