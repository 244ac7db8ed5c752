"""The tables of docs/rig.md, rendered from a `bench rig` JSON (its last stdout line), so the page's figures can be
checked against a run digit for digit.

    PYTHONPATH=. python docs/rig/render_tables.py docs/rig/bench_rig.json

Prints Markdown: the stage-2 posterior, the comparison, the bootstrap intervals, the cv candidates, and (when the
run had stage 3) the edge agreement, the edge scores and the tracking counts. Nothing is computed here but unit
conversions and the formatting.
"""

from __future__ import annotations

import json
import sys

ROUND = {"const": 1, "slope": 1, "const+d": 1, "slope+d": 1, "tails": 2, "slope+tails": 2, "drift": 3}
"""Which selection round each discrepancy form came in (docs/rig/cv_selection_protocol.md)."""


def _row(cells: list) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _table(head: list, rows: list[list]) -> str:
    return "\n".join([_row(head), _row(["---"] * len(head)), *(_row(r) for r in rows)])


def _f(v, nd: int = 2) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def _scores(s: dict | None, r2=None) -> list[str]:
    """MAE, RMSE, cross-talk, localisation, phase, ROC-AUC, coverage, R2pred of one score object."""
    if s is None:
        return ["-"] * 8
    return [_f(s["mae_gmm"]), _f(s["rmse_gmm"]), _f(s["crosstalk_gmm"]), _pct(s["localisation"]),
            _f(s["phase_err_deg_hi"], 1), _f(s["roc_auc"], 3), _f(s.get("coverage_95"), 3), _f(r2)]


SCORE_ROWS = ["magnitude MAE, g mm", "magnitude RMSE, g mm", "cross-talk, g mm", "localisation at 6 g mm",
              "phase error, U >= 24, deg", "ROC-AUC", "95 % coverage per disk-point",
              "R2pred, extrapolating split"]


def stage2(d: dict) -> str:
    c = d["calibration"]
    p = c["posterior"]
    rows = []
    for name, label, conv in (
        ("log10_kx_in", "log10 kx inboard, N/m", (lambda v: f"{v:.2f}")),
        ("log10_ky_in", "log10 ky inboard, N/m", (lambda v: f"{v:.2f}")),
        ("log10_kx_out", "log10 kx outboard, N/m", (lambda v: f"{v:.2f}")),
        ("log10_ky_out", "log10 ky outboard, N/m", (lambda v: f"{v:.2f}")),
        ("phase_lag_deg", "phase lag, deg", (lambda v: f"{v:.1f}")),
        ("probe1_x_m", "probe plane 1, mm", (lambda v: f"{1e3 * v:.0f}")),
        ("probe2_x_m", "probe plane 2, mm", (lambda v: f"{1e3 * v:.0f}")),
        ("probe_angle_deg", "probe pair angle, deg", (lambda v: f"{v:.1f}")),
        ("log10_tau_gmm", "tau, g mm", (lambda v: f"{10 ** v:.3g}")),
        ("log10_sigma_d_um", "sigma_d, um", (lambda v: f"{10 ** v:.3g}")),
    ):
        q = p[name]
        rows.append([label, conv(q["median"]), f"{conv(q['q025'])} - {conv(q['q975'])}"])
    head = _table(["parameter", "median", "95 % interval"], rows)
    return (f"{head}\n\nlargest R-hat {c['rhat_max']:.3f}, smallest bulk ESS {c['ess_bulk_min']:.0f}, kept-phase "
            f"acceptance {min(c['accept_keep']):.3f}-{max(c['accept_keep']):.3f}, influence misfit vs the ICM "
            f"{100 * c['influence_misfit_vs_icm']:.1f} %, sampling {c['wall_s']:.0f} s")


def comparison(d: dict) -> str:
    icm = {k[4:]: v for k, v in d.items() if k.startswith("icm_")}
    cols = [
        ("ICM", icm, d["icm_extrapolating_r2pred"]),
        ("primary (linear discrepancy)", d["primary"], d["primary_extrapolating_r2pred"]),
        ("primary, constant d", d["primary_constant_d"], None),
        ("primary, log-scale prior, median (constant d)", d["primary_logscale_median"], None),
        ("cv (inner-CV selection)", d["cv"], d["cv_extrapolating_r2pred"]),
        ("cv: two/const/mean", d["cv_selection"]["candidates"]["two/const/mean"],
         d["cv_selection"]["candidates"]["two/const/mean"]["extrapolating_r2pred"]),
        ("cv reference: affine least squares", d["cv_affine_least_squares"],
         d["cv_affine_least_squares"]["extrapolating_r2pred"]),
    ]
    per = [_scores(s, r2) for _, s, r2 in cols]
    return _table([""] + [c[0] for c in cols], [[label] + [p[i] for p in per] for i, label in enumerate(SCORE_ROWS)])


def bootstrap(d: dict, edge: bool = False) -> str:
    names = {"mae_minus_icm_gmm": "magnitude MAE, g mm", "crosstalk_minus_icm_gmm": "cross-talk, g mm",
             "phase_minus_icm_deg": "phase error (U >= 24), deg", "localisation_minus_icm": "localisation"}
    blocks = [("edge-diag", d["edge"]["bootstrap_95"])] if edge else list(d["bootstrap_95"].items())
    rows = [[variant, names[k], *(f"{v:+.2f}" for v in b[k])] for variant, b in blocks for k in names]
    return _table(["variant", "difference to the ICM", "on all 82", "2.5 %", "97.5 %"], rows)


def candidates(d: dict) -> str:
    sel = d["cv_selection"]
    rows = []
    for name, s in sel["candidates"].items():
        disc = name.split("/")[1]
        rows.append([name, ROUND[disc], *_scores(s, s["extrapolating_r2pred"])])
    rows.append(["**the rule's choice per fold (headline)**", "", *_scores(d["cv"], d["cv_extrapolating_r2pred"])])
    chosen = ", ".join(f["selected"] for f in sel["folds"])
    return (_table(["candidate (prior/discrepancy/point)", "round", "MAE", "RMSE", "cross-talk", "localisation",
                    "phase, U >= 24", "ROC-AUC", "coverage", "R2pred, extrapolating"], rows)
            + f"\n\nchosen per fold: {chosen}; extrapolating split: {sel['extrapolating_selected']}; "
              f"deployable (all labelled): {sel['deploy_selected']}")


def edge(d: dict) -> str:
    e = d["edge"]
    ag = [[label, a["conditions"], f"{a['mean_abs_diff_in_static_sd']:.3f}", f"{a['max_abs_diff_in_static_sd']:.2f}",
           f"{a['sd_ratio_mean']:.3f}", f"{a['sd_ratio_min']:.4f}", f"{a['sd_ratio_max']:.2f}"]
          for label, a in (("scored", e["agreement_scored"]), ("blind", e["agreement_blind"]))]
    out = [_table(["conditions", "n", "mean abs. diff., static sd", "max abs. diff.", "sd ratio mean", "min", "max"],
                  ag)]
    icm = {k[4:]: v for k, v in d.items() if k.startswith("icm_")}
    cols = [("ICM", icm), ("static, mixture prior, bundle's model", e["static_mixture_prior"]),
            ("static, bundle's prior and model", e["static_same_prior"]), ("edge-diag", e["scored"])]
    per = [_scores(s)[:7] for _, s in cols]
    out.append(_table([""] + [c[0] for c in cols], [[label] + [p[i] for p in per]
                                                    for i, label in enumerate(SCORE_ROWS[:7])]))
    ed = e["edge_diag"]
    out.append(f"edge-diag: {ed['diagnosed']} of {ed['frames']} frames diagnosed, {ed['outliers']} outliers, "
               f"{ed['predict_only']} predict-only, p50 {ed['p50_ms']:.2f} ms, p99 {ed['p99_ms']:.2f} ms, max "
               f"{ed['max_ms']:.1f} ms; outliers in {', '.join(e['conditions_with_outliers'])}; graph "
               f"{e['bundle']['onnx_sha256'][:6]}..., {e['bundle']['max_abs_diff_vs_committed_um']:.2g} um from the "
               f"committed one")
    t = e["tracking"]
    cols_t = ["1", "2", "3", "4", "5", "6", "never"]
    rows = []
    for key, label in (("distribution", f"all {t['changes']}"),
                       ("distribution_jump_ge_24_gmm", "with a step >= 24 g mm on a disk"),
                       ("distribution_truth_inside", f"(a) alone, all {t['changes']}"),
                       ("distribution_near_static", f"(b) alone, all {t['changes']}"),
                       ("distribution_static_truth_inside", f"the static posterior's own (a), all {t['changes']}")):
        counts = t[key]["counts"]
        rows.append([label, *(counts.get(k, "") for k in cols_t)])
    out.append(_table(["changes", "frame 1", "2", "3", "4", "5", "6", "not within the segment"], rows)
               + f"\n\nframes gated as outliers in the stream: {t['outlier_frames']} of {t['frames']}; median "
                 f"{t['distribution']['median']:g}, 90 % quantile {t['distribution']['q90']:g}")
    out.append(bootstrap(d, edge=True))
    return "\n\n".join(out)


def main() -> None:
    d = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
    parts = [("Stage 2", stage2(d)), ("The comparison", comparison(d)), ("Bootstrap", bootstrap(d)),
             ("cv candidates", candidates(d))]
    if "edge" in d:
        parts.append(("Stage 3", edge(d)))
    print("\n\n".join(f"## {title} (commit {d['commit']})\n\n{body}" for title, body in parts))


if __name__ == "__main__":
    main()
