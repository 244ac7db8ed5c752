"""One received item in, at most one output record out: the stages after the link, timed.

    Received -> (status / decode error: counted) -> spectrum (block) or summary -> checks
             -> measurement z -> filter (update, predict-only or untouched) -> estimate record

A frame is **not diagnosed** (its record says so, the filter is untouched) when a channel the
bundle's outputs use is clipped or reports a sensor fault, its node's last status is FAULT,
its speed is below the minimum, its 1X could not be found or is ambiguous, or it lacks the
channels/phase the bundle's outputs need. It is **predict-only** (the covariance grows, the
mean stays) when its speed or 1X lies outside the surrogate's training domain, or when
finishing the update would overrun the time budget (the update's cost is predicted from a
running mean of past updates). One filter per node.

A node's first ``acquire_frames`` diagnosed frames are scored on a grid of the state domain
(acquire.py: from the broad prior one frame of 1X amplitudes can fit more than one state); the
filter then starts from the grid posterior around its mode (with ``acquire_frames`` = 0 it starts
from the bundle's prior, and restarts from it during a run of outliers; with a grid it restarts
from the grid posterior of the run's frames: tracker.py). Until then, and until the filter
has accepted ``settle_frames`` updates in a row, records carry ``acquiring`` and the alarm is
held (once per node: later outliers are flagged as such).

Ambiguity (docs/edge.md, "Ambiguous frames"): when the grid posterior at the first fix, or the
tracker's mode check after a jump, has more than ``AMBIGUITY_MASS`` of its mass outside the
basin handed to the filter, the node keeps that grid, adds each accepted frame to it, and its
records carry ``ambiguous`` with the grid mixture's intervals and P(exceed) (the alarm steps on
that P), until the mass outside the basin falls below the threshold; the filter is then
restarted from the grid's one mode if it is not already there (outside the chi-square 0.999
ellipse of their two covariances). Only frames at a new speed (``AMBIGUITY_SPEED_STEP``) are
added, and what an ambiguous grid shows is computed once per change (``Ambiguity``). Once the
filter has moved out of where it was when the grid last took a frame (the state changed: a
growing imbalance at one speed), the grid is rebuilt from the last ``AMBIGUITY_REBUILD_FRAMES``
accepted frames instead, so that what the records show follows the state.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from firmware_protocol import AccelBlock, DecodeError, Status, Summary1X

from .acquire import (
    AMBIGUITY_MASS,
    GridState,
    Mixture,
    grid_from_frames,
    grid_mixture,
    grid_step,
    make_grid,
    mixture_moments,
)
from .bundle import Bundle
from .ekf import FilterState
from .estimate import (
    AlarmState,
    alarm_config,
    alarm_step,
    exceed_probability,
    mixture_exceed_probability,
    mixture_summary,
    parameter_summary,
)
from .latency import LatencyWindow
from .protocol import (
    NodeHealth,
    Received,
    SeqTracker,
    clipped_channels,
    faulty_channels,
    summary_displacement_um,
)
from .spectrum import OneX, check_one_x, one_x
from .stats import chi2_ppf
from .surrogate import SurrogateModel
from .tracker import TrackResult, filter_config, prior, start_state, track

__all__ = ["Settings", "Counters", "NodeState", "Ambiguity", "Pipeline", "latency_percentiles", "AMBIGUITY_SPEED_STEP",
           "AMBIGUITY_REBUILD_FRAMES",
           "DEFAULT_ACQUIRE_FRAMES"]

log = logging.getLogger("edge_runtime")

DEFAULT_ACQUIRE_FRAMES = 3
"""Grid frames of a node's first fix when neither the settings nor the bundle (``filter.acquire_frames``) say."""

MIN_SPEED_FRAC = 0.1
"""Default minimum speed for diagnosis, fraction of the top of the bundle's speed domain."""


AMBIGUITY_SPEED_STEP = 0.005
"""A frame is added to an ambiguous node's grid only when its speed differs from every speed the grid
holds by more than this fraction: the grid's surrogate error is shared by its frames (acquire.py), so
another frame at a speed it holds adds only the sensor noise's averaging, and costs a 1024-row ONNX call."""
AMBIGUITY_REBUILD_FRAMES = 2
"""Accepted frames a stale ambiguous grid is rebuilt from (``Pipeline._follow_ambiguity``). The grid is
a static model's posterior, so the window trades lag behind a changing state against averaging;
measured on ``growth`` (steady speed, the imbalance x12 in 90 s), magnitude coverage of the 95 %
interval after 5 frames for windows of 1 / 2 / 3 / 4 frames: 1.00 / 0.95 / 0.84 / 0.67 (seed 0;
0.95 / 0.83-0.86 / 0.64-0.67 for 2 / 3 / 4 on seeds 1-2). 2: the shortest window that holds two
speeds when the speed varies, so that a changing state can still resolve the ambiguity."""


class Ambiguity(NamedTuple):
    """A node's grid posterior while ambiguous, and what its records show (computed when it changes)."""

    grid: GridState
    speeds: tuple[float, ...]
    """Speeds of the frames the grid holds, rad/s."""
    shown: tuple[np.ndarray, np.ndarray]
    """(mean (n,), covariance (n, n)) of the whole grid mixture."""
    parameters: dict
    """The record's parameters: the mixture's 95 % intervals (estimate.mixture_summary)."""
    p_exceed: float
    """The mixture's P(exceed)."""
    outside: float
    """Mass outside the handed-over basin, 0-1."""
    anchor: tuple[np.ndarray, np.ndarray] | None = None
    """(mean (n,), covariance (n, n)) of the filter when the grid last took a frame: a filter that has
    moved out of it since (chi-square 0.999) means the state changed, and the grid's frames are stale."""


class NodeState(NamedTuple):
    """One node's diagnosis: its filter, its grid posterior while acquiring, its alarm."""

    filter: FilterState
    grid: GridState | None
    """The first fix's grid posterior (acquire.py) until the filter takes over; then None."""
    alarm: AlarmState
    streak: int
    """Accepted filter updates in a row since the filter took over (saturates once settled)."""
    ambiguity: Ambiguity | None = None
    """The grid posterior kept after the filter took over while it is ambiguous (mass outside the
    filter's basin > ``AMBIGUITY_MASS``); accepted frames at new speeds are added to it. None otherwise."""
    recent: tuple[tuple[np.ndarray, float], ...] = ()
    """The last ``AMBIGUITY_REBUILD_FRAMES`` frames the filter accepted since its last outlier (z (m,) um,
    speed rad/s): what a stale ambiguous grid is rebuilt from."""


@dataclass(frozen=True)
class Settings:
    """Runtime settings (None: from the bundle)."""

    budget_s: float | None = None
    """Per-frame time budget, s (default: the bundle's time_budget_s)."""
    min_speed_rad_s: float | None = None
    """Frames slower than this are not diagnosed, rad/s (default: 10 % of the speed domain's top)."""
    consider: bool = True
    """Carry the influential parameters' posterior as consider parameters (False: fixed at their mean)."""
    p_on: float = 0.95
    p_off: float = 0.5
    seed: int = 0
    """Seed of the alarm's fixed draws (multi-plane bundles only)."""
    settle_frames: int = 5
    """Accepted filter updates in a row, after the grid's first fix, before a node counts as acquired."""
    acquire_frames: int | None = None
    """Diagnosed frames scored on the state grid before the filter starts (0: start from the prior);
    None: the bundle's ``filter.acquire_frames``, else ``DEFAULT_ACQUIRE_FRAMES`` (a bundle linear in its
    state says 0: its posterior is one Gaussian, and the grid would hold the consider parameters at their mean)."""


@dataclass
class Counters:
    """What happened since start-up; ``summary()`` is the last JSON line."""

    received: int = 0
    frames: int = 0
    diagnosed: int = 0
    predict_only: int = 0
    status_frames: int = 0
    other_frames: int = 0
    outliers: int = 0
    over_budget: int = 0
    filter_errors: int = 0
    dropped: int = 0
    reconnects: int = 0
    skipped: Counter = field(default_factory=Counter)
    decode_errors: Counter = field(default_factory=Counter)
    latencies_ms: LatencyWindow = field(default_factory=LatencyWindow)
    """The frames' wall-time latencies (latency_ms.total), ms: the last ``WINDOW_FRAMES`` and the maximum."""
    cpu_ms: LatencyWindow = field(default_factory=LatencyWindow)
    """Each frame's CPU time, ms (latency_ms.cpu), beside the wall times in ``latencies_ms``."""


def latency_percentiles(values: list[float]) -> dict[str, float | None]:
    """p50, p99 and max of latencies, ms (None when there are none)."""
    if not values:
        return {"p50_ms": None, "p99_ms": None, "max_ms": None}
    a = np.asarray(values)
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}


class Pipeline:
    """Holds the bundle's model, one filter per node and the counters; ``handle`` one item at a time."""

    def __init__(self, bundle: Bundle, settings: Settings = Settings()) -> None:
        self.bundle = bundle
        self.settings = settings
        self.model = SurrogateModel(bundle)
        self.cfg = filter_config(bundle, self.model, consider=settings.consider)
        self.alarm_cfg = alarm_config(bundle.config, self.model.state_names, np.random.default_rng(settings.seed),
                                      p_on=settings.p_on, p_off=settings.p_off)
        self.budget_s = float(bundle.config["time_budget_s"] if settings.budget_s is None else settings.budget_s)
        if self.budget_s <= 0:
            raise ValueError(f"budget {self.budget_s} s must be > 0")
        top = self.model.speed_domain[1]
        self.min_speed = MIN_SPEED_FRAC * top if settings.min_speed_rad_s is None else settings.min_speed_rad_s
        by = {i["name"]: i for i in bundle.config["inputs"]}
        self.units = [by[s]["unit"] for s in self.model.state_names]
        self.nodes: dict[int, NodeState] = {}
        self.grid = make_grid(self.model)
        f = bundle.config["filter"]
        self.acquire_frames = int(f.get("acquire_frames", DEFAULT_ACQUIRE_FRAMES) if settings.acquire_frames is None
                                  else settings.acquire_frames)
        # a node that starts from the prior restarts from it during a run of outliers (tracker.py)
        self.restart = prior(bundle, self.model) if self.acquire_frames == 0 else None
        self.counters = Counters()
        self.seq = SeqTracker()
        self.health = NodeHealth()
        self._update_s = 0.0  # running mean of an update's cost, s

    def _node(self, node: int) -> NodeState:
        if node not in self.nodes:
            grid = GridState(np.zeros(len(self.grid.points)), 0) if self.acquire_frames > 0 else None
            self.nodes[node] = NodeState(prior(self.bundle, self.model), grid, AlarmState(), 0)
        return self.nodes[node]

    def observe(self, rec: Received) -> str | None:
        """Count seq gaps of a frame as it comes off the link (before any queue, so drops are not
        losses); its SeqTracker status, None for a decode error."""
        if isinstance(rec.item, DecodeError):
            return None
        return self.seq.update(rec.node, rec.item)

    def handle(self, rec: Received, decode_s: float = 0.0, *, seq_status: str | None = None,
               decode_cpu_s: float | None = None) -> dict | None:
        """Process one received item; the estimate record of a frame with a 1X, else None.

        ``decode_s``: wall time its decoding took, s (``decode_cpu_s``: the decoding thread's CPU
        time, s; default ``decode_s``). ``seq_status``: what :meth:`observe` said when the
        runner's reader saw it; None: observe now. A duplicate (the same seq twice: a repeated
        transmission) is not diagnosed, so one measurement never counts twice.
        """
        t0 = time.perf_counter()
        cpu0 = time.thread_time()
        c = self.counters
        c.received += 1
        item = rec.item
        if isinstance(item, DecodeError):
            c.decode_errors[item.kind.value] += 1
            return None
        if seq_status is None:
            seq_status = self.seq.update(rec.node, item)
        if isinstance(item, Status):
            c.status_frames += 1
            self.health.update(rec.node, item)
            return None
        if not isinstance(item, AccelBlock | Summary1X):  # device info, or a type this runtime does not use
            c.other_frames += 1
            return None
        c.frames += 1
        flags: list[str] = []
        onex: OneX | None = None
        try:
            if isinstance(item, AccelBlock):
                onex = one_x(item)
            elif isinstance(item, Summary1X):
                disp, has_phase = summary_displacement_um(item)
                onex = check_one_x(OneX(disp, float(item.speed_rad_s), "summary", has_phase))
        except ValueError:
            flags.append("no_1x")
        t_spec = time.perf_counter()
        z = None
        if onex is not None:
            flags += list(onex.flags)
            if onex.speed_rad_s < self.min_speed:
                flags.append("below_min_speed")
            try:
                z = self.model.measurement(onex)
            except ValueError:
                flags.append("missing_channel_or_phase")
        used = self.model.channels_needed  # the channels the bundle's outputs use (<= 8: checked as Python lists)
        if any(clipped_channels(item).tolist()[:used]):
            flags.append("clipped")
        if any(faulty_channels(item).tolist()[:used]):
            flags.append("channel_fault")
        if self.health.is_fault(rec.node):
            flags.append("node_fault")
        if seq_status == "duplicate":
            flags.append("duplicate")
        node = self._node(rec.node)
        state, alarm, streak = node.filter, node.alarm, node.streak
        diagnosed = not flags
        result, shown, updated, amb = None, (state.x, state.P), False, None
        if diagnosed:
            ood = self.model.out_of_domain(z, onex.speed_rad_s)
            elapsed = decode_s + (time.perf_counter() - t0)
            late = elapsed + self._update_s > self.budget_s
            flags += ood + (["over_budget"] if late else [])
            c.diagnosed += 1
            if node.grid is not None and not (ood or late):
                try:
                    node, shown, amb = self._acquire(node, z, onex.speed_rad_s)
                    state, updated = node.filter, True
                except (np.linalg.LinAlgError, FloatingPointError) as err:
                    # as in _track: the grid is kept as it was, the frame is flagged, the run goes on
                    log.warning("node %d seq %d: grid first fix failed (%s); frame not used", rec.node, item.seq, err)
                    c.filter_errors += 1
                    flags.append("filter_error")
                result = TrackResult(None, None, 1)
            elif node.grid is not None:
                c.predict_only += 1
            else:
                state, result = self._track(rec, item, state, z, onex.speed_rad_s, bool(ood or late), flags)
                shown = (state.x, state.P)
                if result.info is not None:
                    updated = result.info.updated
                    # an outlier empties it: a rebuilt grid must not mix frames from before a jump with those after
                    recent = (*node.recent, (z, float(onex.speed_rad_s)))[-AMBIGUITY_REBUILD_FRAMES:] if updated else ()
                    try:
                        ambiguity, state = self._follow_ambiguity(node.ambiguity, state, result, z, onex.speed_rad_s,
                                                                  recent)
                    except (np.linalg.LinAlgError, FloatingPointError) as err:
                        log.warning("node %d seq %d: ambiguity grid failed (%s); kept", rec.node, item.seq, err)
                        c.filter_errors += 1
                        flags.append("filter_error")
                        ambiguity = node.ambiguity
                    node, shown = node._replace(ambiguity=ambiguity, recent=recent), (state.x, state.P)
                    # once acquired, a node stays acquired: outliers after a step change are flagged as such
                    settled = streak >= self.settings.settle_frames
                    streak = streak + 1 if updated else (streak if settled else 0)
                else:
                    c.predict_only += 1
        else:
            for f in flags:
                c.skipped[f] += 1
        if node.grid is None:
            amb = node.ambiguity
        if amb is not None:
            # the filter's mode is not the only one: intervals, P(exceed) and alarm from the whole grid mixture
            flags.append("ambiguous")
            shown, p = amb.shown, amb.p_exceed
        else:
            p = exceed_probability(shown[0], shown[1], self.model.low, self.model.high, self.alarm_cfg)
        if node.grid is not None or streak < self.settings.settle_frames:
            flags.append("acquiring")
        elif diagnosed:
            alarm = alarm_step(alarm, p, item.seq, self.alarm_cfg)
        self.nodes[rec.node] = node._replace(filter=state, alarm=alarm, streak=streak)
        t_end = time.perf_counter()
        # CPU time of this frame's work (decode in its thread + the stages here): unlike the
        # wall time it leaves out waits for a core or the GIL, what a loaded machine adds
        cpu_ms = 1e3 * ((decode_s if decode_cpu_s is None else decode_cpu_s) + time.thread_time() - cpu0)
        total_ms = 1e3 * (decode_s + t_end - t0)
        if total_ms > 1e3 * self.budget_s:
            c.over_budget += 1
            if "over_budget" not in flags:
                flags.append("over_budget")
        c.latencies_ms.append(total_ms)
        c.cpu_ms.append(cpu_ms)
        return self._record(rec, item, onex, z, shown, amb, result, updated, p, alarm, diagnosed, flags,
                            {"decode": 1e3 * decode_s, "spectrum": 1e3 * (t_spec - t0),
                             "filter": 1e3 * (t_end - t_spec), "total": total_ms, "cpu": cpu_ms})

    def _ambiguity(self, grid: GridState, speeds: tuple[float, ...]) -> tuple[Ambiguity | None, Mixture]:
        """(what an ambiguous grid shows, or None when its mass outside the basin is <= the threshold; its mixture)."""
        mix = grid_mixture(grid, self.grid)
        if mix.outside <= AMBIGUITY_MASS:
            return None, mix
        x, P = mixture_moments(mix, basin=False)
        low, high = self.model.low, self.model.high
        params = mixture_summary(self.model.state_names, self.units, mix, x, P, low, high)
        p = mixture_exceed_probability(mix, low, high, self.alarm_cfg)
        return Ambiguity(grid, speeds, (x, P), params, p, mix.outside), mix

    def _acquire(self, node: NodeState, z: np.ndarray, speed: float) -> tuple[NodeState, tuple, Ambiguity | None]:
        """One frame into the grid posterior; after ``acquire_frames`` frames the filter starts from it
        (the grid is kept as the node's ambiguity while its mass outside the basin is above the threshold)."""
        grid = grid_step(node.grid if node.grid.frames else None, z, speed, self.model, self.grid, self.cfg.sensor_var)
        amb, mix = self._ambiguity(grid, grid.speeds)
        shown = mixture_moments(mix, basin=False)
        if grid.frames < self.acquire_frames:
            return node._replace(grid=grid), shown, amb
        x0, P0 = mixture_moments(mix, basin=True)
        state = start_state(x0, P0, grid.speeds, self.model, self.cfg)
        amb = None if amb is None else amb._replace(anchor=(state.x, state.P))
        return node._replace(filter=state, grid=None, ambiguity=amb), shown, amb

    def _follow_ambiguity(self, amb: Ambiguity | None, state: FilterState, result: TrackResult,
                          z: np.ndarray, speed: float,
                          recent: tuple[tuple[np.ndarray, float], ...]) -> tuple[Ambiguity | None, FilterState]:
        """(ambiguity kept, filter state) after a filter step.

        A mode check's grid replaces the one kept. After an accepted frame: when the filter has moved
        out of where it was when the kept grid last took a frame (its ``anchor``: chi-square 0.999 of
        the two covariances), the state has changed since the grid's frames (a growing imbalance at
        one speed), and the grid is rebuilt from the node's ``recent`` accepted frames; otherwise a
        frame at a new speed is added to it. Why: the grid is a static model's posterior; kept as it
        was, at one steady speed it showed the first fix's magnitude for as long as the speed stayed,
        and the alarm never rose (``growth`` scenario: 1/13 of the true magnitude at the end). When
        the grid resolves (mass outside its basin <= the threshold), the filter is restarted from that
        basin unless it already lies in it.
        """
        if result.grid is not None:
            new = self._ambiguity(result.grid, result.grid.speeds)[0]
            return (None if new is None else new._replace(anchor=(state.x, state.P))), state
        if amb is None or not result.info.updated:
            return amb, state
        if amb.anchor is not None and self._moved(state, amb.anchor):
            grid = grid_from_frames(recent, self.model, self.grid, self.cfg.sensor_var)
            speeds = grid.speeds
        elif np.min(np.abs(np.asarray(amb.speeds) - speed)) <= AMBIGUITY_SPEED_STEP * speed:
            return amb, state
        else:
            grid = grid_step(amb.grid, z, speed, self.model, self.grid, self.cfg.sensor_var)
            speeds = (*amb.speeds, float(speed))
        new, mix = self._ambiguity(grid, speeds)
        if new is not None:
            return new._replace(anchor=(state.x, state.P)), state
        x0, P0 = mixture_moments(mix, basin=True)
        if self._moved(state, (x0, P0)):
            state = start_state(x0, P0, grid.speeds, self.model, self.cfg, state.k)
        return None, state

    def _moved(self, state: FilterState, ref: tuple[np.ndarray, np.ndarray]) -> bool:
        """Whether the filter's mean lies outside the chi-square 0.999 ellipse of (its P + ref's) around ref's mean."""
        d = state.x - ref[0]
        return float(d @ np.linalg.solve(state.P + ref[1], d)) > chi2_ppf(0.999, self.model.n)

    def _track(self, rec, item, state, z, speed, predict_only, flags):
        """The EKF step, with numerical trouble turned into a flag."""
        c = self.counters
        t_f = time.perf_counter()
        try:
            state, result = track(state, z, speed, self.model, self.cfg, predict_only=predict_only,
                                  restart=self.restart, grid_restart=self.acquire_frames > 0)
        except (np.linalg.LinAlgError, FloatingPointError) as err:
            # numerical trouble (S not positive definite): keep the state, predict only, say so
            log.warning("node %d seq %d: filter update failed (%s); predict-only", rec.node, item.seq, err)
            c.filter_errors += 1
            flags.append("filter_error")
            return track(state, None, speed, self.model, self.cfg, predict_only=True)
        if result.info is not None:
            self._update_s += 0.1 * ((time.perf_counter() - t_f) - self._update_s)
            if not result.info.updated:
                flags.append("outlier")
                c.outliers += 1
            if result.info.clipped:
                flags.append("clipped_to_domain")
        return state, result

    def _record(self, rec, item, onex, z, shown, amb, result, updated, p, alarm, diagnosed, flags, latency) -> dict:
        info = None if result is None else result.info
        one_x_list = []
        if onex is not None:
            for ch, d in enumerate(onex.displacement_um):
                lag = float(np.degrees(np.mod(-np.angle(d), 2 * np.pi))) if onex.phase_referenced else None
                one_x_list.append({"channel": ch, "amplitude_um": float(abs(d)), "phase_lag_deg": lag})
        return {
            "type": "estimate",
            "node": rec.node,
            "seq": item.seq,
            "sensor_time_us": item.timestamp_us,
            "wall_time": time.time(),
            "speed_rad_s": None if onex is None else float(onex.speed_rad_s),
            "method": None if onex is None else onex.method,
            "one_x": one_x_list,
            "measurement_um": None if z is None else [float(v) for v in z],
            "prediction_um": None if result is None or result.h is None else [float(v) for v in result.h],
            "parameters": parameter_summary(self.model.state_names, self.units, shown[0], shown[1],
                                            self.model.low, self.model.high) if amb is None else amb.parameters,
            "p_exceed": p,
            "threshold": self.alarm_cfg.threshold,
            "alarm": "alarm" if alarm.active else "ok",
            "diagnosed": diagnosed,
            "updated": bool(updated),
            "nis": None if info is None else float(info.nis),
            "onnx_calls": 0 if result is None else result.iterations,
            "latency_ms": latency,
            "flags": flags,
        }

    def summary(self) -> dict:
        """The run's counters as one JSON-able record (the last output line)."""
        c = self.counters
        return {
            "type": "summary",
            "received": c.received,
            "frames": c.frames,
            "diagnosed": c.diagnosed,
            "predict_only": c.predict_only,
            "skipped": dict(c.skipped),
            "outliers": c.outliers,
            "status_frames": c.status_frames,
            "other_frames": c.other_frames,
            "reboots": self.seq.reboots,
            "decode_errors": dict(c.decode_errors),
            "lost": self.seq.lost,
            "out_of_order": self.seq.out_of_order,
            "duplicates": self.seq.duplicates,
            "dropped": c.dropped,
            "reconnects": c.reconnects,
            "over_budget": c.over_budget,
            "filter_errors": c.filter_errors,
            "budget_ms": 1e3 * self.budget_s,
            **c.latencies_ms.percentiles(),
            **{f"cpu_{k}": v for k, v in c.cpu_ms.percentiles().items() if k != "max_ms"},
            "latency_window_frames": len(c.latencies_ms),
        }
