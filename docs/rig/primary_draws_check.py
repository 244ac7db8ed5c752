"""The rig primary with K pooled stage-2 draws (x 4 linear-discrepancy draws each): its scores on the 82 conditions.

    PYTHONPATH=. python docs/rig/primary_draws_check.py STAGE2.npz K

A check of the Monte Carlo error of `bench rig --rig-draws` (docs/rig.md, "The earlier chains"); with the
bench's K (256) it gives the bench's primary to every digit, and beside it the same posteriors with the median
point rule (`median_rule`). Nothing here chooses anything; the last stdout line is one JSON object.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

from offline_tools.rig.calibration import RigCalibration, dwell_speeds
from offline_tools.rig.commands import bench_generator, diagnose_pooled, primary_models
from offline_tools.rig.dataset import load_rig_data
from offline_tools.rig.forward import RigForward
from offline_tools.rig.icm import CALIBRATION_CONDITIONS
from offline_tools.rig.model_selection import posterior_scores


def main() -> None:
    path, k = sys.argv[1], int(sys.argv[2])
    cal, _, _ = RigCalibration.load(path)
    rec = load_rig_data(None)
    fw = RigForward(dwell_speeds(rec))
    scored = [c for c in rec.conditions(labelled=True) if c not in CALIBRATION_CONDITIONS]
    rng = bench_generator(0, "primary")
    t = time.time()
    draws = cal.parameter_draws(k)
    models = primary_models([fw.influence(theta)[0] for theta, _, _ in draws], draws, rec, rng)
    posts = diagnose_pooled(models, rec, scored, rng)
    u_true = rec.condition_unbalance(scored)
    s = posterior_scores(posts, u_true)
    # the same posteriors with the median point rule (the Bayes rule for the absolute magnitude error): reported
    # beside the bench's posterior mean, never the headline (docs/rig.md, "The comparison")
    s_med = posterior_scores([dataclasses.replace(p, point="median") for p in posts], u_true)
    print(json.dumps({"stage2": path, "draws": k, "wall_s": time.time() - t,
                      **{q: v for q, v in s.items() if isinstance(v, float)},
                      "median_rule": {q: v for q, v in s_med.items() if isinstance(v, float)}}))


if __name__ == "__main__":
    main()
