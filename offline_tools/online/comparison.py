"""The online comparison (the seed's Chapter 6): the edge EKF against the static DRAM posterior, per segment.

A scenario with segments of constant imbalance is played by the simulated node (exact solver) and
every frame goes through the edge runtime's real pipeline in-process (1X extraction, adaptive EKF,
estimate). At the end of each segment the EKF's posterior is compared with a DRAM posterior
computed from the same frames (those wholly inside the segment) and the same prior:

    p(U, z, c | Z) ∝ N([U, z]; x0, P0) N(c; mu_c, Sigma_c) prod_k N(z_k; h(U, z, c, w_k), s^2 + v(U, z, c, w_k))

with (x0, P0) the bundle's initial filter prior, (mu_c, Sigma_c) its clearances' posterior (the
EKF carries them as consider parameters; DRAM samples them), h and v the bundle's surrogate mean
and BVS-corrected variance, s the sensor noise. This is the static Bayesian answer.

Like with like: the edge filter, as deployed, is the posterior of a different model, a random
walk x_k = x_{k-1} + w_k with Q at least the bundle's process-noise floor, and so by design
remembers only its last few frames (with this bundle's floor, ~4 frames of magnitude
information at these speeds: measured sd 2.3x the static posterior's on 25 frames of a
constant segment, the ratio sqrt(25 / 4.5)). Comparing that with the static posterior measures
the process model, not how well the filter approximates a posterior. So the EKF compared with
DRAM (``mean_diff_in_dram_sd``, ``sd_ratio``, the benchmark's targets) is the edge filter's own
code (tracker.track after acquire.py's grid first fix, consider parameters, iterated update,
gating) run on the same segment's frames from the same prior with the process model DRAM
assumes, Q = 0 (``static_ekf``). The deployed tracker's figures at the same checkpoint are
reported beside it (``tracker_*``), and the Monte Carlo coverage is the deployed tracker's
(what an engineer sees): over noise seeds, how often its 95 % interval at a segment's end
holds the true magnitude. The grid first fix assumes a uniform prior on the domain where DRAM
has the bundle's Gaussian prior (sd 2.9e-4 kg m, 0.17 m, 100-1000x the posterior's): a
negligible difference.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from edge_runtime.acquire import grid_moments, grid_step, make_grid
from edge_runtime.bundle import Bundle
from edge_runtime.pipeline import DEFAULT_ACQUIRE_FRAMES, Pipeline, Settings
from edge_runtime.protocol import Received
from edge_runtime.surrogate import SurrogateModel
from edge_runtime.tracker import filter_config, start_state, track
from firmware_protocol import Status

from ..calibration.diagnostics import diagnose
from ..calibration.dram import DramSettings, sample
from ..physics.solver import ImbalanceSolver
from .faults import FaultInjector
from .node import node_frames
from .scenario import FaultConfig, Scenario

__all__ = ["FrameRecord", "run_pipeline", "segment_frames", "static_ekf", "dram_posterior", "compare_segments",
           "coverage_monte_carlo", "with_consider_update"]


@dataclass(frozen=True)
class FrameRecord:
    """One diagnosed frame: what was true and what the EKF said."""

    seq: int
    t_end_s: float
    """Scenario time at the block's end, s."""
    segment: int
    """Imbalance segment the whole block lies in; -1 for a block across a change."""
    truth: np.ndarray
    """(n,) true state (magnitude kg m, location m) at the block's middle."""
    speed_rad_s: float
    z: np.ndarray
    """(m,) measured 1X amplitudes, micrometres."""
    mean: np.ndarray
    """(n,) EKF posterior mean after this frame."""
    std: np.ndarray
    """(n,) EKF posterior standard deviations."""
    lo95: np.ndarray
    hi95: np.ndarray
    alarm: bool
    filter_ms: float
    """Wall time of the EKF stage of this frame, ms."""
    total_ms: float


def with_consider_update(bundle: Bundle, beta: float | None) -> Bundle:
    """``bundle`` with ``filter.consider_update`` = beta (the partial update's weight, ekf.py); None: as it is."""
    if beta is None:
        return bundle
    cfg = {**bundle.config, "filter": {**bundle.config["filter"], "consider_update": float(beta)}}
    return dataclasses.replace(bundle, config=cfg)


def run_pipeline(scenario: Scenario, solver: ImbalanceSolver, bundle: Bundle, seed: int) -> list[FrameRecord]:
    """Play ``scenario`` (no faults) through a fresh edge pipeline; one record per diagnosed frame."""
    rng = np.random.default_rng(seed)
    pipe = Pipeline(bundle, Settings())
    names = pipe.model.state_names
    out = []
    no_faults = FaultInjector(FaultConfig(frame={}), np.random.default_rng(0))
    for nf in node_frames(scenario, solver, rng, no_faults):
        rec = pipe.handle(Received(0, nf.frame, time.monotonic()))
        if rec is None or isinstance(nf.frame, Status) or not rec["diagnosed"]:
            continue
        t = nf.truth
        seg = scenario.imbalance_segment_index(np.array([t.t_start_s, t.t_start_s + t.duration_s - 1e-9]))
        p = rec["parameters"]
        out.append(FrameRecord(
            seq=rec["seq"], t_end_s=t.t_start_s + t.duration_s, segment=int(seg[0]) if seg[0] == seg[1] else -1,
            truth=np.array([t.magnitude, t.location]), speed_rad_s=rec["speed_rad_s"],
            z=np.asarray(rec["measurement_um"], dtype=float),
            mean=np.array([p[k]["mean"] for k in names]), std=np.array([p[k]["std"] for k in names]),
            lo95=np.array([p[k]["lo95"] for k in names]), hi95=np.array([p[k]["hi95"] for k in names]),
            alarm=rec["alarm"] == "alarm", filter_ms=rec["latency_ms"]["filter"], total_ms=rec["latency_ms"]["total"],
        ))
    return out


def segment_frames(records: list[FrameRecord], segment: int) -> list[FrameRecord]:
    """The records of the frames wholly inside ``segment``."""
    return [r for r in records if r.segment == segment]


def static_ekf(bundle: Bundle, frames: list[FrameRecord]) -> tuple[np.ndarray, np.ndarray]:
    """The edge filter on ``frames`` from the bundle's prior with Q = 0: (mean (n,), sd (n,)) after the last.

    The same steps as the pipeline (``DEFAULT_ACQUIRE_FRAMES`` grid frames, then tracker.track),
    with the static model's process noise: no floor, no adaptation.
    """
    model = SurrogateModel(bundle)
    base = filter_config(bundle, model)
    cfg = dataclasses.replace(base, q_floor=np.zeros_like(base.q_floor), window=0)
    grid, gs, state = make_grid(model), None, None
    for r in frames:
        if state is None:
            gs = grid_step(gs, r.z, r.speed_rad_s, model, grid, cfg.sensor_var)
            if gs.frames >= DEFAULT_ACQUIRE_FRAMES:
                state = start_state(*grid_moments(gs, grid, basin=True), gs.speeds, model, cfg)
            continue
        state, _ = track(state, r.z, r.speed_rad_s, model, cfg)
    if state is None:
        raise ValueError(f"{len(frames)} frames are too few for the grid first fix")
    return state.x, np.sqrt(np.diag(state.P))


class _Posterior:
    """The static posterior of one segment in unit coordinates u in [0, 1]^d (theta = low + u (high - low))."""

    def __init__(self, bundle: Bundle, z: np.ndarray, w: np.ndarray) -> None:
        cfg = bundle.config
        by = {i["name"]: i for i in cfg["inputs"]}
        self.state = list(cfg["filter"]["state"])
        ip = cfg["influential_parameters"]
        self.consider = list(ip["parameters"])
        self.names = self.state + self.consider
        self.low = np.array([by[n]["low"] for n in self.names], dtype=float)
        self.span = np.array([by[n]["high"] - by[n]["low"] for n in self.names], dtype=float)
        self.x0 = np.asarray(cfg["filter"]["initial_state"], dtype=float)
        self.P0 = np.asarray(cfg["filter"]["initial_cov"], dtype=float)
        self.mu_c = np.asarray(ip["posterior_mean"], dtype=float)
        self.S_c = np.asarray(ip["posterior_cov"], dtype=float)
        self.L0 = np.linalg.cholesky(self.P0)
        self.Lc = np.linalg.cholesky(self.S_c)
        self.col = [bundle.input_names.index(n) for n in self.names]
        self.speed_col = next(i for i, n in enumerate(bundle.input_names) if n not in self.names)
        self.bundle, self.z, self.w = bundle, z, w
        self.s2 = float(cfg["sensor_noise_um"]) ** 2

    def theta(self, u: np.ndarray) -> np.ndarray:
        return self.low + u * self.span

    @staticmethod
    def _gauss(x: np.ndarray, mean: np.ndarray, L: np.ndarray) -> np.ndarray:
        r = np.linalg.solve(L, (x - mean).T)  # triangular solve, no inverse
        return -0.5 * np.sum(r * r, axis=0)

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """log posterior (c,) at u (c, d), up to a constant; -inf outside the unit box."""
        u = np.atleast_2d(u)
        out = np.full(u.shape[0], -np.inf)
        ok = np.all((u >= 0.0) & (u <= 1.0), axis=1)
        if not ok.any():
            return out
        th = self.theta(u[ok])
        n = len(self.state)
        lp = self._gauss(th[:, :n], self.x0, self.L0) + self._gauss(th[:, n:], self.mu_c, self.Lc)
        c, k = th.shape[0], self.w.size
        rows = np.empty((c * k, len(self.bundle.input_names)))
        rows[:, self.col] = np.repeat(th, k, axis=0)
        rows[:, self.speed_col] = np.tile(self.w, c)
        mean, _, var = self.bundle.predict(rows)
        s2 = self.s2 + var
        r = (np.tile(self.z, (c, 1)) - mean) ** 2 / s2 + np.log(s2)
        out[ok] = lp - 0.5 * r.reshape(c, -1).sum(axis=1)
        return out


def dram_posterior(bundle: Bundle, z: np.ndarray, w: np.ndarray, rng: np.random.Generator,
                   settings: DramSettings, chains: int = 4) -> dict:
    """DRAM posterior of (state, consider) from frames z (K, m) um at speeds w (K,) rad/s.

    Chains start around the posterior mode (Nelder-Mead from the prior mean) so that the burn-in
    is spent adapting, not searching. Returns mean (d,), sd (d,), wall_s (mode search + sampling),
    and the convergence diagnostics.
    """
    from scipy.optimize import minimize

    post = _Posterior(bundle, z, w)
    t0 = time.perf_counter()
    start = np.clip((np.concatenate([post.x0, post.mu_c]) - post.low) / post.span, 0.01, 0.99)
    n = len(post.state)
    full = lambda v: np.concatenate([v, start[n:]])[None, :]  # noqa: E731 - the state, clearances at their mean
    best = start
    for x_init in (start[:n], *rng.uniform(0.05, 0.95, (3, n))):  # a few starts: the location can be bimodal
        res = minimize(lambda v: -post(full(v))[0], x_init, method="Nelder-Mead",
                       options={"xatol": 1e-5, "fatol": 1e-2, "maxiter": 600})
        if post(full(res.x))[0] > post(best[None, :])[0]:
            best = full(res.x)[0]
    sd_unit = np.concatenate([np.full(len(post.state), 1e-3), np.sqrt(np.diag(post.S_c)) / post.span[len(post.state):]])
    cov0 = np.diag(sd_unit**2)
    x0 = best + rng.standard_normal((chains, best.size)) * sd_unit
    result = sample(post, np.clip(x0, 0.0, 1.0), cov0, rng, settings)
    wall = time.perf_counter() - t0
    draws = post.theta(result.samples)  # (chains, draws, d)
    flat = draws.reshape(-1, draws.shape[-1])
    conv = diagnose(draws, tuple(post.names))
    return {"names": post.names, "mean": flat.mean(axis=0), "sd": flat.std(axis=0, ddof=1), "wall_s": wall,
            "iterations": result.iterations, "chains": chains, "accept": float(result.accept_keep.mean()),
            "convergence": conv.to_dict()}


def compare_segments(records: list[FrameRecord], bundle: Bundle, scenario: Scenario, rng: np.random.Generator,
                     settings: DramSettings, chains: int = 4) -> list[dict]:
    """Per segment: the static EKF and the deployed tracker after its last frame vs DRAM on its frames.

    See the module docstring for why the targets apply to the static EKF (``ekf_*``).
    """
    out = []
    for s in range(len(scenario.imbalance)):
        frames = segment_frames(records, s)
        if len(frames) < 3:
            continue
        z = np.stack([r.z for r in frames])
        w = np.array([r.speed_rad_s for r in frames])
        d = dram_posterior(bundle, z, w, rng, settings, chains)
        last = frames[-1]
        n = last.mean.size
        mean, sd = static_ekf(bundle, frames)
        ekf_s = 1e-3 * float(np.mean([r.filter_ms for r in frames]))
        out.append({
            "segment": s, "frames": len(frames), "t_end_s": last.t_end_s,
            "truth": last.truth.tolist(), "ekf_mean": mean.tolist(), "ekf_sd": sd.tolist(),
            "dram_mean": d["mean"][:n].tolist(), "dram_sd": d["sd"][:n].tolist(),
            "mean_diff_in_dram_sd": (np.abs(mean - d["mean"][:n]) / d["sd"][:n]).tolist(),
            "sd_ratio": (sd / d["sd"][:n]).tolist(),
            "tracker_mean": last.mean.tolist(), "tracker_sd": last.std.tolist(),
            "tracker_mean_diff_in_dram_sd": (np.abs(last.mean - d["mean"][:n]) / d["sd"][:n]).tolist(),
            "tracker_sd_ratio": (last.std / d["sd"][:n]).tolist(),
            "ekf_s_per_update": ekf_s, "ekf_s_segment": 1e-3 * float(np.sum([r.filter_ms for r in frames])),
            "dram_s": d["wall_s"], "dram_iterations": d["iterations"], "dram_chains": d["chains"],
            "dram_accept": d["accept"], "dram_converged": d["convergence"]["converged"],
            "dram_problems": d["convergence"]["problems"],
        })
    return out


def coverage_monte_carlo(scenario: Scenario, solver: ImbalanceSolver, bundle: Bundle, seeds: range) -> dict:
    """How often the EKF's 95 % interval holds the true state, over noise seeds.

    ``coverage_95``: at each segment's last wholly-inside frame, for the magnitude (the alarm's
    quantity); also for the location and, per frame after the first ``settle`` frames of each
    segment, for both. Also every frame's total and filter-stage latency, ms (``latencies_ms``, ``filter_ms``).
    """
    settle = 5
    ends, ends_loc, frames_mag, frames_loc, latencies, filter_ms = [], [], [], [], [], []
    for seed in seeds:
        recs = run_pipeline(scenario, solver, bundle, seed)
        latencies += [r.total_ms for r in recs]
        filter_ms += [r.filter_ms for r in recs]
        for s in range(len(scenario.imbalance)):
            seg = segment_frames(recs, s)
            if not seg:
                continue
            inside = [(r.lo95 <= r.truth) & (r.truth <= r.hi95) for r in seg]
            ends.append(bool(inside[-1][0]))
            ends_loc.append(bool(inside[-1][1]))
            frames_mag += [bool(x[0]) for x in inside[settle:]]
            frames_loc += [bool(x[1]) for x in inside[settle:]]
    return {"seeds": len(seeds), "checkpoints": len(ends), "coverage_95": float(np.mean(ends)),
            "coverage_95_location": float(np.mean(ends_loc)), "coverage_95_per_frame": float(np.mean(frames_mag)),
            "coverage_95_per_frame_location": float(np.mean(frames_loc)), "latencies_ms": latencies,
            "filter_ms": filter_ms}
