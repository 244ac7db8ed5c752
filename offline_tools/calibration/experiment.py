"""`offline-tools calibrate`: seed Experiment 2.2 on a synthetic run-up.

For each noise level and each variance configuration ("noise", "raw", "bvs") it runs DRAM
on the same observed run-up (the exact simulator at the ground truth plus Gaussian noise),
then writes per run: posterior summary (mean, std, 95 % interval), ESS and R-hat,
acceptance, wall time, iterations per second; one marginal-KDE figure per noise level with
the truth marked; and the calibration result JSON (clearance posterior mean and covariance)
that the export bundle carries.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from edge_runtime.variance_scaling import BinwiseVarianceScaler

from ..physics.rotor_model import INPUT_UNITS as UNITS
from ..physics.rotor_model import PARAMETER_NAMES, RotorSpec
from ..physics.solver import ImbalanceSolver
from .diagnostics import diagnose
from .dram import DramResult, sample
from .likelihood import VARIANCE_MODES, CalibrationConfig, Predict, RunupLikelihood

__all__ = [
    "synthetic_runup",
    "calibrate_once",
    "posterior_summary",
    "calibration_result",
    "run_experiment",
    "merge_reports",
    "report_markdown",
]


def synthetic_runup(
    solver: ImbalanceSolver, truth: np.ndarray, speeds: np.ndarray, noise_um: float, rng: np.random.Generator
) -> np.ndarray:
    """Observed amplitudes (S, P) um: the exact simulator at `truth` plus N(0, noise_um^2)."""
    amp = solver.response(truth[None, :], speeds).amplitude_um[0]
    return amp + rng.normal(scale=noise_um, size=amp.shape)


INITIAL_PROPOSAL_VAR = 0.05**2
"""Initial random-walk variance per parameter, in unit-cube coordinates (5 % of each prior width)."""


def dispersed_starts(
    like: RunupLikelihood, chains: int, rng: np.random.Generator, candidates: int = 1000, batch: int = 500
) -> np.ndarray:
    """Starting points (chains, 4) in the unit cube: per chain, the best of `candidates` points drawn
    uniformly from the middle 80 % of the prior box (candidates=1: plain uniform dispersed starts).

    Why not plain uniform starts: the run-up likelihood has a minor mode (imbalance near the
    last impeller, ~1.05 m) whose log density is >800 below the main one in every configuration
    measured (docs/calibration.md), i.e. no posterior mass, but a random walk that starts in its
    basin never leaves it. Each chain's candidates are its own draws, so the starts stay
    dispersed (and R-hat keeps its meaning within the main basin).
    """
    d = len(PARAMETER_NAMES)
    if candidates < 1:
        raise ValueError(f"start candidates must be >= 1, got {candidates}")
    x0 = np.empty((chains, d))
    for c in range(chains):
        best, best_lp = None, -np.inf
        for _ in range(1000):  # until a candidate has positive density
            for k in range(0, candidates, batch):
                u = rng.uniform(0.1, 0.9, size=(min(batch, candidates - k), d))
                lp = like(u)
                i = int(np.argmax(lp))
                if lp[i] > best_lp:
                    best, best_lp = u[i], lp[i]
            if best is not None:
                break
        if best is None:
            raise ValueError("no starting point with positive density found in the middle of the prior box")
        x0[c] = best
    return x0


def calibrate_once(
    like: RunupLikelihood, cfg: CalibrationConfig, rng: np.random.Generator, progress=None, x0=None
) -> DramResult:
    """DRAM from `x0` (unit cube), by default dispersed starts drawn from `rng`."""
    if x0 is None:
        x0 = dispersed_starts(like, cfg.chains, rng, cfg.start_candidates)
    return sample(like, x0, INITIAL_PROPOSAL_VAR * np.eye(x0.shape[1]), rng, cfg.dram_settings(), progress=progress)


def posterior_summary(theta: np.ndarray) -> dict:
    """Mean, std and 95 % central interval per parameter of draws (n, 4) in SI units."""
    out = {}
    for i, n in enumerate(PARAMETER_NAMES):
        x = theta[:, i]
        lo, hi = np.quantile(x, [0.025, 0.975])
        out[n] = {
            "mean": float(x.mean()),
            "std": float(x.std(ddof=1)),
            "q2.5": float(lo),
            "q97.5": float(hi),
            "unit": UNITS[n],
        }
    return out


def calibration_result(theta: np.ndarray, res: DramResult, conv, noise_um: float, mode: str, meta: dict) -> dict:
    """The JSON the export bundle carries: clearance posterior mean/covariance and convergence."""
    ci = [PARAMETER_NAMES.index("c_left"), PARAMETER_NAMES.index("c_right")]
    c = theta[:, ci]
    return {
        "kind": "clearance_calibration",
        "format_version": 1,
        "parameters": ["c_left", "c_right"],
        "unit": "m",
        "posterior_mean": c.mean(axis=0).tolist(),
        "posterior_cov": np.cov(c.T).tolist(),
        "summary": posterior_summary(theta),
        "sensor_noise_um": noise_um,
        "variance_mode": mode,
        "converged": conv.converged,
        "convergence": conv.to_dict(),
        "acceptance": {
            "burn_in": res.accept_burn.tolist(),
            "delayed_rejection": res.accept_dr.tolist(),
            "kept": res.accept_keep.tolist(),
        },
        "iterations": res.iterations,
        "complete": res.complete,
        "wall_s": res.wall_s,
        "iterations_per_s": res.iterations_per_s,
        **meta,
    }


DRAWS_PER_CHAIN_SAVED = 2500
"""Kept draws per chain written to `<run>_draws.npz` (evenly thinned), enough for the KDE figures."""


def save_draws(path: Path, samples_si: np.ndarray) -> Path:
    """Thinned draws (chains, <= DRAWS_PER_CHAIN_SAVED, 4) in SI units, float32, for figures."""
    step = max(1, samples_si.shape[1] // DRAWS_PER_CHAIN_SAVED)
    np.savez_compressed(path, draws=samples_si[:, ::step].astype(np.float32), names=np.array(PARAMETER_NAMES))
    return path


def kde_figure(path: Path, runs: dict[str, np.ndarray], truth: np.ndarray, title: str) -> Path:
    """Marginal KDEs of several runs' draws (n, 4) overlaid per parameter, truth dashed.

    Each panel spans the union of the runs' 0.1-99.9 % quantiles and the truth, padded by 15 %:
    the posteriors are orders of magnitude narrower than the prior box."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.stats import gaussian_kde

    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    for i, (ax, n) in enumerate(zip(axes, PARAMETER_NAMES, strict=True)):
        lo = min([truth[i]] + [np.quantile(t[:, i], 0.001) for t in runs.values()])
        hi = max([truth[i]] + [np.quantile(t[:, i], 0.999) for t in runs.values()])
        pad = 0.15 * (hi - lo) if hi > lo else abs(truth[i]) * 1e-3
        grid = np.linspace(lo - pad, hi + pad, 600)
        for mode, theta in runs.items():
            x = theta[:, i]
            if x.std() > 0:
                ax.plot(grid, gaussian_kde(x[:: max(1, x.size // 20000)])(grid), label=mode)
        ax.axvline(truth[i], color="k", ls="--", lw=1, label="truth")
        ax.set_xlabel(f"{n} [{UNITS[n]}]")
        ax.set_yticks([])
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 3))
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_experiment(
    spec: RotorSpec,
    solver: ImbalanceSolver,
    predict: Predict,
    bvs: list[BinwiseVarianceScaler],
    cfg: CalibrationConfig,
    out: Path,
    modes=VARIANCE_MODES,
    noise_levels=None,
    meta=None,
    progress_factory=None,
    log=print,
) -> dict:
    """Run every (noise level, mode) pair; write JSON results and figures into `out`."""
    out.mkdir(parents=True, exist_ok=True)
    report = {
        "runs": {},
        "config": {
            "priors_low": cfg.priors.low.tolist(),
            "priors_high": cfg.priors.high.tolist(),
            "truth": cfg.truth.tolist(),
            "speeds": cfg.speeds.tolist(),
            "chains": cfg.chains,
            "n_burn": cfg.n_burn,
            "n_keep": cfg.n_keep,
        },
    }
    interrupted = False
    for k, noise in enumerate(noise_levels or cfg.noise_levels_um):
        if interrupted:
            break
        data_rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(k,)))
        y = synthetic_runup(solver, cfg.truth, cfg.speeds, noise, data_rng)
        runs = {}
        for j, mode in enumerate(modes):
            like = RunupLikelihood(predict, cfg.speeds, y, noise, cfg.priors, mode, bvs)
            rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(k, j + 1)))
            bar, update = (
                progress_factory(cfg.n_burn + cfg.n_keep, f"noise {noise} um, {mode}")
                if progress_factory
                else (None, None)
            )
            t0 = time.perf_counter()
            x0 = dispersed_starts(like, cfg.chains, rng, cfg.start_candidates)
            res = calibrate_once(like, cfg, rng, progress=update, x0=x0)
            if bar is not None:
                bar.close()
            samples_si = cfg.priors.from_unit(res.samples)  # (chains, draws, 4)
            theta = samples_si.reshape(-1, len(PARAMETER_NAMES))
            conv = diagnose(samples_si, PARAMETER_NAMES, ess_min=cfg.ess_min)
            if not res.complete:
                log(
                    f"WARNING: run noise={noise} um mode={mode} was interrupted after {res.iterations} iterations; "
                    "its result is partial"
                )
            if not conv.converged:
                log(f"WARNING: run noise={noise} um mode={mode} did NOT converge: " + "; ".join(conv.problems()))
            result = calibration_result(
                theta,
                res,
                conv,
                noise,
                mode,
                {
                    **(meta or {}),
                    "wall_total_s": time.perf_counter() - t0,
                    "starts": cfg.priors.from_unit(x0).tolist(),
                    "sampler": {
                        "chains": cfg.chains,
                        **asdict(cfg.dram_settings()),
                        "start_candidates": cfg.start_candidates,
                        "seed": cfg.seed,
                    },
                },
            )
            name = f"noise{noise:g}_{mode}"
            (out / f"{name}.json").write_text(json.dumps(result, indent=2))
            runs[mode] = theta
            save_draws(out / f"{name}_draws.npz", samples_si)
            inside = {
                n: bool(result["summary"][n]["q2.5"] <= t <= result["summary"][n]["q97.5"])
                for n, t in zip(PARAMETER_NAMES, cfg.truth, strict=True)
            }
            report["runs"][name] = {
                "summary": result["summary"],
                "converged": conv.converged,
                "rhat_max": float(conv.rhat.max()),
                "ess_bulk_min": float(conv.ess_bulk.min()),
                "truth_in_95": inside,
                "wall_s": res.wall_s,
                "iterations_per_s": res.iterations_per_s,
                "complete": res.complete,
                "acceptance_kept": res.accept_keep.tolist(),
                "convergence": conv.to_dict(),
            }
            if not res.complete:
                interrupted = True
                break
        kde_figure(
            out / f"posterior_noise{noise:g}.png",
            runs,
            cfg.truth,
            f"{spec.name}: marginal posteriors, sensor noise {noise} um",
        )
    report["complete"] = not interrupted
    (out / "report.json").write_text(json.dumps(report, indent=2))
    (out / "report.md").write_text(report_markdown(report))
    return report


def merge_reports(reports: list[dict]) -> dict:
    """One report from several `report.json` of the same configuration (e.g. one per noise level,
    run in parallel); ValueError if their priors, truth or run-up differ."""
    if not reports:
        raise ValueError("no reports to merge")
    base = reports[0]["config"]
    merged = {"runs": {}, "config": base, "complete": True}
    for r in reports:
        for k in ("priors_low", "priors_high", "truth", "speeds"):
            if r["config"][k] != base[k]:
                raise ValueError(f"reports differ in {k}; they are not one experiment")
        merged["runs"].update(r["runs"])
        merged["complete"] = merged["complete"] and r.get("complete", True)
    return merged


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def report_markdown(report: dict) -> str:
    """Tables of the experiment: posterior vs truth, convergence and cost, coverage of (c) vs (a)."""
    truth = dict(zip(PARAMETER_NAMES, report["config"]["truth"], strict=True))
    lines = [
        "| run | parameter | truth | mean | std | 95 % interval | truth inside | (mean - truth) / std |",
        "|---|---|---:|---:|---:|---|---|---:|",
    ]
    cover: dict[str, list] = {}
    for name, r in report["runs"].items():
        for p in PARAMETER_NAMES:
            s = r["summary"][p]
            z = (s["mean"] - truth[p]) / s["std"] if s["std"] > 0 else float("inf")
            inside = r["truth_in_95"][p]
            cover.setdefault(name, []).append((inside, abs(z)))
            lines.append(
                f"| {name} | {p} [{s['unit']}] | {_fmt(truth[p])} | {_fmt(s['mean'])} | {_fmt(s['std'])} | "
                f"[{_fmt(s['q2.5'])}, {_fmt(s['q97.5'])}] | {'yes' if inside else 'NO'} | {z:+.2f} |"
            )
    lines += [
        "",
        "| run | converged | max R-hat | min bulk ESS | acceptance after burn-in (per chain) | "
        "iterations/s (all chains) | wall [s] | truths inside 95 % | max abs (mean - truth) / std |",
        "|---|---|---:|---:|---|---:|---:|---:|---:|",
    ]
    for name, r in report["runs"].items():
        acc = " ".join(f"{a:.2f}" for a in r["acceptance_kept"])
        ins = sum(c[0] for c in cover[name])
        zmax = max(c[1] for c in cover[name])
        lines.append(
            f"| {name} | {'yes' if r['converged'] else '**NO**'} | {r['rhat_max']:.4f} | {r['ess_bulk_min']:.0f} | "
            f"{acc} | {r['iterations_per_s']:.0f} | {r['wall_s']:.0f} | {ins} / {len(PARAMETER_NAMES)} | {zmax:.1f} |"
        )
    per_chain = [(n, r["convergence"]) for n, r in report["runs"].items() if "convergence" in r]
    if per_chain:
        lines += [
            "",
            "| run | parameter | R-hat | ESS bulk / tail | ESS bulk per chain | split R-hat per chain |",
            "|---|---|---:|---:|---|---|",
        ]
        for name, c in per_chain:
            for p, v in c["parameters"].items():
                lines.append(
                    f"| {name} | {p} | {v['rhat']:.4f} | {v['ess_bulk']:.0f} / {v['ess_tail']:.0f} | "
                    + " ".join(f"{e:.0f}" for e in v["chain_ess_bulk"])
                    + " | "
                    + " ".join(f"{e:.3f}" for e in v["chain_split_rhat"])
                    + " |"
                )
    return "\n".join(lines) + "\n"


def with_lengths(cfg: CalibrationConfig, n_burn: int | None, n_keep: int | None) -> CalibrationConfig:
    """The config with other chain lengths (smoke runs)."""
    return replace(cfg, n_burn=n_burn or cfg.n_burn, n_keep=n_keep or cfg.n_keep)
