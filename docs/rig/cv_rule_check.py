"""The cv procedure with a less noisy coverage constraint in its selection rule: a decision input, not a headline.

    PYTHONPATH=. python docs/rig/cv_rule_check.py docs/rig/bench_rig.json 0 1 2

The bench's rule (model_selection.select_candidate) keeps the candidates whose inner coverage is >= 0.90 and
whose inner cross-talk is <= 6 g mm, and takes the lowest inner MAE among them. Its coverage is estimated from
about 130 inner disk-points (standard error about 0.026 at 0.90), so it rejects a candidate whose coverage is
0.90 by chance about half the time. The alternative here, looked at after the bench's scores were seen (so it is
reported, never used for a headline): keep a candidate unless its inner coverage is significantly below 0.90,
one-sided at 5 % (coverage >= 0.90 - 1.645 sqrt(0.9 x 0.1 / n), n its inner disk-points). Per seed: the same
outer folds and inner tables as the bench with `--rig-seed SEED` (commands.outer_cross_validation), the alternative's
choice per fold and its outer scores; from the bench JSON, its choice on the extrapolating split and that
candidate's R2pred. Last stdout line: one JSON object.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from offline_tools.rig.commands import outer_cross_validation
from offline_tools.rig.dataset import extrapolation_split, load_rig_data
from offline_tools.rig.icm import CALIBRATION_CONDITIONS
from offline_tools.rig.model_selection import posterior_scores

KEYS = ("mae_gmm", "crosstalk_gmm", "localisation", "phase_err_deg_hi", "coverage_95")
Z_5PCT = 1.645
"""One-sided 5 % normal quantile."""


def alternative_choice(inner: dict, n_points: int) -> str:
    """The alternative rule on an inner table {candidate: [MAE, coverage, cross-talk]}."""
    floor = 0.90 - Z_5PCT * np.sqrt(0.9 * 0.1 / n_points)
    ok = [n for n, (_, cov, xt) in inner.items() if cov >= floor and xt <= 6.0]
    if not ok:
        return max(inner, key=lambda n: inner[n][1])
    return min(ok, key=lambda n: inner[n][0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bench_json")
    parser.add_argument("seeds", type=int, nargs="+")
    args = parser.parse_args()
    bench = json.loads(open(args.bench_json).read().strip().splitlines()[-1])
    rec = load_rig_data()
    labelled = rec.conditions(labelled=True)
    scored = [c for c in labelled if c not in CALIBRATION_CONDITIONS]
    u_true = rec.condition_unbalance(scored)
    out: dict = {}
    for seed in args.seeds:
        folds, cv = outer_cross_validation(rec, labelled, seed)
        posts, chosen = {}, []
        for f, per in zip(folds, cv["folds"], strict=True):
            n_points = 2 * len([c for c in labelled if c not in f and c not in CALIBRATION_CONDITIONS])
            name = alternative_choice(per["inner_mae_coverage_crosstalk"], n_points)
            chosen.append(name)
            posts.update((c, cv["candidate_posts"][name][c]) for c in f if c not in CALIBRATION_CONDITIONS)
        s = posterior_scores([posts[c] for c in scored], u_true)
        rule = posterior_scores([cv["posts"][c] for c in scored], u_true)
        out[str(seed)] = {"bench_rule": {"selected": [p["selected"] for p in cv["folds"]],
                                         **{k: rule[k] for k in KEYS}},
                          "alternative": {"selected": chosen, **{k: s[k] for k in KEYS}}}
        print(f"seed {seed}: {out[str(seed)]}", flush=True)
    train, _ = extrapolation_split(rec, labelled)
    n_x = 2 * len([c for c in train if c not in CALIBRATION_CONDITIONS])
    x_name = alternative_choice(bench["cv_selection"]["extrapolating_inner_mae_coverage_crosstalk"], n_x)
    out["extrapolating"] = {"bench_rule": bench["cv_selection"]["extrapolating_selected"],
                            "alternative": x_name,
                            "alternative_r2pred": bench["cv_selection"]["candidates"][x_name]["extrapolating_r2pred"]}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
