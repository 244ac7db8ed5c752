"""Stage 2a commands, the surrogate's uncertainty: `uq` (seed Exp. 2.1) and `bench uq`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..common import emit_json

__all__ = ["add_commands", "add_bench_args", "BENCHMARKS", "run_bench", "DEFAULT_DATA"]

BENCHMARKS = {"uq": "raw vs BVS variance"}

DEFAULT_DATA = Path("data/six_stage_compressor")


def _predictions(de_dir, corr_path, test_path):
    from ..physics.dataset import load_dataset
    from ..surrogates.predictor import surrogate_predictor

    predict, outputs, _ = surrogate_predictor(de_dir, threads=2)
    out = []
    for path in (corr_path, test_path):
        ds = load_dataset(path)
        mu, var = predict(ds.X)
        out.append((ds, (ds.Y, mu, var)))
    return out, outputs


def _evaluated(args: argparse.Namespace):
    """The ensemble's predictions on the correction and test sets and Experiment 2.1's evaluation of
    them (bin counts chosen by cross-validation over whole run-ups of the correction set):
    ((corr_ds, corr), (test_ds, test), outputs, (report, calibrators, sweeps))."""
    from .experiment import evaluate

    pairs, outputs = _predictions(args.de, args.correction, args.test)
    (corr_ds, corr), (test_ds, test) = pairs
    result = evaluate(
        corr,
        test,
        outputs,
        eval_bins=args.eval_bins,
        max_bins=args.max_bins,
        corr_groups=corr_ds.query,
        test_groups=test_ds.query,
    )
    return (corr_ds, corr), (test_ds, test), outputs, result


def _cmd_uq(args: argparse.Namespace) -> int:
    from .experiment import save_calibrators, write_figures

    (corr_ds, corr), (test_ds, test), outputs, (report, cals, sweeps) = _evaluated(args)
    q = int(test_ds.query[0])
    rows = test_ds.query == q
    order = np.argsort(test_ds.X[rows, 4])
    runup = (test_ds.X[rows, 4][order], test[0][rows][order], test[1][rows][order], test[2][rows][order])
    out = Path(args.out)
    figs = write_figures(out, corr, test, report, cals, sweeps, outputs, runup=runup)
    bvs_path = Path(args.bvs_out or Path(args.de) / "bvs.json")
    save_calibrators(
        bvs_path,
        cals,
        {
            "surrogate": str(args.de),
            "correction_set": str(args.correction),
            "test_set": str(args.test),
            "eval_bins": args.eval_bins,
        },
    )
    report.update({"figures": [str(p) for p in figs], "bvs_file": str(bvs_path)})
    (out / "uq_report.json").write_text(json.dumps(report, indent=2))
    emit_json(report)
    return 0


def add_commands(sub) -> None:
    """Register `uq`."""
    u = sub.add_parser(
        "uq",
        help="validate and correct the surrogate variance (ENCE, ZVE, BVS): seed Exp. 2.1",
        description="BVS bins are chosen by 5-fold cross-validation inside the correction set (run-ups kept whole); "
        "everything is scored on the test set.",
    )
    _uq_args(u)
    u.add_argument("--out", default="docs/uncertainty", help="directory for figures and uq_report.json")
    u.add_argument("--bvs-out", help="where to write the fitted calibrators (default <de>/bvs.json)")
    u.set_defaults(func=_cmd_uq)


def _uq_args(p) -> None:
    p.add_argument("--de", required=True, help="trained deep-ensemble directory")
    p.add_argument("--correction", default=str(DEFAULT_DATA / "correction_10k.npz"), help="correction set")
    p.add_argument("--test", default=str(DEFAULT_DATA / "test_10k.npz"), help="test set")
    p.add_argument("--eval-bins", type=int, default=40, help="validation bins (default 40)")
    p.add_argument(
        "--max-bins", type=int, default=40, help="largest BVS bin count swept by cross-validation (default 40)"
    )


def add_bench_args(b: argparse.ArgumentParser) -> None:
    """Flags of `bench uq` (`--de` and `--test` are the shared bench parser's)."""
    b.add_argument("--correction", default=str(DEFAULT_DATA / "correction_10k.npz"), help="uq: correction set")
    b.add_argument("--eval-bins", type=int, default=40, help="uq: validation bins")
    b.add_argument("--max-bins", type=int, default=40, help="uq: largest BVS bin count swept")


def run_bench(args: argparse.Namespace) -> int:
    """`offline-tools bench uq`: raw vs BVS ENCE/ZVE."""
    if not args.de:
        raise ValueError("bench uq needs --de (a trained deep-ensemble directory)")
    if not args.test:  # `bench --test` is shared with the surrogate benchmark, default None there
        args.test = str(DEFAULT_DATA / "test_10k.npz")
    report = _evaluated(args)[3][0]
    flat: dict = {"bin_choice": report["bin_choice"], "points_per_bin": report["points_per_bin"]}
    for name, r in report["outputs"].items():
        flat[f"ence_raw_{name}"] = r["ence"]["raw"]
        flat[f"ence_bvs_{name}"] = r["ence"]["bvs"]
        flat[f"zve_raw_{name}"] = r["zve"]["raw"]
        flat[f"zve_bvs_{name}"] = r["zve"]["bvs"]
        flat[f"ence_isotonic_{name}"] = r["ence"]["isotonic"]
        flat[f"zve_isotonic_{name}"] = r["zve"]["isotonic"]
        flat[f"bins_{name}"] = r["bins"]
        flat[f"rmse_{name}_um"] = r["rmse_um"]
        flat[f"floor_resampled_ence_{name}"] = r["floor_resampled"]["ence_mean"]
        flat[f"floor_resampled_zve_{name}"] = r["floor_resampled"]["zve_mean"]
        flat[f"floor_runups_ence_{name}"] = r["floor_resampled_runups"]["ence_mean"]
        flat[f"floor_runups_zve_{name}"] = r["floor_resampled_runups"]["zve_mean"]
        flat[f"zvar_bins_outside_chi2_band_bvs_{name}"] = r["zvar_bins_outside_band"]["bvs"]["chi2"]
        flat[f"zvar_bins_outside_shape_band_bvs_{name}"] = r["zvar_bins_outside_band"]["bvs"]["data_shape"]
    flat["bvs_lowers_both_for_all_outputs"] = all(
        r["ence"]["bvs"] < r["ence"]["raw"] and r["zve"]["bvs"] < r["zve"]["raw"] for r in report["outputs"].values()
    )
    flat["floor_gaussian_ence"] = report["floor_gaussian"]["ence"]
    flat["floor_gaussian_zve"] = report["floor_gaussian"]["zve"]
    emit_json(flat)
    return 0
