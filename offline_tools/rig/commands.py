"""Rig commands: `rig-sensitivity`, `rig-table`, `rig-replay` and `bench rig` (ICM vs the Bayesian estimators).

`bench rig` runs, in order: the ICM comparator on the 82 scored conditions; the stage-2 DRAM
calibration of the physics model on BASE + A007 + A015; the primary estimator from it; the grouped
5-fold cross-validated data-driven variant (per fold, the candidate model chosen by an inner CV on the
training folds alone, model_selection.py, and every candidate's scores beside it); the
magnitude-extrapolating split (the same selection on its training set); cluster-bootstrap
intervals of the differences to the ICM; (with --blind-out) the blind predictions of the
deployable model fitted on all labelled conditions; and stage 3 (stage3.py, the `edge` object): the
rig bundle from this run's stage 2, `edge-diag` on replays of every scored and blind condition against
the static posterior of the same model, and the tracking stream. Its last stdout line is one JSON object.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
from pathlib import Path

import numpy as np

from ..common import emit_json, log

__all__ = ["add_commands", "add_bench_args", "BENCHMARKS", "run_bench"]

LINEAR_DISCREPANCY_DRAWS = 4
"""Draws of the primary's linear discrepancy E_s per stage-2 draw (256 x 4 = 1024 pooled models; the protocol's)."""
MIXTURE_SAMPLES_PER_MODEL = 8
"""Samples of each pooled model's posterior for a condition's intervals (at least 4000 in all)."""
STREAMS = {"primary": 8, "constant_d": 10, "cv": 11, "extrapolating": 12, "logscale": 13, "bootstrap": 14,
           "blind": 15, "stage3": 16}
"""Generator keys after stage 2: each consumer draws from default_rng([seed, 18, key]), so no figure depends on
the stage-2 chain's accept/reject path, only on its result (docs/rig/headline_protocol.md). Keys 0-6 are the inner
cross-validations' (model_selection.select_candidate)."""
BENCHMARKS = {"rig": "RK-4 rig: ICM vs the calibrated Bayesian estimators (primary, cross-validated)"}


def bench_generator(seed: int, name: str) -> np.random.Generator:
    """The generator of one consumer after stage 2 (STREAMS), as `bench rig --rig-seed seed` draws it."""
    return np.random.default_rng([seed, 18, STREAMS[name]])


def diagnose_pooled(models: list, rec, conditions: list[str], rng: np.random.Generator) -> list:
    """Each condition's posterior pooled over `models` (one per stage-2 draw), MIXTURE_SAMPLES_PER_MODEL samples
    of each (at least 4000 in all) for its intervals."""
    from .estimators import diagnose_conditions

    return diagnose_conditions(models, rec, conditions, rng, max(4000, MIXTURE_SAMPLES_PER_MODEL * len(models)))


def primary_models(H_draws: list[np.ndarray], draws: list, rec, rng: np.random.Generator) -> list:
    """The primary's pooled models: per stage-2 draw (theta, tau, sigma_d) with its influence matrices H,
    LINEAR_DISCREPANCY_DRAWS draws of the linear discrepancy (docs/rig/primary_discrepancy_protocol.md)."""
    from .estimators import linear_discrepancy_influence

    return [m for H, (_, tau, sd) in zip(H_draws, draws, strict=True)
            for m in linear_discrepancy_influence(H, rec, tau, sd, rng, LINEAR_DISCREPANCY_DRAWS)]


def _cmd_sensitivity(args: argparse.Namespace) -> int:
    from .calibration import dwell_speeds
    from .dataset import load_rig_data
    from .forward import THETA_NAMES, RigForward
    from .sensitivity import sensitivity_table

    rec = load_rig_data(args.rig_data)
    fw = RigForward(dwell_speeds(rec))
    theta = np.array([float(v) for v in args.theta.split(",")]) if args.theta else fw.nominal_theta()
    if theta.size != len(THETA_NAMES):
        raise ValueError(f"--theta needs {len(THETA_NAMES)} values {THETA_NAMES}, got {theta.size}")
    emit_json({"theta_ref": dict(zip(THETA_NAMES, theta.tolist(), strict=True)), "table": sensitivity_table(fw, theta)})
    return 0


def _cmd_table(args: argparse.Namespace) -> int:
    from ..physics.rotor_model import load_model
    from .dataset import load_rig_data
    from .edge_bundle import rig_table, stage_two
    from .forward import rig_model_path

    rec = load_rig_data(args.rig_data)
    spec = load_model(rig_model_path())
    table = rig_table(rec, stage_two(args.calibration), spec.source_sha256, spec.total_mass)
    path = table.save(args.out)
    emit_json({"out": str(path), "speeds": int(table.speeds.size), "speed_domain_rad_s": [table.speeds[0],
               table.speeds[-1]], "max_interpolation_sd_um": float(np.sqrt(table.var.max()))})
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from .dataset import load_rig_data
    from .replay import stream_frames, write_replay

    rec = load_rig_data(args.rig_data)
    conditions = [c for c in args.conditions.split(",") if c]
    known = set(rec.conditions())
    unknown = [c for c in conditions if c not in known]
    if not conditions or unknown:
        raise ValueError(f"--conditions: unknown condition ids {unknown} (the file has {len(known)})")
    frames = []
    if args.stream:  # one node, the records of all conditions in campaign order
        rows = rec.campaign_order(conditions)
        frames = stream_frames(rec, rows, node=0)
        nodes = {"0": conditions}
    else:  # one node per condition, in the order given
        if len(conditions) > 255:
            raise ValueError(f"{len(conditions)} conditions: a replay holds at most 255 nodes (use --stream)")
        for node, c in enumerate(conditions):
            frames += stream_frames(rec, rec.campaign_order([c]), node=node)
        nodes = {str(k): c for k, c in enumerate(conditions)}
    path = write_replay(args.out, frames)
    emit_json({"out": str(path), "frames": len(frames), "bytes": path.stat().st_size, "nodes": nodes})
    return 0


def _cmd_surrogate(args: argparse.Namespace) -> int:
    """Stage 1b, measured (surrogate.py): train the ensemble, fit BVS, evaluate on a test set."""
    from edge_runtime.variance_scaling import BinwiseVarianceScaler

    from ..surrogates.deep_ensemble import save_ensemble
    from ..surrogates.deep_ensemble_training import TrainSettings, train_ensemble
    from ..uncertainty.experiment import save_calibrators
    from .calibration import RigCalibration
    from .edge_bundle import SPEED_DOMAIN_RAD_S
    from .forward import RigForward
    from .surrogate import OUTPUTS, evaluate_surrogate, influence_dataset, theta_draws

    rng = np.random.default_rng(args.seed)
    cal, _, _ = RigCalibration.load(args.calibration)
    lo, hi = SPEED_DOMAIN_RAD_S
    base = RigForward(np.array([lo]))
    sets = {}
    for name, n_theta, n_speed in (("train", args.thetas, 24), ("correction", args.thetas // 5, 8),
                                   ("test", args.thetas // 5, 8)):
        fw = RigForward(np.sort(rng.uniform(lo, hi, n_speed)), base.spec, base.solver)
        sets[name] = influence_dataset(fw, theta_draws(cal, n_theta, rng), name)
    settings = TrainSettings(n_members=args.members, hidden=(args.width,) * args.layers, batch_size=args.batch,
                             max_epochs=args.max_epochs, patience=args.patience, min_delta=1e-6, seed=args.seed)
    model, report = train_ensemble(sets["train"], settings, metadata={
        "output_units": "um per g mm: real and imaginary parts of the influence matrix (variance: their square)"})
    save_ensemble(model, args.out)
    mean, var = model.predict(sets["correction"].X)
    cals = [BinwiseVarianceScaler(args.bvs_bins, o).fit(sets["correction"].Y[:, j], mean[:, j], var[:, j])
            for j, o in enumerate(OUTPUTS)]
    save_calibrators(Path(args.out) / "bvs.json", cals, {"source": "offline-tools rig-surrogate"})
    emit_json({"out": args.out, "train_rows": len(sets["train"]), "train_s": report["train_s"],
               "best_epoch": report["best_epoch"], "architecture": model.architecture(),
               **evaluate_surrogate(model, cals, sets["test"])})
    return 0


def add_commands(sub) -> None:
    """Register `rig-sensitivity`, `rig-table`, `rig-replay` and `rig-surrogate`."""
    s = sub.add_parser("rig-sensitivity", help="RK-4 rig model: one-at-a-time sensitivity of the influence matrices")
    s.add_argument("--rig-data", default=None, help="features.csv (default: the shipped copy)")
    s.add_argument("--theta", help="reference parameters, comma-separated (default: the model file's supports)")
    s.set_defaults(func=_cmd_sensitivity)
    t = sub.add_parser("rig-table", help="RK-4 rig: the calibrated model as an influence table over speed "
                       "(for `export-bundle --influence-table`)")
    t.add_argument("--calibration", required=True, help="stage 2: a `bench rig` JSON or its --rig-stage2 cache (.npz)")
    t.add_argument("--rig-data", default=None, help="features.csv (default: the shipped copy)")
    t.add_argument("--out", default="runs/rk4_rig_table.npz", help="table file (.npz)")
    t.set_defaults(func=_cmd_table)
    r = sub.add_parser("rig-replay", help="RK-4 rig: records as protocol-v2 1X summary frames, an edge-diag --replay "
                       "file")
    r.add_argument("--conditions", required=True, help="comma-separated condition ids (e.g. A003,B044)")
    r.add_argument("--stream", action="store_true", help="one node, all records in campaign (acquisition) order; "
                   "default: one node per condition")
    r.add_argument("--rig-data", default=None, help="features.csv (default: the shipped copy)")
    r.add_argument("--out", required=True, help="replay file to write")
    r.set_defaults(func=_cmd_replay)
    g = sub.add_parser("rig-surrogate", help="RK-4 rig, stage 1b (measured, not used downstream): deep ensemble over "
                       "(calibrated parameters, speed) -> influence matrix, with BVS")
    g.add_argument("--calibration", required=True, help="stage-2 cache (.npz, `bench rig --rig-stage2`): theta draws")
    g.add_argument("--out", default="runs/rk4_rig_de", help="ensemble directory (bvs.json beside it)")
    g.add_argument("--thetas", type=int, default=3000, help="training thetas (x 24 speeds); correction/test: 1/5 each")
    g.add_argument("--members", type=int, default=5)
    g.add_argument("--layers", type=int, default=3)
    g.add_argument("--width", type=int, default=64)
    g.add_argument("--max-epochs", type=int, default=300)
    g.add_argument("--batch", type=int, default=512)
    g.add_argument("--patience", type=int, default=20)
    g.add_argument("--bvs-bins", type=int, default=10)
    g.add_argument("--seed", type=int, default=0)
    g.set_defaults(func=_cmd_surrogate)


def add_bench_args(b: argparse.ArgumentParser) -> None:
    """Flags of `bench rig`."""
    b.add_argument("--rig-data", default=None, help="rig: features.csv (default: the shipped copy)")
    b.add_argument("--rig-burn", type=int, default=3000, help="rig: DRAM burn-in iterations")
    b.add_argument("--rig-keep", type=int, default=3000, help="rig: DRAM kept iterations")
    b.add_argument("--rig-chains", type=int, default=4, help="rig: DRAM chains")
    b.add_argument("--rig-starts", type=int, default=12, help="rig: Powell searches for the chains' starting points")
    b.add_argument("--rig-maxfev", type=int, default=1500, help="rig: evaluations per Powell search")
    b.add_argument("--rig-draws", type=int, default=256, help="rig: stage-2 draws the primary posterior pools")
    b.add_argument("--rig-seed", type=int, default=0, help="rig: seed of DRAM, folds, posterior draws, bootstrap")
    b.add_argument("--blind-out", help="rig: write the blind predictions CSV here")
    b.add_argument("--rig-no-edge", action="store_true", help="rig: skip stage 3 (bundle, edge-diag replays, tracking)")
    b.add_argument("--blind-edge-out", help="rig: write the edge-diag posteriors of the blind conditions (CSV) here")
    b.add_argument("--rig-stage2", help="rig: cache of the stage-2 DRAM result (.npz): read if it exists and was made "
                   "with the same settings, else computed and written there")


def _compact(inner: dict) -> dict:
    """{candidate: [inner MAE g mm, coverage, cross-talk g mm]} of an inner cross-validation's table."""
    return {n: [v["mae_gmm"], v["coverage_95"], v["crosstalk_gmm"]] for n, v in inner.items()}


def _cross_validate(args: argparse.Namespace, rec, labelled: list[str], folds: list[list[str]],
                    rng: np.random.Generator) -> dict:
    """The cv variant: per outer fold, the candidate selected by an inner CV on its training conditions alone
    (model_selection.select_candidate), and every candidate's posteriors of the fold's test conditions
    (reported, not used to choose); the affine model's plain least-squares estimates as the reference."""
    from .estimators import diagnose_conditions, least_squares_estimates
    from .icm import CALIBRATION_CONDITIONS
    from .model_selection import CANDIDATES, fit_candidate, select_candidate

    cand_posts: dict = {c.name: {} for c in CANDIDATES}
    posts, ls, per_fold = {}, {}, []
    for k, f in enumerate(folds):
        train = [c for c in labelled if c not in f]
        best, inner = select_candidate(rec, train, np.random.default_rng([args.rig_seed, 18, k]), rng)
        test = [c for c in f if c not in CALIBRATION_CONDITIONS]
        for cand in CANDIDATES:
            model = fit_candidate(rec, train, cand)
            cand_posts[cand.name].update(zip(test, diagnose_conditions(model, rec, test, rng), strict=True))
            if cand == best:
                ls.update(zip(test, least_squares_estimates(model, rec, test), strict=True))
                posts.update((c, cand_posts[cand.name][c]) for c in test)
                per_fold.append({"selected": best.name, "tau_gmm": model.prior.tau_gmm,
                                 "tau_slope": model.prior.tau_slope, "sigma_d_um": model.sigma_d_um,
                                 "inner_mae_coverage_crosstalk": _compact(inner)})
    return {"posts": posts, "least_squares": ls, "folds": per_fold, "candidate_posts": cand_posts,
            "candidates": {c.name: c for c in CANDIDATES}}


def outer_cross_validation(rec, labelled: list[str], seed: int) -> tuple[list[list[str]], dict]:
    """(outer folds, _cross_validate's result) of the cv variant as `bench rig --rig-seed seed` draws them: grouped
    5-fold folds and the posteriors from bench_generator(seed, "cv"), the inner folds from [seed, 18, k]."""
    from .dataset import grouped_folds

    rng = bench_generator(seed, "cv")
    folds = grouped_folds(labelled, 5, rng)
    return folds, _cross_validate(argparse.Namespace(rig_seed=seed), rec, labelled, folds, rng)


def _bootstrap_vs_icm(u_true, u_icm, est, call, rng: np.random.Generator) -> dict:
    """Cluster-bootstrap (1000 resamples of conditions) of an estimator's differences to the ICM:
    {statistic: [on all, 2.5 %, 97.5 %]}. est (m, 2) complex g mm; call (m, 2) bool loaded calls."""
    from .scoring import LOADED_GMM, cluster_bootstrap, crosstalk, localisation, magnitude_errors, phase_error_deg

    call_icm = np.abs(u_icm) >= LOADED_GMM
    stats = {
        "mae_minus_icm_gmm": lambda i: (
            magnitude_errors(u_true[i], est[i])[0] - magnitude_errors(u_true[i], u_icm[i])[0]
        ),
        "crosstalk_minus_icm_gmm": lambda i: crosstalk(u_true[i], est[i]) - crosstalk(u_true[i], u_icm[i]),
        "phase_minus_icm_deg": lambda i: phase_error_deg(u_true[i], est[i]) - phase_error_deg(u_true[i], u_icm[i]),
        "localisation_minus_icm": lambda i: localisation(u_true[i], call[i]) - localisation(u_true[i], call_icm[i]),
    }
    return {k: list(cluster_bootstrap(f, u_true.shape[0], rng, n_boot=1000)) for k, f in stats.items()}


def _commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True)
        return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def run_bench(args: argparse.Namespace) -> int:
    """`offline-tools bench rig`."""
    from .calibration import dwell_speeds
    from .dataset import SPEEDS, extrapolation_split, load_rig_data
    from .estimators import (
        diagnose_conditions,
        least_squares_estimates,
        physics_influence,
    )
    from .forward import THETA_NAMES, RigForward
    from .icm import CALIBRATION_CONDITIONS, fit_icm, icm_estimates
    from .model_selection import PRIORS, fit_candidate, posterior_scores, select_candidate
    from .scoring import (
        r2pred,
        score,
    )

    commit = _commit()  # the code that produced the results, read before anything runs

    def stream(name: str) -> np.random.Generator:
        return bench_generator(args.rig_seed, name)

    rec = load_rig_data(args.rig_data)
    labelled = rec.conditions(labelled=True)
    scored = [c for c in labelled if c not in CALIBRATION_CONDITIONS]
    u_true = rec.condition_unbalance(scored)
    icm = fit_icm(rec)
    u_icm = icm_estimates(icm, rec, scored)
    s_icm = score(u_true, u_icm)
    log(f"ICM: {s_icm}")

    fw = RigForward(dwell_speeds(rec))
    cal = _stage2(args, fw, rec)
    # primary: the two-component prior and posterior mean; the a-priori scale-mixture prior with the median rule
    # is scored beside it (docs/rig/cv_selection_protocol.md, amendment 1)
    draws = cal.parameter_draws(args.rig_draws)
    H_draws = [fw.influence(theta)[0] for theta, _, _ in draws]  # once per draw: three models below use them
    const_model = [physics_influence(H, rec, tau, sd) for H, (_, tau, sd) in zip(H_draws, draws, strict=True)]
    s_const = posterior_scores(diagnose_pooled(const_model, rec, scored, stream("constant_d")), u_true)
    log(f"primary, constant d (as it was): {s_const}")
    lin_rng = stream("primary")  # the primary: the discrepancy linear in the unbalance
    post_p = diagnose_pooled(primary_models(H_draws, draws, rec, lin_rng), rec, scored, lin_rng)
    s_p = posterior_scores(post_p, u_true)
    log(f"primary: {s_p}")

    folds, cv = outer_cross_validation(rec, labelled, args.rig_seed)
    posts = [cv["posts"][c] for c in scored]
    s_cv = posterior_scores(posts, u_true)
    s_ls = score(u_true, np.array([cv["least_squares"][c] for c in scored]))
    log(f"cv ({[f['selected'] for f in cv['folds']]}): {s_cv}")
    train, test = extrapolation_split(rec, labelled)
    test = [c for c in test if c not in CALIBRATION_CONDITIONS]
    u_x = rec.condition_unbalance(test)
    rng = stream("extrapolating")
    x_sel, x_inner = select_candidate(rec, train, np.random.default_rng([args.rig_seed, 18, len(folds)]), rng)
    x_r2, r2_ls = {}, None
    for name, cand in cv["candidates"].items():
        x_model = fit_candidate(rec, train, cand)
        x_r2[name] = r2pred(u_x, np.array([p.estimate for p in diagnose_conditions(x_model, rec, test, rng)]))
        r2_ls = r2pred(u_x, least_squares_estimates(x_model, rec, test))  # the same A, m for every candidate
    r2_cv = x_r2[x_sel.name]
    # the primary never sees a scored condition: its R2pred on the split's test conditions is its own posteriors'
    r2_p = r2pred(u_x, np.array([post_p[scored.index(c)].estimate for c in test]))
    r2_icm = r2pred(u_x, icm_estimates(icm, rec, test))
    cand_scores = {name: {**posterior_scores([cv["candidate_posts"][name][c] for c in scored], u_true),
                          "extrapolating_r2pred": x_r2[name]} for name in cv["candidates"]}
    alt_prior = {**PRIORS["logscale"], "point": "median"}
    alt_model = [physics_influence(H, rec, tau, sd, **alt_prior)
                 for H, (_, tau, sd) in zip(H_draws, draws, strict=True)]
    s_p_alt = posterior_scores(diagnose_pooled(alt_model, rec, scored, stream("logscale")), u_true)

    boot, rng = {}, stream("bootstrap")
    for name, ps in (("primary", post_p), ("cv", posts)):
        est = np.array([p.estimate for p in ps])
        call = np.array([p.p_loaded for p in ps]) >= 0.5
        boot[name] = _bootstrap_vs_icm(u_true, u_icm, est, call, rng)

    out = {
        "n_conditions": len(scored),
        "icm_mae_gmm": s_icm["mae_gmm"],
        "icm_rmse_gmm": s_icm["rmse_gmm"],
        "icm_crosstalk_gmm": s_icm["crosstalk_gmm"],
        "icm_localisation": s_icm["localisation"],
        "icm_phase_err_deg_hi": s_icm["phase_err_deg_hi"],
        "icm_roc_auc": s_icm["roc_auc"],
        "icm_extrapolating_r2pred": r2_icm,
        "primary": s_p,
        "primary_form": "discrepancy linear in the unbalance, E_s U (docs/rig/primary_discrepancy_protocol.md)",
        "primary_extrapolating_r2pred": r2_p,
        "primary_constant_d": s_const,
        "primary_logscale_median": s_p_alt,
        "cv": s_cv,
        "cv_extrapolating_r2pred": r2_cv,
        "cv_fold_tau_gmm": [f["tau_gmm"] for f in cv["folds"]],
        "cv_selection": {
            "rule": "inner grouped 5-fold CV on the training conditions: lowest MAE with coverage >= 0.90 and "
                    "cross-talk <= 6 g mm (docs/rig/cv_selection_protocol.md)",
            "folds": cv["folds"],
            "extrapolating_selected": x_sel.name,
            "extrapolating_inner_mae_coverage_crosstalk": _compact(x_inner),
            "deploy_selected": None,
            "deploy_inner_mae_coverage_crosstalk": None,
            "candidates": cand_scores,
        },
        "cv_affine_least_squares": {**s_ls, "extrapolating_r2pred": r2_ls},
        "bootstrap_95": boot,
        "calibration": {
            "posterior": cal.summary(),
            "sigma_e_um": cal.sigma_e_um,
            "tau_gmm": cal.tau_gmm,
            # ||H(theta median) - A_ICM||_F / ||A_ICM||_F over both speeds: how far the physics is from the trial runs
            "influence_misfit_vs_icm": float(
                np.linalg.norm(fw.influence(cal.theta_median)[0] - np.stack([icm.A[s] for s in SPEEDS]))
                / np.linalg.norm(np.stack([icm.A[s] for s in SPEEDS]))
            ),
            "sigma_d_um": cal.sigma_d_um,
            "accept_keep": cal.accept_keep.tolist(),
            "rhat_max": cal.convergence_figures()[0],
            "ess_bulk_min": cal.convergence_figures()[1],
            "theta_median": dict(zip(THETA_NAMES, cal.theta_median.tolist(), strict=True)),
            "converged": cal.convergence.get("converged"),
            "problems": cal.convergence.get("problems"),
            "wall_s": cal.wall_s,
        },
        "cv_tau_gmm_all_labelled": None,
        "commit": commit,
    }
    if args.blind_out:
        rng = stream("blind")
        d_sel, d_inner = select_candidate(rec, labelled, np.random.default_rng([args.rig_seed, 18, len(folds) + 1]),
                                          rng)
        out["cv_selection"]["deploy_inner_mae_coverage_crosstalk"] = _compact(d_inner)
        deploy = fit_candidate(rec, labelled, d_sel)
        out["cv_tau_gmm_all_labelled"] = deploy.prior.tau_gmm
        out["cv_selection"]["deploy_selected"] = d_sel.name
        blind = rec.conditions(labelled=False)
        _write_blind(Path(args.blind_out), blind, diagnose_conditions(deploy, rec, blind, rng), commit)
    if not args.rig_no_edge:
        out["edge"] = _edge(args, rec, cal, scored, u_true, u_icm, stream("stage3"), commit)
    emit_json(out)
    return 0


def _edge(args: argparse.Namespace, rec, cal, scored: list[str], u_true, u_icm, rng: np.random.Generator,
          commit: str) -> dict:
    """Stage 3 (stage3.py): the bundle from this run's stage 2, edge-diag on replays, comparison, tracking,
    and the cluster-bootstrap of the edge estimates' differences to the ICM."""
    from .edge_bundle import StageTwo
    from .edge_comparison import disk_summary
    from .stage3 import run_stage3

    rhat, ess = cal.convergence_figures()
    st = StageTwo(cal.theta_median, cal.tau_gmm, cal.sigma_d_um, cal.sigma_e_um,
                  bool(cal.convergence.get("converged", False)), rhat, ess, f"bench rig (commit {commit})")
    edge, blind, ests = run_stage3(rec, st, scored, rng, committed_bundle=Path("exported/rk4_rig"))
    if args.blind_edge_out:
        _write_blind_edge(Path(args.blind_edge_out), blind, commit, rng)
    # after everything else, so the figures before it are what they are without it
    est = np.array([e.u for e in ests])
    call = np.array([disk_summary(e)[0] for e in ests]) >= 0.5
    edge["bootstrap_95"] = _bootstrap_vs_icm(u_true, u_icm, est, call, rng)
    return edge


def _write_blind_edge(path: Path, blind: dict, commit: str, rng: np.random.Generator) -> None:
    """The edge posteriors of the blind conditions, in the blind predictions' columns (circular per-disk Gaussian:
    magnitude interval from 4000 draws, P(loaded) by the noncentral chi-square)."""
    from .edge_comparison import disk_summary

    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["condition_id", "disk", "magnitude_gmm", "angle_deg", "magnitude_q025_gmm", "magnitude_q975_gmm",
                    "p_loaded_6gmm", "frames", "commit"])
        for c, est in blind.items():
            p, _ = disk_summary(est)
            for d in range(2):
                s = np.sqrt(0.5 * (est.sd[2 * d] ** 2 + est.sd[2 * d + 1] ** 2))
                draws = np.abs(est.u[d] + s * (rng.standard_normal(4000) + 1j * rng.standard_normal(4000)))
                lo, hi = np.quantile(draws, [0.025, 0.975])
                w.writerow([c, d + 1, f"{abs(est.u[d]):.3f}", f"{np.degrees(np.angle(est.u[d])):.1f}", f"{lo:.3f}",
                            f"{hi:.3f}", f"{p[d]:.3f}", est.frames, commit])


def _stage2(args: argparse.Namespace, fw, rec):
    """The stage-2 DRAM result, on the generator default_rng(seed): from the cache `--rig-stage2` when it was
    made with these settings, else computed (and cached when `--rig-stage2` is given). Nothing after stage 2
    draws from its generator (STREAMS), so a cached result gives every later figure of the uncached run."""
    import hashlib

    from ..calibration.dram import DramSettings
    from .calibration import RigCalibration, calibrate

    settings = {"burn": args.rig_burn, "keep": args.rig_keep, "chains": args.rig_chains, "starts": args.rig_starts,
                "maxfev": args.rig_maxfev, "seed": args.rig_seed,
                "data_sha256": hashlib.sha256(Path(rec.source).read_bytes()).hexdigest()}
    cache = Path(args.rig_stage2) if args.rig_stage2 else None
    if cache is not None and cache.is_file():
        cal, saved, _ = RigCalibration.load(cache)
        if saved != settings:
            raise ValueError(f"{cache} was made with {saved}, not {settings}; remove it or pass another --rig-stage2")
        log(f"stage 2 read from {cache}")
        return cal
    dram = DramSettings(n_burn=args.rig_burn, n_keep=args.rig_keep)
    rng = np.random.default_rng(args.rig_seed)
    cal = calibrate(fw, rec, rng, dram, args.rig_chains, args.rig_starts, args.rig_maxfev)
    if cache is not None:
        cal.save(cache, settings, rng.bit_generator.state)
        log(f"stage 2 cached in {cache}")
    return cal


def _write_blind(path: Path, conditions: list[str], posts, commit: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "condition_id",
                "disk",
                "magnitude_gmm",
                "angle_deg",
                "magnitude_q025_gmm",
                "magnitude_q975_gmm",
                "p_loaded_6gmm",
                "commit",
            ]
        )
        for c, p in zip(conditions, posts, strict=True):
            iv = p.magnitude_interval()
            for d in range(2):
                m = p.estimate[d]
                w.writerow(
                    [
                        c,
                        d + 1,
                        f"{abs(m):.3f}",
                        f"{np.degrees(np.angle(m)):.1f}",
                        f"{iv[d, 0]:.3f}",
                        f"{iv[d, 1]:.3f}",
                        f"{p.p_loaded[d]:.3f}",
                        commit,
                    ]
                )
