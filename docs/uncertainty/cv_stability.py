"""How stable is the cross-validated BVS bin count? The chosen count for 8 fold splits.

    python docs/uncertainty/cv_stability.py runs/de_default [data/six_stage_compressor]

Prints one JSON line: {"q1": [counts...], "q2": [...]} for fold seeds 0..7 (issue 14).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from offline_tools.uncertainty.calibrators import choose_bin_count
from offline_tools.uncertainty.commands import _predictions
from offline_tools.uncertainty.experiment import _positive


def main() -> None:
    de = sys.argv[1]
    data = Path(sys.argv[2] if len(sys.argv) > 2 else "data/six_stage_compressor")
    pairs, outputs = _predictions(de, data / "correction_10k.npz", data / "test_10k.npz")
    (ds, (y, mu, var)), _ = pairs
    out = {}
    for j, name in enumerate(outputs):
        c = (y[:, j], mu[:, j], _positive(var[:, j]))
        out[name] = [choose_bin_count(c, groups=ds.query, rng=np.random.default_rng(seed)).chosen for seed in range(8)]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
