"""Stage 2b commands, the clearance calibration: `calibrate` (seed Exp. 2.2), `calibration-report`,
`calibration-modes` (the minor mode's log-density gap), `bench dram`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ..common import emit_json, progress
from ..physics.commands import model_arg
from ..surrogates.predictor import DEVICE_HELP, surrogate_predictor
from .likelihood import DEFAULT_CONFIG

__all__ = ["add_commands", "add_bench_args", "BENCHMARKS", "run_bench"]

BENCHMARKS = {"dram": "our DRAM vs pymcmcstat"}


def _cmd_calibration_modes(args: argparse.Namespace) -> int:
    from ..physics.rotor_model import load_model
    from ..physics.solver import ImbalanceSolver
    from ..uncertainty.experiment import load_calibrators
    from .experiment import synthetic_runup
    from .likelihood import VARIANCE_MODES, RunupLikelihood, load_calibration_config
    from .modes import mode_gap

    cfg = load_calibration_config(args.config)
    solver = ImbalanceSolver(load_model(args.model))
    predict, _, model = surrogate_predictor(args.de, args.device)
    bvs = load_calibrators(Path(args.bvs or Path(args.de) / "bvs.json"))
    modes = tuple(args.modes.split(",")) if args.modes else VARIANCE_MODES
    runs = {}
    noise_levels = [float(v) for v in args.noise.split(",")] if args.noise else cfg.noise_levels_um
    for k, noise in enumerate(noise_levels):  # the data `calibrate` with the same --noise draws
        y = synthetic_runup(
            solver,
            cfg.truth,
            cfg.speeds,
            noise,
            np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(k,))),
        )
        for j, mode in enumerate(modes):
            like = RunupLikelihood(predict, cfg.speeds, y, noise, cfg.priors, mode, bvs)
            rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(k, 100 + j)))
            runs[f"noise{noise:g}_{mode}"] = gap = mode_gap(like, rng, args.n_draws)
            print(f"noise {noise} um, {mode}: gap {gap['logp_gap']:.1f}", file=sys.stderr)
    gaps = [r["logp_gap"] for r in runs.values()]
    result = {
        "runs": runs,
        "logp_gap_min": min(gaps),
        "logp_gap_max": max(gaps),
        "all_separate": all(r["separate_minor_mode"] for r in runs.values()),
        "surrogate": str(args.de),
        "surrogate_weights_sha256": getattr(model, "metadata", {}).get("weights_sha256"),
        "config": str(args.config),
        "command": " ".join(["offline-tools", *sys.argv[1:]]),
    }
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    emit_json({k: v for k, v in result.items() if k != "runs"})
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from ..physics.rotor_model import load_model
    from ..physics.solver import ImbalanceSolver
    from ..uncertainty.experiment import load_calibrators
    from .experiment import run_experiment, with_lengths
    from .likelihood import VARIANCE_MODES, load_calibration_config

    cfg = with_lengths(load_calibration_config(args.config), args.n_burn, args.n_keep)
    spec = load_model(args.model)
    solver = ImbalanceSolver(spec)
    predict, _, model = surrogate_predictor(args.de, args.device)
    bvs = load_calibrators(Path(args.bvs or Path(args.de) / "bvs.json"))
    modes = tuple(args.modes.split(",")) if args.modes else VARIANCE_MODES
    noise = [float(v) for v in args.noise.split(",")] if args.noise else None

    def progress_factory(total, desc):
        bar, _ = progress(total, desc, "it", mininterval=1.0)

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
    emit_json({k: v for k, v in report.items() if k != "config"})
    return 0 if report.get("complete", True) else 130


def _report_figures(dirs: list[str], merged: dict, out: Path) -> list[Path]:
    """One marginal-KDE figure per noise level from the runs' saved draws (`<run>_draws.npz`)."""
    from .experiment import kde_figure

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
    from .experiment import merge_reports, report_markdown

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


def add_commands(sub) -> None:
    """Register `calibrate`, `calibration-report` and `calibration-modes`."""
    from .likelihood import VARIANCE_MODES

    c = sub.add_parser("calibrate", help="DRAM calibration of the clearances from a run-up: seed Exp. 2.2")
    model_arg(c)
    c.add_argument("--de", required=True, help="trained deep-ensemble directory")
    c.add_argument("--bvs", help="BVS calibrators (default <de>/bvs.json, written by `uq`)")
    c.add_argument("--config", default=str(DEFAULT_CONFIG), help="priors, truth, run-up, noise, sampler (TOML)")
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

    m = sub.add_parser("calibration-modes", help="log-density gap between the posterior's main and minor modes")
    model_arg(m)
    m.add_argument("--de", required=True, help="trained deep-ensemble directory")
    m.add_argument("--bvs", help="BVS calibrators (default <de>/bvs.json, written by `uq`)")
    m.add_argument("--config", default=str(DEFAULT_CONFIG), help="priors, truth, run-up, noise (TOML)")
    m.add_argument("--modes", help=f"comma-separated subset of {','.join(VARIANCE_MODES)}")
    m.add_argument("--noise", help="comma-separated noise levels in um (default: the config's), as `calibrate`")
    m.add_argument("--n-draws", type=int, default=20_000, help="uniform prior draws per basin before the local search")
    m.add_argument("--out", help="JSON file for the per-run optima")
    m.add_argument("--device", default="onnx", help=DEVICE_HELP)
    m.set_defaults(func=_cmd_calibration_modes)


def add_bench_args(b: argparse.ArgumentParser) -> None:
    """Flags of `bench dram` (`--de` and `--model` are the shared bench parser's)."""
    b.add_argument("--bvs", help="dram: BVS calibrators (default <de>/bvs.json)")
    b.add_argument("--config", default=str(DEFAULT_CONFIG), help="dram: calibration config (TOML)")
    b.add_argument("--ref-venv", default="runs/venv-pymcmcstat", help="dram: pymcmcstat environment (made if absent)")
    b.add_argument("--n-burn", type=int, default=5000, help="dram: burn-in per chain, both samplers")
    b.add_argument("--n-keep", type=int, default=5000, help="dram: kept draws per chain, both samplers")
    b.add_argument("--device", default="onnx", help="dram: our sampler's surrogate: " + DEVICE_HELP)
    b.add_argument("--keep-files", help="dram: keep the reference's problem.npz and result.npz in this directory")


def run_bench(args: argparse.Namespace) -> int:
    """`offline-tools bench dram`: our DRAM vs pymcmcstat on one posterior."""
    from ..physics.rotor_model import load_model
    from ..physics.solver import ImbalanceSolver
    from ..uncertainty.experiment import load_calibrators
    from .benchmark import run_benchmark
    from .likelihood import load_calibration_config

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
        keep_files=Path(args.keep_files) if args.keep_files else None,
    )
    emit_json(result)
    return 0
