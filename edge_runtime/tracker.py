"""One frame through the filter: the bundle's model (surrogate.py) and the EKF step (ekf.py) joined.

``track(state, z, speed, model, cfg)`` evaluates h, H, H_c and the BVS variance at the
predicted state in one ONNX call, builds R = diag(sigma_s^2 + sigma_BVS^2), and updates.
``predict_only`` is the path for frames that must not move the state (out of domain, over
budget): the covariance still grows by Q.

Mode check after a jump: when a run of frames gated as outliers ends (the inflated Q lets an
update through), the jump is absorbed: the run's excess corrections leave the adaptation window
(Mohamed & Schwarz's window assumes the corrections in it are stationary; a jump kept Q, and
the intervals, inflated for N frames after it). If the run had at least ``MODE_CHECK_RUN``
frames, the grid over the state domain (acquire.py) is scored on the run's frames after its
first (which may straddle the change; at most the last ``MODE_CHECK_FRAMES`` - 1) and the
accepting frame; if the mode of that grid
posterior is another state than the one the local update reached (outside the chi-square
0.999 ellipse of their two covariances), both are tracked, a Gaussian sum of two components
(Alspach & Sorenson, IEEE TAC 17(4), 1972) whose log weight ratio is the sum of their
predictive log-likelihoods log N(y; 0, S): the rival replaces the main state once it leads by
half that quantile, is dropped once it trails by as much, and after ``RIVAL_FRAMES`` frames
the one ahead stays. The record shows the main state. Why: 1X amplitudes at two probes are
locally ambiguous (more than one state fits them at one speed), and a Gauss-Newton update
started at the old state converges to the nearest fit: on the ``segments`` scenario
(location 0.70 -> 1.00 m) the filter settled at 0.57 m on 20 of 20 seeds, while over the
segment the static posterior is 76 nats higher at 1.00 m. Which fit is right is only told
apart by the speed variation of the following frames (measured: the 0.57 m state fits the
first frames after the step better, 1.00 m the rest), hence a race, not a one-frame choice;
the grid cell's coarse likelihood is not compared with the local state's directly. The mode
check's grid goes back in ``TrackResult.grid``: the pipeline measures its mass outside the
basin and, when it is ambiguous, reports the grid mixture (docs/edge.md, "Ambiguous frames").

Restart during a run (``track(..., restart=...)``; the pipeline passes the bundle's prior when a
node starts from it, ``acquire_frames`` = 0, the linear rig bundle's case): the mode check waits
for the run to end, and the inflated Q that ends it needs frames. So once a run of outliers
reaches ``RESTART_RUN`` frames (and no rival is racing), a rival is started from ``restart``
(initial state and covariance, C = 0, the bundle's consider covariance, Q at the floor) and
updated on the run's last ``RESTART_FRAMES`` frames it accepts (those it gates are predicted
over): the state a node started at the change would have (for a linear model with P_cc = 0 the
exact batch posterior of those frames). Its first score is the current frame's predictive
log-likelihood against the main state's, so a change enters the same race (and the same decisive
margin) as a mode check's rival, i.e. a generalised likelihood ratio test between "no change" and
"a change before the frames it uses" (Willsky & Jones, "A generalized
likelihood ratio approach to the detection and estimation of jumps in linear systems", IEEE TAC
21(1), 1976) with the jump's estimate replaced by the restarted filter. A rival that gates the
current frame is not started (no state seen from the prior explains it either). Why: on the rig
stream the consider term lets the filter know U + delta to about the sensor noise, so after 17 of
44 large weight changes the 20-frame window could not let the new condition's 6 frames through;
with the restart 4 of 44 (3 of them where the static posterior misses the truth as well) and 62
instead of 212 gated frames (docs/rig.md, "Real-time tracking").

The same restart for a model with a grid (``track(..., grid_restart=True)``; the pipeline sets it
when its nodes start from a grid first fix, the default bundle's case): a broad prior explains
the frames after a jump by more than one state (acquire.py), so the rival is started instead from
the mode check's grid over the run's frames before the current one (``_grid_restart``: the basin
of its most probable point, handed over as at the first fix), then scored on the current frame.
The grid goes back in ``TrackResult.grid`` on that frame, whichever hypothesis the race keeps, so
the pipeline reports an ambiguous grid as after a mode check. Why: the mode check after the run
waited for the inflated Q to end it: after the demo's step (1e-4 -> 5e-4 kg m) the estimate was
within 5 % of the new truth 6-7 frames after the step and the alarm rose 6-7 frames after the
crossing; with the restart 4 and 4 (`step`, seeds 0-5, in-process), and on `segments` the alarm
1 frame after the crossing instead of 4 (docs/hil.md).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .acquire import GridState, grid_from_frames, grid_moments, make_grid
from .bundle import Bundle
from .ekf import FilterConfig, FilterState, StepInfo, adapt_q, initial_state, iterated_update, predict
from .errors import ConfigError
from .stats import chi2_ppf
from .surrogate import SurrogateModel

__all__ = ["filter_config", "prior", "start_state", "track", "TrackResult", "MAX_ITER", "MODE_CHECK_RUN",
           "MODE_CHECK_FRAMES", "RIVAL_FRAMES", "CONSIDER_UPDATE", "RESTART_RUN", "RESTART_FRAMES"]

MAX_ITER = 5
"""Most linearisations per update (iterated EKF)."""
MODE_CHECK_RUN = 2
"""Outliers in a row after which the state the filter accepts next is checked against the grid."""
MODE_CHECK_FRAMES = 4
"""Most frames (the last of the run and the accepting one) the mode check scores on the grid, all in
one ONNX call of the whole grid (acquire.grid_steps), so the frame that ends a long run stays well
inside the budget."""
CONSIDER_UPDATE = 1.0
"""The partial update's beta when the bundle names none (ekf.py; docs/hil.md: why this value)."""
RIVAL_FRAMES = 20
"""Most frames a rival hypothesis (a second mode after a jump) is tracked beside the main one."""
RESTART_RUN = 2
"""Outliers in a row after which a filter given a ``restart`` state races a rival started from it (during
the run). 2: one gated frame is what a glitch gives, and the broad prior explains one frame of almost any
response: on the rig stream a restart after 1 gated frame followed 25 of 80 keyphasor glitches (every 1X
phase of one frame turned by 90 degrees) more than 3 sd away, after 2 frames 2 of 80; the price is the
frame (docs/rig.md, "Real-time tracking")."""
RESTART_FRAMES = 4
"""Most frames of the run (the current one included) the restart's rival is updated on: one model call each."""


class TrackResult(NamedTuple):
    """What one frame did to the filter."""

    info: StepInfo | None
    """Update diagnostics; None for a predict-only frame."""
    h: np.ndarray | None
    """(m,) prediction at the predicted state, um; None for a predict-only frame."""
    iterations: int
    """Linearisations (ONNX calls) the update used; 0 for a predict-only frame."""
    reacquired: bool = False
    """True when a rival (the mode check's or a restart's) replaced the main state on this frame."""
    grid: GridState | None = None
    """The mode check's grid posterior when this frame ran one (the pipeline measures its ambiguity), else None."""


def filter_config(
    bundle: Bundle,
    model: SurrogateModel,
    *,
    consider: bool = True,
    window: int | None = None,
    gate_prob: float = 0.999,
    consider_update: float | None = None,
) -> FilterConfig:
    """Filter settings from the bundle: domain, process-noise floor, consider covariance, sensor noise.

    ``consider=False`` drops the consider parameters' uncertainty (P_cc = 0): they
    are then fixed values, which is what the consider term is measured against.
    ``consider_update``: the partial update's beta (ekf.py); default the bundle's
    ``filter.consider_update``, else ``CONSIDER_UPDATE``.
    """
    f = bundle.config["filter"]
    n_window = int(f["adaptation"].get("window_frames", 20)) if window is None else window
    floor = np.asarray(f["process_noise_floor"], dtype=float)
    if floor.shape != (model.n,):
        raise ValueError(f"process_noise_floor has {floor.size} entries, the state has {model.n}")
    P_cc = model.c_cov if consider else np.zeros_like(model.c_cov)
    sensor = float(bundle.config["sensor_noise_um"])
    beta = float(f.get("consider_update", CONSIDER_UPDATE)) if consider_update is None else float(consider_update)
    if not 0.0 <= beta <= 1.0:
        raise ConfigError(f"{bundle.path}: filter.consider_update = {beta} must lie in [0, 1]")
    return FilterConfig(model.low, model.high, floor, P_cc, sensor**2, n_window, gate_prob, beta)


def prior(bundle: Bundle, model: SurrogateModel) -> FilterState:
    """The bundle's initial state and covariance, Q at the floor."""
    f = bundle.config["filter"]
    return initial_state(np.asarray(f["initial_state"]), np.asarray(f["initial_cov"]), model.p,
                         np.asarray(f["process_noise_floor"]))


def start_state(x0: np.ndarray, P0: np.ndarray, speeds: tuple[float, ...], model: SurrogateModel,
                cfg: FilterConfig, k: int = 0) -> FilterState:
    """The filter's state from a grid posterior (x0 (n,), P0 (n, n)) over frames at ``speeds`` rad/s.

    The grid holds the consider parameters at their mean c_bar, so (x0, P0) is the posterior of x
    given c = c_bar. Its estimate moves with the true c by the sensitivity matrix S = dx0/dc of the
    weighted least-squares estimate, and the consider covariance of a batch estimate (Tapley,
    Schutz & Born, *Statistical Orbit Determination*, 2004, sec. 6.3) is handed over:

        Lambda = sum_k H_k^T R_k^-1 H_k,   S = -Lambda^-1 sum_k H_k^T R_k^-1 H_c,k   (solves, no inverse)
        P = P0 + S P_cc S^T,   C = cov(x, c) = S P_cc

    (H, H_c, R at x0 and each frame's speed: the stencils of all the frames the grid holds in one
    ONNX call, 3 for the first fix, as many as a kept ambiguity's speeds when it resolves). Why: handed over
    with C = 0 and P = P0, the first frames' information counted as if the consider parameters
    were known: after 25 frames at 1.00 m the magnitude's mean sat 1.4 of the static posterior's
    sd off, and learning the consider parameters (``consider_update``) could not move it (C = 0:
    measured, docs/hil.md).
    """
    x0, P0 = np.asarray(x0, dtype=float), np.asarray(P0, dtype=float)
    state = initial_state(x0, P0, model.p, cfg.q_floor)._replace(k=k)
    if not speeds or not np.any(cfg.P_cc):
        return state
    n, p = model.n, model.p
    Lam, M = np.zeros((n, n)), np.zeros((n, p))
    for ev in model.evaluate_speeds(x0, speeds):
        Wr = 1.0 / (cfg.sensor_var + ev.var)  # R^-1, diagonal
        Lam += ev.H.T @ (Wr[:, None] * ev.H)
        M += ev.H.T @ (Wr[:, None] * ev.Hc)
    S = -np.linalg.lstsq(Lam, M, rcond=None)[0]  # (n, p); lstsq: a rank-deficient Lambda gives the minimum-norm S
    P = P0 + S @ cfg.P_cc @ S.T
    return state._replace(P=0.5 * (P + P.T), C=S @ cfg.P_cc)


def track(
    state: FilterState,
    z: np.ndarray | None,
    speed_rad_s: float,
    model: SurrogateModel,
    cfg: FilterConfig,
    *,
    predict_only: bool = False,
    max_iter: int = MAX_ITER,
    restart: FilterState | None = None,
    grid_restart: bool = False,
) -> tuple[FilterState, TrackResult]:
    """Predict, then (unless ``predict_only`` or z is None) update with z (m,) um at speed rad/s.

    The update is the iterated one (ekf.iterated_update, ``max_iter`` 1: the plain EKF update).
    ``restart``: the state a re-acquisition during a run of outliers starts from (module docstring;
    the pipeline passes the bundle's prior for a bundle without a grid first fix); None: none.
    ``grid_restart`` (with ``restart`` None): the re-acquisition starts from the grid posterior of the
    run's frames instead (module docstring).
    """
    rival = state.rival
    # the main hypothesis without its rival (a state without one is that already: no copy)
    bare = state if rival is None and state.rival_llr == 0.0 and state.rival_frames == 0 else \
        state._replace(rival=None, rival_llr=0.0, rival_frames=0)
    main, result = _track_one(bare, z, speed_rad_s, model, cfg, predict_only, max_iter)
    if rival is None:
        if ((restart is None and not grid_restart) or result.info is None or result.info.updated
                or len(main.pending) < RESTART_RUN):
            return main, result
        if restart is not None:
            rival, r_result = _restart(restart, main.pending[-RESTART_FRAMES:], main.k, model, cfg, max_iter)
        else:
            rival, r_result, gs = _grid_restart(main.pending[-MODE_CHECK_FRAMES:], main.k, model, cfg, max_iter)
            # the pipeline measures the grid's ambiguity whichever hypothesis this frame keeps
            result = result._replace(grid=gs)
            r_result = None if r_result is None else r_result._replace(grid=gs)
        if rival is None:
            return main, result
        return _race(main, result, rival, r_result, 0.0, 0, model)
    if result.info is None:  # predict-only: both hypotheses predict, the score stands
        rival, _ = _track_one(rival, None, speed_rad_s, model, cfg, True, max_iter)
        return main._replace(rival=rival, rival_llr=state.rival_llr, rival_frames=state.rival_frames), result
    rival, r_result = _track_one(rival, z, speed_rad_s, model, cfg, False, max_iter)
    return _race(main, result, rival, r_result, state.rival_llr, state.rival_frames, model)


def _race(main: FilterState, result: TrackResult, rival: FilterState, r_result: TrackResult, llr: float,
          frames: int, model: SurrogateModel) -> tuple[FilterState, TrackResult]:
    """One frame of the Gaussian-sum race (module docstring): the state kept and the frame's result.

    ``llr``/``frames``: the rival's score and frames before this one. When the rival wins, the
    frame's result is the rival's (its update is the one the kept state holds)."""
    iterations = result.iterations + r_result.iterations
    # log Bayes factor of the rival over the main hypothesis: the sum of their predictive log-likelihoods
    llr = llr + r_result.info.log_likelihood - result.info.log_likelihood
    frames += 1
    decisive = 0.5 * _lr_gate(model.n)
    if llr > decisive or (frames >= RIVAL_FRAMES and llr > 0.0):
        return rival._replace(rival=None), r_result._replace(iterations=iterations, reacquired=True)
    if llr < -decisive or frames >= RIVAL_FRAMES:
        return main, result._replace(iterations=iterations)
    return main._replace(rival=rival, rival_llr=llr, rival_frames=frames), result._replace(iterations=iterations)


def _restart(restart: FilterState, frames: tuple[tuple[np.ndarray, float], ...], k: int, model: SurrogateModel,
             cfg: FilterConfig, max_iter: int) -> tuple[FilterState | None, TrackResult | None]:
    """The rival of a run of outliers: ``restart`` updated on the run's ``frames`` ((z (m,) um, speed rad/s),
    the current frame last) that it accepts, and the current frame's result (its predictive log-likelihood
    is the race's first score); (None, None) when it gates the current frame (the run ends in a frame that
    no state seen from ``restart`` explains either: nothing to restart to).

    A frame of the run the rival gates is predicted over, out of its window and pending (the model
    misfits some frames even from the prior, 12 of the rig's 543 per condition; the run may also
    begin before the change): one such frame must not keep it from starting."""
    rival, iters, r = restart._replace(k=k - len(frames)), 0, None
    for z_j, w_j in frames:
        new, r = _track_one(rival, z_j, w_j, model, cfg, False, max_iter)
        iters += r.iterations
        rival = new if r.info.updated else predict(rival)
    if not r.info.updated:
        return None, None
    return rival, r._replace(iterations=iters)


def _grid_restart(frames: tuple[tuple[np.ndarray, float], ...], k: int, model: SurrogateModel, cfg: FilterConfig,
                  max_iter: int) -> tuple[FilterState | None, TrackResult | None, GridState]:
    """The rival of a run of outliers for a model with a grid: started from the grid posterior of the run's
    frames before the current one (the mode check's grid, during the run), then updated on the current
    frame, whose result is the race's first score; (None, None, grid) when it gates that frame."""
    head, (z, w) = frames[:-1], frames[-1]
    gs = grid_from_frames(head, model, make_grid(model), cfg.sensor_var)
    x0, P0 = grid_moments(gs, make_grid(model), basin=True)
    rival = start_state(x0, P0, gs.speeds, model, cfg, k - 1)
    new, r = _track_one(rival, z, w, model, cfg, False, max_iter)
    if not r.info.updated:
        return None, None, gs
    return new, r._replace(iterations=r.iterations + len(head)), gs


def _track_one(state: FilterState, z, speed_rad_s: float, model: SurrogateModel, cfg: FilterConfig,
               predict_only: bool, max_iter: int) -> tuple[FilterState, TrackResult]:
    """One hypothesis: predict, iterated update, outlier runs, the mode check after a run."""
    state = predict(state)
    if predict_only or z is None:
        return state, TrackResult(None, None, 0)
    first: list[np.ndarray] = []

    def evaluate(x: np.ndarray):
        ev = model.evaluate(x, speed_rad_s)
        if not first:
            first.append(ev.h)
        return ev.h, ev.H, ev.Hc, ev.var

    state, info, iters = iterated_update(state, z, evaluate, cfg.sensor_var, cfg, max_iter=max_iter)
    if not info.updated:
        return state._replace(pending=(*state.pending, (z, float(speed_rad_s)))), TrackResult(info, first[0], iters)
    pending = state.pending
    if not pending:
        return state, TrackResult(info, first[0], iters)
    # a run of outliers ended: the jump is absorbed, its excess corrections leave the window
    state = adapt_q(state._replace(pending=(), window=()), None, cfg)
    if len(pending) < MODE_CHECK_RUN:
        return state, TrackResult(info, first[0], iters)
    frames = (*pending[1:][-MODE_CHECK_FRAMES + 1 :], (z, float(speed_rad_s)))
    gs = grid_from_frames(frames, model, make_grid(model), cfg.sensor_var)
    iters += len(frames)
    x0, P0 = grid_moments(gs, make_grid(model), basin=True)
    d = x0 - state.x
    if float(d @ np.linalg.solve(state.P + P0, d)) > _lr_gate(model.n):
        # the grid's mode is another state: track both and let the next frames decide
        return state._replace(rival=start_state(x0, P0, gs.speeds, model, cfg, state.k)), \
            TrackResult(info, first[0], iters, grid=gs)
    return state, TrackResult(info, first[0], iters, grid=gs)


def _lr_gate(n: int) -> float:
    return chi2_ppf(0.999, n)  # cached there

