"""Synthetic blocks for the edge runtime's tests (seeded; generator: offline_tools.online.synthetic)."""

from __future__ import annotations

import math

import numpy as np

from firmware_protocol import AccelBlock
from offline_tools.online.synthetic import synthetic_block  # numpy + firmware_protocol only


def blocks_for_truth(model, truth: np.ndarray, count: int, rng: np.random.Generator, *, start_seq: int = 0,
                     speeds: tuple[float, float] = (1000.0, 3500.0), **kw) -> list[AccelBlock]:
    """``count`` blocks whose 1X amplitudes are the bundle's prediction at ``truth`` (random phases)."""
    out = []
    for k in range(count):
        w = rng.uniform(*speeds)
        amp, _ = model.predict(truth, w)
        d = amp * np.exp(1j * rng.uniform(-math.pi, math.pi, amp.size))
        block, _ = synthetic_block(rng, w, d, seq=start_seq + k, timestamp_us=int((start_seq + k) * 8e5), **kw)
        out.append(block)
    return out
