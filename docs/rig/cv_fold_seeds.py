"""How much the cv variant's headline depends on the fold draw: the same procedure on other outer folds.

    PYTHONPATH=. python docs/rig/cv_fold_seeds.py 1 2

For each seed: grouped 5-fold folds of the 85 labelled conditions and the bench's cv procedure on them,
as `bench rig --rig-seed SEED` draws them (`offline_tools.rig.commands.outer_cross_validation`,
independent of stage 2: seed 0 is the bench's draw; per fold, the inner-CV selection on the training folds
alone, every candidate scored beside it), and the scores on the 82 conditions of the procedure, of the
variant as it was (two/const/mean) and of the best and worst drift candidates. Nothing here chooses
anything. Last stdout line: one JSON object.
"""

from __future__ import annotations

import argparse
import json

from offline_tools.rig.commands import outer_cross_validation
from offline_tools.rig.dataset import load_rig_data
from offline_tools.rig.icm import CALIBRATION_CONDITIONS
from offline_tools.rig.model_selection import posterior_scores

KEYS = ("mae_gmm", "crosstalk_gmm", "localisation", "phase_err_deg_hi", "coverage_95")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seeds", type=int, nargs="+")
    args = parser.parse_args()
    rec = load_rig_data()
    labelled = rec.conditions(labelled=True)
    scored = [c for c in labelled if c not in CALIBRATION_CONDITIONS]
    u_true = rec.condition_unbalance(scored)
    out = {}
    for seed in args.seeds:
        folds, cv = outer_cross_validation(rec, labelled, seed)
        cands = {n: posterior_scores([p[c] for c in scored], u_true) for n, p in cv["candidate_posts"].items()}
        drift = sorted((n for n in cands if "/drift/" in n), key=lambda n: cands[n]["mae_gmm"])
        pick = {"procedure": posterior_scores([cv["posts"][c] for c in scored], u_true),
                "two/const/mean": cands["two/const/mean"], drift[0]: cands[drift[0]], drift[-1]: cands[drift[-1]]}
        out[str(seed)] = {"selected": [f["selected"] for f in cv["folds"]],
                          **{k: {m: v[m] for m in KEYS} for k, v in pick.items()}}
        print(f"seed {seed}: {out[str(seed)]}", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
