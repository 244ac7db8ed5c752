"""`offline-tools bench dram`: our DRAM against pymcmcstat's on one fixed posterior.

The posterior: configuration (c) (sensor noise + BVS-corrected ensemble variance), the low
noise level, the synthetic run-up of the calibration config. Both samplers get the same
log-likelihood (the same ensemble weights and BVS factors; pymcmcstat's side evaluates them
with numpy in its own virtual environment, because pymcmcstat needs numpy<2 and scipy<1.12),
the same starting points, the same initial proposal covariance, the same chain lengths and the
same kernel in each phase (burn-in: two-stage DRAM with our windowed adaptation; kept phase:
random-walk Metropolis with the final burn-in covariance, one evaluation per iteration; see
pymcmcstat_reference.py); both evaluate the ensemble on one CPU thread (onnxruntime here, numpy
with one BLAS thread there) unless `--device` puts ours on a torch device (a GPU), which the
result records.
Reported: ESS per second (bulk ESS from arviz, the smallest over parameters, summed over
chains' pooled draws, over the sampler's wall time; and over its CPU time, which a machine shared
with other jobs inflates much less), log-density evaluations per iteration in
each phase, the difference of posterior means in posterior standard deviations and in Monte
Carlo standard errors (the agreement check, valid only when both samplers' R-hat <= 1.01), and
both samplers' R-hat.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..physics.rotor_model import PARAMETER_NAMES
from .diagnostics import diagnose, mean_agreement
from .experiment import (
    INITIAL_PROPOSAL_VAR,
    calibrate_once,
    dispersed_starts,
    synthetic_runup,
    with_lengths,
)
from .likelihood import RunupLikelihood

__all__ = ["ensure_reference_venv", "run_benchmark"]

REFERENCE_REQUIREMENTS = ("numpy<2", "scipy<1.12", "pymcmcstat==1.9.1")


def ensure_reference_venv(path: Path, log=print) -> Path:
    """Create (or reuse) the virtual environment with pymcmcstat; returns its python."""
    py = path / "bin" / "python"
    probe = [str(py), "-c", "import pymcmcstat, numpy; assert numpy.__version__ < '2'"]
    if py.exists() and subprocess.run(probe, capture_output=True).returncode == 0:
        return py
    log(f"creating the pymcmcstat environment in {path} ({', '.join(REFERENCE_REQUIREMENTS)})")
    subprocess.run([sys.executable, "-m", "venv", str(path)], check=True)
    subprocess.run([str(py), "-m", "pip", "install", "-q", *REFERENCE_REQUIREMENTS], check=True)
    subprocess.run(probe, check=True)
    return py


def _problem_npz(path: Path, model, bvs, like: RunupLikelihood, starts_u, cov_u, cfg, seed: int) -> None:
    to = lambda t: t.detach().cpu().numpy()  # noqa: E731
    pri = like.priors
    width = pri.high - pri.low
    arrays = {
        "n_layers": np.array(len(model.weights)),
        "x_mean": to(model.x_mean),
        "x_std": to(model.x_std),
        "y_mean": to(model.y_mean),
        "y_std": to(model.y_std),
        "linear": np.array(model.linear_in_magnitude),
        "speeds": like.speeds,
        "y_obs": like.y,
        "noise_um": np.array(np.sqrt(like.noise2)),
        "low": pri.low,
        "high": pri.high,
        "starts": pri.from_unit(starts_u),
        "cov0": cov_u * np.outer(width, width),
        "n_burn": np.array(cfg.n_burn),
        "n_keep": np.array(cfg.n_keep),
        "adapt_interval": np.array(cfg.adapt_interval),
        "dr_scale": np.array(cfg.dr_scale),
        "adapt_window": np.array(cfg.adapt_window),
        "eps": np.array(cfg.dram_settings().eps),
        "seed": np.array(seed),
    }
    for i, (W, b) in enumerate(zip(model.weights, model.biases, strict=True)):
        arrays[f"W{i}"], arrays[f"b{i}"] = to(W), to(b)
    for j, cal in enumerate(bvs):
        arrays[f"bvs_max{j}"], arrays[f"bvs_fac{j}"] = cal.bin_max_var, cal.factors
    np.savez(path, **arrays)


def run_benchmark(
    spec,
    solver,
    predict,
    model,
    bvs,
    cfg,
    ref_venv: Path,
    n_burn=20_000,
    n_keep=20_000,
    log=print,
    device="onnx",
    keep_files: Path | None = None,
) -> dict:
    """Run both samplers and compare (see module docstring). `keep_files`: a directory that keeps
    the reference's problem.npz and result.npz (to rerun the reference alone on the same problem)."""
    cfg = with_lengths(cfg, n_burn, n_keep)
    noise = min(cfg.noise_levels_um)
    y = synthetic_runup(solver, cfg.truth, cfg.speeds, noise, np.random.default_rng(cfg.seed))
    like = RunupLikelihood(predict, cfg.speeds, y, noise, cfg.priors, "bvs", bvs)
    rng = np.random.default_rng(cfg.seed + 1)
    starts = dispersed_starts(like, cfg.chains, rng, cfg.start_candidates)  # both samplers start here

    # evaluations (points inside the prior box, as pymcmcstat's count) at the end of burn-in:
    # progress comes every 1000 iterations, so this is exact when n_burn is a multiple of 1000
    c = cfg.chains
    done, at_burn_end = [0], {0: c} if n_burn == 0 else {}

    def snapshot(n: int, info: dict) -> None:
        done[0] += n
        if done[0] == n_burn:
            at_burn_end[0] = like.evaluations

    like.evaluations = 0
    t0, c0 = time.perf_counter(), time.process_time()
    ours = calibrate_once(like, cfg, rng, progress=snapshot, x0=starts)
    ours_wall, ours_cpu = time.perf_counter() - t0, time.process_time() - c0
    ours_theta = cfg.priors.from_unit(ours.samples)
    conv = diagnose(ours_theta, PARAMETER_NAMES, ess_min=100)

    py = ensure_reference_venv(ref_venv, log)
    script = Path(__file__).with_name("pymcmcstat_reference.py")
    with tempfile.TemporaryDirectory() as tmp:
        files = Path(keep_files) if keep_files else Path(tmp)
        files.mkdir(parents=True, exist_ok=True)
        prob, res = files / "problem.npz", files / "result.npz"
        cov_u = INITIAL_PROPOSAL_VAR * np.eye(len(PARAMETER_NAMES))
        _problem_npz(prob, model, bvs, like, starts, cov_u, cfg, cfg.seed + 2)
        t0 = time.perf_counter()
        # one BLAS thread, as our side: multithreaded OpenBLAS on small matmuls was 10-100x slower here
        one = {k: "1" for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
        subprocess.run([str(py), str(script), str(prob), str(res)], check=True, env={**os.environ, **one})
        ref_total = time.perf_counter() - t0
        r = np.load(res)
        ref_theta, ref_walls, ref_evals = r["chains"], r["walls"], r["evaluations"]  # (c, 2): burn-in, kept
        ref_cpu = float(r["cpu"].sum())
    ref_conv = diagnose(ref_theta, PARAMETER_NAMES, ess_min=100)
    ref_wall = float(ref_walls.sum())
    # both count each start once (the reference once per phase); per iteration of all chains
    ours_burn = at_burn_end[0] - c if at_burn_end else None
    ours_keep = like.evaluations - at_burn_end[0] if at_burn_end else None
    ref_burn, ref_keep = ref_evals[:, 0].sum() - c * (n_burn > 0), ref_evals[:, 1].sum() - c

    ours_ess = float(np.min(conv.ess_bulk))
    ref_ess = float(np.min(ref_conv.ess_bulk))
    agree = mean_agreement(ours_theta, ref_theta, PARAMETER_NAMES)
    per_iter = lambda e, n: float(e) / (n * c) if n and e is not None else None  # noqa: E731
    return {
        "chains": cfg.chains,
        "n_burn": n_burn,
        "n_keep": n_keep,
        "noise_um": noise,
        "variance_mode": "bvs",
        "ours_device": device,
        "ours_wall_s": ours_wall,
        "ref_wall_s": ref_wall,
        "ref_process_s": ref_total,
        "ours_ess_min": ours_ess,
        "ref_ess_min": ref_ess,
        "ours_ess_per_s": ours_ess / ours_wall,
        "ref_ess_per_s": ref_ess / ref_wall,
        "ess_per_s_ratio": (ours_ess / ours_wall) / (ref_ess / ref_wall),
        "ours_cpu_s": ours_cpu,
        "ref_cpu_s": ref_cpu,
        "ess_per_cpu_s_ratio": (ours_ess / ours_cpu) / (ref_ess / ref_cpu),
        "ours_evaluations_per_iteration": {
            "burn_in": per_iter(ours_burn, n_burn),
            "kept": per_iter(ours_keep, n_keep),
        },
        "ref_evaluations_per_iteration": {"burn_in": per_iter(ref_burn, n_burn), "kept": per_iter(ref_keep, n_keep)},
        **agree,
        # MCSE is meaningful only for converged chains: a stuck chain inflates it and hides a gap
        "agreement_valid": bool(conv.rhat.max() <= conv.rhat_max and ref_conv.rhat.max() <= ref_conv.rhat_max),
        "ours_rhat_max": float(conv.rhat.max()),
        "ref_rhat_max": float(ref_conv.rhat.max()),
        "ours_iterations_per_s": ours.iterations_per_s,
    }
