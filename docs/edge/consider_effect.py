"""How much the consider term (the clearances' posterior carried by the Schmidt-Kalman filter) widens
the intervals: the same exact-solver frames through the edge pipeline with and without it.

    PYTHONPATH=. python docs/edge/consider_effect.py [--frames 200] [--seeds 5]

Last stdout line: one JSON object. Truth: magnitude 3e-4 kg m at 0.9 m, clearances drawn per seed
from the bundle's clearance posterior (so the consider parameters really are off their mean).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from edge_runtime.bundle import load_bundle
from edge_runtime.pipeline import Pipeline, Settings
from edge_runtime.protocol import Received
from offline_tools.online.synthetic import solver_blocks
from offline_tools.physics.rotor_model import load_model
from offline_tools.physics.solver import ImbalanceSolver


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    bundle = load_bundle()
    ip = bundle.config["influential_parameters"]
    solver = ImbalanceSolver(load_model())
    checkpoints = [10, 50, args.frames]
    rows = {True: [], False: []}
    for seed in range(args.seeds):
        rng = np.random.default_rng(seed)
        c = rng.multivariate_normal(ip["posterior_mean"], ip["posterior_cov"])
        truth = np.array([3e-4, 0.9, *c])
        blocks = solver_blocks(solver, truth, rng.uniform(800.0, 3500.0, args.frames), rng)
        for consider in (True, False):
            pipe = Pipeline(bundle, Settings(consider=consider))
            recs = [pipe.handle(Received(0, b)) for b in blocks]
            per = {}
            for k in checkpoints:
                p = recs[k - 1]["parameters"]
                per[k] = {n: {"width": p[n]["hi95"] - p[n]["lo95"],
                              "inside": p[n]["lo95"] <= truth[i] <= p[n]["hi95"]}
                          for i, n in enumerate(["magnitude", "location"])}
            # coverage over all acquired frames (after the first 10)
            cov = {n: float(np.mean([r["parameters"][n]["lo95"] <= truth[i] <= r["parameters"][n]["hi95"]
                                     for r in recs[10:]])) for i, n in enumerate(["magnitude", "location"])}
            rows[consider].append({"per": per, "coverage": cov})
    out = {"frames": args.frames, "seeds": args.seeds, "checkpoints": {}}
    for k in checkpoints:
        out["checkpoints"][k] = {}
        for n in ["magnitude", "location"]:
            w_on = np.mean([r["per"][k][n]["width"] for r in rows[True]])
            w_off = np.mean([r["per"][k][n]["width"] for r in rows[False]])
            out["checkpoints"][k][n] = {"width_with": w_on, "width_without": w_off, "ratio": w_on / w_off}
    for key, consider in (("coverage_with", True), ("coverage_without", False)):
        out[key] = {n: float(np.mean([r["coverage"][n] for r in rows[consider]])) for n in ["magnitude", "location"]}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
