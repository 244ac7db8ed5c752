"""Stage 3 of `bench rig`: the bundle from this run's stage 2, edge-diag on replays, the comparison, tracking.

1. The rig bundle (edge_bundle.rig_table -> bundle.influence_table.write_influence_bundle, what
   `offline-tools rig-table` + `export-bundle --influence-table` do) from the stage-2 result.
2. Per condition (the 82 scored ones and the blind ones), one node's replay through one
   `edge-diag` child process; its last record per node against the static posterior of the same
   model and prior (edge_comparison.static_gaussian), and both scored like the other estimators.
   Beside them the static posterior of the same single-theta model under the primary's mixture
   prior (posterior.condition_posterior), which the filter cannot carry (one Gaussian).
3. Tracking (tracking.py): the scored conditions' records in campaign order as one node's stream.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from ..bundle.influence_table import write_influence_bundle
from ..physics.rotor_model import load_model
from .dataset import RigRecords
from .edge_bundle import StageTwo, rig_table
from .edge_comparison import (
    EdgeEstimate,
    agreement,
    disk_summary,
    edge_estimates,
    frames_z,
    replay_conditions,
    run_edge_diag,
    static_gaussian,
)
from .forward import rig_model_path
from .model_selection import posterior_scores
from .posterior import Posterior, PriorSettings, condition_posterior
from .scoring import score
from .tracking import reconvergence, tracking_stream

__all__ = ["build_rig_bundle", "mixture_posterior", "edge_scores", "run_stage3"]


def build_rig_bundle(rec: RigRecords, st: StageTwo, out: str | Path, command: str) -> dict:
    """Write the rig bundle for stage-2 result `st` into `out`; its calibration.json."""
    spec = load_model(rig_model_path())
    table = rig_table(rec, st, spec.source_sha256, spec.total_mass)
    return write_influence_bundle(table, Path(out), "bench rig", command)


def mixture_posterior(bundle, st: StageTwo, z: np.ndarray, speeds: np.ndarray, rng: np.random.Generator) -> Posterior:
    """The static posterior of the bundle's model under the primary's mixture prior (posterior.py)."""
    from .edge_comparison import linear_model

    parts = [linear_model(bundle, float(w)) for w in speeds]
    G = np.stack([p[1] for p in parts])  # (R, 8, 4) real form
    design = G[:, 0::2, 0::2] + 1j * G[:, 1::2, 0::2]  # (R, 4, 2) complex um per g mm
    offset = np.stack([p[0][0::2] + 1j * p[0][1::2] for p in parts])
    y = z[:, 0::2] + 1j * z[:, 1::2]
    Pcc = np.asarray(bundle.config["influential_parameters"]["posterior_cov"], dtype=float)
    Gd = np.concatenate([p[2][:, 4:] for p in parts])  # the response-discrepancy columns (delta is the prior's tau)
    extra = Gd @ Pcc[4:, 4:] @ Gd.T + np.diag(np.concatenate([p[3] for p in parts]))
    prior = PriorSettings(sigma_e_um=st.sigma_e_um, tau_gmm=st.tau_gmm)
    return condition_posterior(y, design, offset, prior, rng, extra_cov=extra)


def edge_scores(u_true: np.ndarray, ests: list[EdgeEstimate]) -> dict:
    """The scoring code's figures for Gaussian posteriors (circular per disk, edge_comparison.disk_summary)."""
    summ = [disk_summary(e, u) for e, u in zip(ests, u_true, strict=True)]
    return score(u_true, np.array([e.u for e in ests]), np.array([s[0] for s in summ]),
                 np.array([s[1] for s in summ]))


def _max_difference(a, b, rng: np.random.Generator, n: int = 2000) -> float | None:
    """Largest |mean_a - mean_b| (um) of two bundles over random inputs in a's domain (None: other inputs)."""
    if a.input_names != b.input_names:
        return None
    lo = np.array([i["low"] for i in a.config["inputs"]])
    hi = np.array([i["high"] for i in a.config["inputs"]])
    X = lo + rng.random((n, lo.size)) * (hi - lo)
    return float(np.max(np.abs(a.predict(X)[0] - b.predict(X)[0])))


def run_stage3(rec: RigRecords, st: StageTwo, scored: list[str], rng: np.random.Generator,
               work: str | Path | None = None, committed_bundle: str | Path | None = None) -> tuple[dict, dict]:
    """The `edge` object of the bench JSON, the blind conditions' edge estimates {condition: EdgeEstimate}, and the
    scored conditions' edge estimates (in `scored` order)."""
    from edge_runtime.bundle import load_bundle

    tmp = tempfile.TemporaryDirectory(prefix="rig_stage3_") if work is None else None
    work = Path(tmp.name if tmp is not None else work)
    try:
        doc = build_rig_bundle(rec, st, work / "rk4_rig", "bench rig (stage 3)")
        bundle = load_bundle(work / "rk4_rig")
        blind = rec.conditions(labelled=False)
        nodes = replay_conditions(rec, scored + blind, work / "conditions.wire")
        records = run_edge_diag(work / "rk4_rig", work / "conditions.wire", work / "conditions.jsonl")
        summary = records[-1]
        edge = edge_estimates(records, nodes)
        static, mix = {}, {}
        for c in scored + blind:
            z, w = frames_z(rec, rec.campaign_order([c]))
            static[c] = static_gaussian(bundle, z, w)
            if c in scored:
                mix[c] = mixture_posterior(bundle, st, z, w, rng)
        u_true = rec.condition_unbalance(scored)
        post = [mix[c] for c in scored]
        s_mix = posterior_scores(post, u_true)  # the primary prior's point rule is the mean
        track = reconvergence(*tracking_stream(rec, scored, work / "tracking.wire", work / "tracking.jsonl",
                                               work / "rk4_rig"))
        vs_committed = None
        if committed_bundle is not None and (Path(committed_bundle) / "ensemble.onnx").is_file():
            vs_committed = _max_difference(load_bundle(committed_bundle), bundle, np.random.default_rng(1))
        out = {
            "bundle": {"onnx_sha256": doc["surrogate"]["sha256"], "max_abs_diff_vs_committed_um": vs_committed,
                       "table_speeds": doc["surrogate"]["architecture"]["table_speeds"],
                       "speed_domain_rad_s": [doc["inputs"][-1]["low"], doc["inputs"][-1]["high"]]},
            "edge_diag": {k: summary.get(k) for k in ("frames", "diagnosed", "outliers", "predict_only", "skipped",
                                                       "p50_ms", "p99_ms", "max_ms", "exit_reason")},
            "scored": edge_scores(u_true, [edge[c] for c in scored]),
            "static_same_prior": edge_scores(u_true, [static[c] for c in scored]),
            "static_mixture_prior": s_mix,
            "agreement_scored": agreement({c: edge[c] for c in scored}, {c: static[c] for c in scored}),
            "agreement_blind": agreement({c: edge[c] for c in blind}, {c: static[c] for c in blind}),
            "conditions_with_outliers": sorted(c for c in scored + blind if "outlier" in edge[c].flags),
            "tracking": track,
        }
        return out, {c: edge[c] for c in blind}, [edge[c] for c in scored]
    finally:
        if tmp is not None:
            tmp.cleanup()
