"""One frame through the filter: the bundle's model (surrogate.py) and the EKF step (ekf.py) joined.

``track(state, z, speed, model, cfg)`` evaluates h, H, H_c and the BVS variance at the
predicted state in one ONNX call, builds R = diag(sigma_s^2 + sigma_BVS^2), and updates.
``predict_only`` is the path for frames that must not move the state (out of domain, over
budget): the covariance still grows by Q.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .bundle import Bundle
from .ekf import FilterConfig, FilterState, StepInfo, initial_state, iterated_update, predict
from .surrogate import SurrogateModel

__all__ = ["filter_config", "prior", "track", "TrackResult", "MAX_ITER"]

MAX_ITER = 5
"""Most linearisations per update (iterated EKF)."""


class TrackResult(NamedTuple):
    """What one frame did to the filter."""

    info: StepInfo | None
    """Update diagnostics; None for a predict-only frame."""
    h: np.ndarray | None
    """(m,) prediction at the predicted state, um; None for a predict-only frame."""
    iterations: int
    """Linearisations (ONNX calls) the update used; 0 for a predict-only frame."""


def filter_config(
    bundle: Bundle,
    model: SurrogateModel,
    *,
    consider: bool = True,
    window: int | None = None,
    gate_prob: float = 0.999,
) -> FilterConfig:
    """Filter settings from the bundle: domain, process-noise floor, consider covariance, sensor noise.

    ``consider=False`` drops the consider parameters' uncertainty (P_cc = 0): they
    are then fixed values, which is what the consider term is measured against.
    """
    f = bundle.config["filter"]
    n_window = int(f["adaptation"].get("window_frames", 20)) if window is None else window
    floor = np.asarray(f["process_noise_floor"], dtype=float)
    if floor.shape != (model.n,):
        raise ValueError(f"process_noise_floor has {floor.size} entries, the state has {model.n}")
    P_cc = model.c_cov if consider else np.zeros_like(model.c_cov)
    sensor = float(bundle.config["sensor_noise_um"])
    return FilterConfig(model.low, model.high, floor, P_cc, sensor**2, n_window, gate_prob)


def prior(bundle: Bundle, model: SurrogateModel) -> FilterState:
    """The bundle's initial state and covariance, Q at the floor."""
    f = bundle.config["filter"]
    return initial_state(np.asarray(f["initial_state"]), np.asarray(f["initial_cov"]), model.p,
                         np.asarray(f["process_noise_floor"]))


def track(
    state: FilterState,
    z: np.ndarray | None,
    speed_rad_s: float,
    model: SurrogateModel,
    cfg: FilterConfig,
    *,
    predict_only: bool = False,
    max_iter: int = MAX_ITER,
) -> tuple[FilterState, TrackResult]:
    """Predict, then (unless ``predict_only`` or z is None) update with z (m,) um at speed rad/s.

    The update is the iterated one (ekf.iterated_update, ``max_iter`` 1: the plain EKF update).
    """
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
    return state, TrackResult(info, first[0], iters)
