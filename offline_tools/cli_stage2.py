"""`offline-tools uq`, `bench uq` and `calibrate`: the offline calibration stage's commands.

Kept apart from cli.py's surrogate commands; cli.py registers them with :func:`add_parsers`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

__all__ = ["add_parsers", "add_bench_args", "bench_uq", "bench_dram", "bench_bundle", "surrogate_predictor"]

DEFAULT_DATA = Path("data/six_stage_compressor")


DEVICE_HELP = "where the ensemble runs: onnx (onnxruntime, 1 CPU thread; default) or a torch device (cpu, cuda)"


def surrogate_predictor(de_dir: str | Path, device: str = "onnx", threads: int = 1):
    """(predict, output names, model): predict(X) -> (mean um, var um^2) of the trained ensemble
    in `de_dir`, through its ONNX graph in onnxruntime (`device="onnx"`, what the edge runs) or
    through torch on a torch device ("cpu", "cuda", "cuda:1", ...: a GPU makes the samplers'
    batched likelihood cheap); `threads` CPU threads either way."""
    import torch

    from .deep_ensemble import load_ensemble
    from .onnx_export import ensemble_session

    dev = None
    if device != "onnx":  # check the device before loading anything
        try:
            dev = torch.device(device)
        except RuntimeError as err:
            raise ValueError(f"--device: {err} (use onnx, cpu or cuda[:N])") from err
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"--device {device}: this torch build or machine has no CUDA device")
    model = load_ensemble(de_dir)
    outputs = list(getattr(model, "metadata", {}).get("outputs", ["q1", "q2"]))
    if dev is not None:
        if dev.type == "cpu":
            torch.set_num_threads(threads)
        return model.to(dev).predict, outputs, model
    sess, _ = ensemble_session(model, outputs, threads)

    def predict(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean, var = sess.run(["mean", "var"], {"x": np.asarray(X, dtype=np.float32)})
        return mean.astype(np.float64), var.astype(np.float64)

    return predict, outputs, model


def _predictions(de_dir, corr_path, test_path):
    from .dataset import load_dataset

    predict, outputs, _ = surrogate_predictor(de_dir, threads=2)
    out = []
    for path in (corr_path, test_path):
        ds = load_dataset(path)
        mu, var = predict(ds.X)
        out.append((ds, (ds.Y, mu, var)))
    return out, outputs


def _cmd_uq(args: argparse.Namespace) -> int:
    from .uq_experiment import evaluate, save_calibrators, write_figures

    pairs, outputs = _predictions(args.de, args.correction, args.test)
    (corr_ds, corr), (test_ds, test) = pairs
    report, cals, sweeps = evaluate(corr, test, outputs, eval_bins=args.eval_bins, max_bins=args.max_bins)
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
    print(json.dumps(report))
    return 0


def _cmd_bench_uq(args: argparse.Namespace) -> int:
    from .uq_experiment import evaluate

    pairs, outputs = _predictions(args.de, args.correction, args.test)
    (_, corr), (_, test) = pairs
    report, _, _ = evaluate(corr, test, outputs, eval_bins=args.eval_bins, max_bins=args.max_bins)
    flat: dict = {}
    for name, r in report["outputs"].items():
        flat[f"ence_raw_{name}"] = r["ence"]["raw"]
        flat[f"ence_bvs_{name}"] = r["ence"]["bvs"]
        flat[f"zve_raw_{name}"] = r["zve"]["raw"]
        flat[f"zve_bvs_{name}"] = r["zve"]["bvs"]
        flat[f"bins_{name}"] = r["bins"]
        flat[f"rmse_{name}_um"] = r["rmse_um"]
    flat["bvs_lowers_both_for_all_outputs"] = all(
        r["ence"]["bvs"] < r["ence"]["raw"] and r["zve"]["bvs"] < r["zve"]["raw"] for r in report["outputs"].values()
    )
    print(json.dumps(flat))
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .calibration import VARIANCE_MODES, load_calibration_config
    from .calibration_experiment import run_experiment, with_lengths
    from .rotor_model import load_model
    from .solver import ImbalanceSolver
    from .uq_experiment import load_calibrators

    cfg = with_lengths(load_calibration_config(args.config), args.n_burn, args.n_keep)
    spec = load_model(args.model)
    solver = ImbalanceSolver(spec)
    predict, _, model = surrogate_predictor(args.de, args.device)
    bvs = load_calibrators(Path(args.bvs or Path(args.de) / "bvs.json"))
    modes = tuple(args.modes.split(",")) if args.modes else VARIANCE_MODES
    noise = [float(v) for v in args.noise.split(",")] if args.noise else None

    def progress_factory(total, desc):
        bar = tqdm(total=total, desc=desc, unit="it", file=sys.stderr, mininterval=1.0)

        def update(n, info):
            bar.update(n)
            bar.set_postfix_str("acc " + " ".join(f"{a:.2f}" for a in info["acc"]))

        return bar, update

    meta = {
        "surrogate": str(args.de),
        "surrogate_weights_sha256": getattr(model, "metadata", {}).get("weights_sha256"),
        "surrogate_device": args.device,
        "bvs_file": str(args.bvs or Path(args.de) / "bvs.json"),
        "model": {"name": spec.name, "sha256": spec.source_sha256},
        "config": str(args.config),
        "command": " ".join(["offline-tools", *sys.argv[1:]]),
    }
    report = run_experiment(
        spec,
        solver,
        predict,
        bvs,
        cfg,
        Path(args.out),
        modes=modes,
        noise_levels=noise,
        meta=meta,
        progress_factory=progress_factory,
        log=lambda m: print(m, file=sys.stderr),
    )
    print(json.dumps({k: v for k, v in report.items() if k != "config"}))
    return 0 if report.get("complete", True) else 130


def _report_figures(dirs: list[str], merged: dict, out: Path) -> list[Path]:
    """One marginal-KDE figure per noise level from the runs' saved draws (`<run>_draws.npz`)."""
    from .calibration_experiment import kde_figure

    groups: dict[str, dict[str, np.ndarray]] = {}
    for d in dirs:
        for path in sorted(Path(d).glob("*_draws.npz")):
            noise, mode = path.name.removesuffix("_draws.npz").rsplit("_", 1)
            draws = np.load(path)["draws"]
            groups.setdefault(noise, {})[mode] = draws.reshape(-1, draws.shape[-1]).astype(float)
    if not groups:
        raise ValueError(f"no saved draws (*_draws.npz) in {', '.join(dirs)}")
    out.mkdir(parents=True, exist_ok=True)
    truth = np.asarray(merged["config"]["truth"])
    return [
        kde_figure(
            out / f"posterior_{noise}.png",
            runs,
            truth,
            f"marginal posteriors, {noise.replace('noise', 'sensor noise ')} um",
        )
        for noise, runs in groups.items()
    ]


def _cmd_calibration_report(args: argparse.Namespace) -> int:
    from .calibration_experiment import merge_reports, report_markdown

    reports = []
    for d in args.runs:
        path = Path(d) / "report.json"
        try:
            rep = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"{path}: not a calibration report: {err}") from err
        for name, run in rep.get("runs", {}).items():  # per-chain figures from the run's own result JSON
            result = Path(d) / f"{name}.json"
            if "convergence" not in run and result.is_file():
                run["convergence"] = json.loads(result.read_text()).get("convergence")
        reports.append(rep)
    merged = merge_reports(reports)
    text = report_markdown(merged)
    if args.figures:
        figs = _report_figures(args.runs, merged, Path(args.figures))
        print("\n".join(f"wrote {f}" for f in figs), file=sys.stderr)
    if args.out:
        Path(args.out).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


def add_parsers(sub, model_arg) -> None:
    """Register `uq`, `calibrate` (and the `bench uq` flags are added by cli.py)."""
    from .calibration import VARIANCE_MODES

    u = sub.add_parser("uq", help="validate and correct the surrogate variance (ENCE, ZVE, BVS): seed Exp. 2.1")
    _uq_args(u)
    u.add_argument("--out", default="docs/uncertainty", help="directory for figures and uq_report.json")
    u.add_argument("--bvs-out", help="where to write the fitted calibrators (default <de>/bvs.json)")
    u.set_defaults(func=_cmd_uq)

    c = sub.add_parser("calibrate", help="DRAM calibration of the clearances from a run-up: seed Exp. 2.2")
    model_arg(c)
    c.add_argument("--de", required=True, help="trained deep-ensemble directory")
    c.add_argument("--bvs", help="BVS calibrators (default <de>/bvs.json, written by `uq`)")
    default_cfg = Path(__file__).parent / "configs" / "six_stage_compressor_calibration.toml"
    c.add_argument("--config", default=str(default_cfg), help="priors, truth, run-up, noise, sampler (TOML)")
    c.add_argument("--out", default="docs/calibration", help="directory for the result JSONs and figures")
    c.add_argument("--modes", help=f"comma-separated subset of {','.join(VARIANCE_MODES)}")
    c.add_argument("--noise", help="comma-separated noise levels in um (default: the config's)")
    c.add_argument("--n-burn", type=int, help="override the burn-in length")
    c.add_argument("--n-keep", type=int, help="override the kept chain length")
    c.add_argument("--device", default="onnx", help=DEVICE_HELP)
    c.set_defaults(func=_cmd_calibrate)

    r = sub.add_parser("calibration-report", help="merge `calibrate` output directories into one Markdown report")
    r.add_argument("runs", nargs="+", help="directories written by `offline-tools calibrate` (each has report.json)")
    r.add_argument("--out", help="Markdown file to write (default: stdout)")
    r.add_argument("--figures", help="also draw one marginal-KDE figure per noise level into this directory")
    r.set_defaults(func=_cmd_calibration_report)


def _uq_args(p) -> None:
    p.add_argument("--de", required=True, help="trained deep-ensemble directory")
    p.add_argument("--correction", default=str(DEFAULT_DATA / "correction_10k.npz"), help="correction set")
    p.add_argument("--test", default=str(DEFAULT_DATA / "test_10k.npz"), help="test set")
    p.add_argument("--eval-bins", type=int, default=40, help="validation bins (default 40)")
    p.add_argument("--max-bins", type=int, default=40, help="largest BVS bin count swept (default 40)")


def bench_uq(args: argparse.Namespace) -> int:
    """Entry for `offline-tools bench uq` (cli.py dispatches here)."""
    if not args.de:
        raise ValueError("bench uq needs --de (a trained deep-ensemble directory)")
    if not args.test:  # `bench --test` is shared with the surrogate benchmark, default None there
        args.test = str(DEFAULT_DATA / "test_10k.npz")
    return _cmd_bench_uq(args)


def bench_dram(args: argparse.Namespace) -> int:
    """Entry for `offline-tools bench dram`: our DRAM vs pymcmcstat on one posterior."""
    from .bench_dram import run_benchmark
    from .calibration import load_calibration_config
    from .rotor_model import load_model
    from .solver import ImbalanceSolver
    from .uq_experiment import load_calibrators

    if not args.de:
        raise ValueError("bench dram needs --de (a trained deep-ensemble directory)")
    spec = load_model(args.model)
    predict, _, model = surrogate_predictor(args.de, args.device)
    bvs = load_calibrators(Path(args.bvs or Path(args.de) / "bvs.json"))
    cfg = load_calibration_config(args.config)
    result = run_benchmark(
        spec,
        ImbalanceSolver(spec),
        predict,
        model,
        bvs,
        cfg,
        Path(args.ref_venv),
        n_burn=args.n_burn,
        n_keep=args.n_keep,
        log=lambda m: print(m, file=sys.stderr),
        device=args.device,
    )
    print(json.dumps(result))
    return 0


def bench_bundle(args: argparse.Namespace) -> int:
    """Entry for `offline-tools bench bundle`: measure candidate ensembles, pick the default."""
    from .bundle_selection import choose, evaluate_candidate, int8_table, markdown_table
    from .dataset import load_dataset

    if not args.candidates:
        raise ValueError("bench bundle needs --candidates DIR[,DIR...] (trained ensembles with bvs.json)")
    test = load_dataset(Path(args.test or DEFAULT_DATA / "test_10k.npz"))
    rows = []
    for d in args.candidates.split(","):
        print(f"measuring {d}", file=sys.stderr)
        rows.append(evaluate_candidate(d, test, repeats=args.latency_repeats, int8=args.int8))
    chosen = choose(rows, max_bytes=int(args.max_onnx_mb * 1e6), max_latency_ms=args.max_latency_ms)
    outputs = [k.removeprefix("rmse_").removesuffix("_um") for k in rows[0] if k.startswith("rmse_")]
    if args.table:
        text = markdown_table(rows, outputs, chosen["candidate"])
        if args.int8:
            text += "\n" + int8_table(rows, outputs)
        Path(args.table).write_text(text)
    print(json.dumps({"chosen": chosen["candidate"], "candidates": rows}))
    return 0


def add_bench_args(b) -> None:
    """Flags `bench uq` and `bench dram` need (the `bench` parser is shared by all benchmarks; its
    `--test` comes from the surrogate benchmark's data options)."""
    b.add_argument("--de", help="uq, dram: trained deep-ensemble directory")
    b.add_argument("--bvs", help="dram: BVS calibrators (default <de>/bvs.json)")
    b.add_argument("--correction", default=str(DEFAULT_DATA / "correction_10k.npz"), help="uq: correction set")
    b.add_argument("--eval-bins", type=int, default=40, help="uq: validation bins")
    b.add_argument("--max-bins", type=int, default=40, help="uq: largest BVS bin count swept")
    default_cfg = Path(__file__).parent / "configs" / "six_stage_compressor_calibration.toml"
    b.add_argument("--config", default=str(default_cfg), help="dram: calibration config (TOML)")
    b.add_argument("--ref-venv", default="runs/venv-pymcmcstat", help="dram: pymcmcstat environment (made if absent)")
    b.add_argument("--n-burn", type=int, default=5000, help="dram: burn-in per chain, both samplers")
    b.add_argument("--n-keep", type=int, default=5000, help="dram: kept draws per chain, both samplers")
    b.add_argument("--device", default="onnx", help="dram: our sampler's surrogate: " + DEVICE_HELP)
    b.add_argument("--candidates", help="bundle: comma-separated deep-ensemble directories (each with bvs.json)")
    b.add_argument("--latency-repeats", type=int, default=2000, help="bundle: timed onnxruntime calls per batch size")
    b.add_argument("--max-onnx-mb", type=float, default=5.0, help="bundle: largest ensemble.onnx allowed, MB")
    b.add_argument("--max-latency-ms", type=float, default=5.0, help="bundle: slowest filter-batch call allowed, ms")
    b.add_argument("--table", help="bundle: also write the Markdown selection table here")
    b.add_argument("--int8", action="store_true", help="bundle: also measure an int8 (dynamic) quantised graph")
