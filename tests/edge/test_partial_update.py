"""The partial-update Schmidt-Kalman filter (ekf.py, ``consider_update`` = beta): beta = 1 is the augmented EKF,
every beta's covariance is the covariance of its estimate (Monte Carlo on a linear model)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import stats

from edge_runtime.ekf import FilterConfig, initial_state, predict, update
from edge_runtime.errors import ConfigError
from edge_runtime.tracker import filter_config


def test_full_update_equals_filterpy_on_the_augmented_state(bundle, model):
    """beta = 1: x and the consider parameters c are one state [x; dc] of filterpy's EKF, h linear in dc."""
    from filterpy.kalman import ExtendedKalmanFilter

    n, p = model.n, model.p
    rng = np.random.default_rng(3)
    cfg = filter_config(bundle, model, window=0, gate_prob=1.0 - 1e-15, consider_update=1.0)
    state = initial_state(np.array([4e-4, 0.7]), np.diag([1e-8, 0.01]), p, cfg.q_floor)
    ekf = ExtendedKalmanFilter(dim_x=n + p, dim_z=2)
    ekf.x = np.concatenate([state.x, np.zeros(p)])
    ekf.P = np.block([[state.P, np.zeros((n, p))], [np.zeros((p, n)), cfg.P_cc]])
    ekf.F, ekf.Q = np.eye(n + p), np.diag(np.concatenate([cfg.q_floor, np.zeros(p)]))
    truth = np.array([4.3e-4, 0.75])
    for _ in range(30):
        speed = rng.uniform(500, 3500)
        z = model.predict(truth, speed)[0] + rng.normal(0, 0.02, 2)
        state = predict(state)
        ev = model.evaluate(state.x, speed)
        R = np.diag(cfg.sensor_var + ev.var)
        state, info = update(state, z, ev.h, ev.H, ev.Hc, R, cfg)
        ekf.predict()
        Ha = np.concatenate([ev.H, ev.Hc], axis=1)
        ekf.update(z, HJacobian=lambda a, Ha=Ha: Ha, Hx=lambda a, ev=ev: ev.h + ev.Hc @ a[n:], R=R)
        assert info.updated
        np.testing.assert_allclose(state.x, ekf.x[:n], rtol=1e-9, atol=0)
        sd_c = np.sqrt(np.diag(cfg.P_cc))
        np.testing.assert_allclose(state.dc / sd_c, ekf.x[n:] / sd_c, rtol=0, atol=1e-7)
        Pa = np.block([[state.P, state.C], [state.C.T, state.P_cc]])
        scale = np.sqrt(np.outer(np.diag(ekf.P), np.diag(ekf.P)))
        np.testing.assert_allclose(Pa / scale, ekf.P / scale, rtol=0, atol=1e-9)
    # after 30 frames at several speeds the clearances are learnt: their covariance shrank
    assert np.all(np.diag(state.P_cc) < np.diag(cfg.P_cc))


def test_beta_0_is_the_schmidt_filter_that_never_touches_the_consider_parameters(bundle, model):
    from edge_runtime.tracker import CONSIDER_UPDATE

    assert filter_config(bundle, model).consider_update == CONSIDER_UPDATE  # the default bundle names none
    cfg = filter_config(bundle, model, consider_update=0.0)
    state = predict(initial_state(np.array([4e-4, 0.7]), np.diag([1e-8, 0.01]), model.p, cfg.q_floor))
    ev = model.evaluate(state.x, 3000.0)
    state, _ = update(state, ev.h + 0.05, ev.h, ev.H, ev.Hc, np.diag(cfg.sensor_var + ev.var), cfg)
    assert state.dc is None and state.P_cc is None and np.any(state.C != 0)


@pytest.mark.parametrize("beta", [0.0, 0.5, 1.0])
def test_each_weight_reports_the_covariance_of_its_estimate(beta):
    """Linear model z = H x + H_c c + v, truths from the prior: the augmented error's NEES is chi-square(n + p)."""
    rng = np.random.default_rng(11)
    n, p, m, runs, frames = 2, 2, 2, 1500, 4
    P0, Pcc = np.diag([1.0, 0.5]), np.array([[0.4, 0.1], [0.1, 0.3]])
    cfg = FilterConfig(np.full(n, -1e9), np.full(n, 1e9), np.zeros(n), Pcc, 0.0, window=0, gate_prob=1.0,
                       consider_update=beta)
    Hs = [rng.normal(size=(m, n)) for _ in range(frames)]
    Hcs = [rng.normal(size=(m, p)) for _ in range(frames)]
    R = np.diag([0.2, 0.3])
    Lr, L0, Lc = np.linalg.cholesky(R), np.linalg.cholesky(P0), np.linalg.cholesky(Pcc)
    nees = np.empty(runs)
    for r in range(runs):
        x, c = L0 @ rng.standard_normal(n), Lc @ rng.standard_normal(p)
        state = initial_state(np.zeros(n), P0, p, cfg.q_floor)
        for H, Hc in zip(Hs, Hcs, strict=True):
            z = H @ x + Hc @ c + Lr @ rng.standard_normal(m)
            state, _ = update(predict(state), z, np.zeros(m) + H @ state.x, H, Hc, R, cfg)
        dc = np.zeros(p) if state.dc is None else state.dc
        P_cc = Pcc if state.P_cc is None else state.P_cc
        e = np.concatenate([x - state.x, c - dc])
        Pa = np.block([[state.P, state.C], [state.C.T, P_cc]])
        nees[r] = e @ np.linalg.solve(Pa, e)
    lo, hi = stats.chi2.ppf([0.005, 0.995], runs * (n + p)) / runs
    assert lo < nees.mean() < hi
    if beta > 0:
        assert np.trace(P_cc) < np.trace(Pcc)  # the consider parameters learnt from the frames


def test_a_weight_outside_0_1_is_refused(bundle, model):
    bad = dataclasses.replace(bundle, config={**bundle.config, "filter": {**bundle.config["filter"],
                                                                         "consider_update": 1.5}})
    with pytest.raises(ConfigError, match=r"filter.consider_update = 1.5 must lie in \[0, 1\]"):
        filter_config(bad, model)


class _LinearModel:
    """h = H x + H_c c at every speed (H, H_c per speed), what tracker.start_state asks of a model."""

    def __init__(self, rng, speeds, n=2, p=2, m=2) -> None:
        self.n, self.p = n, p
        self.H = {w: rng.normal(size=(m, n)) for w in speeds}
        self.Hc = {w: rng.normal(size=(m, p)) for w in speeds}
        self.var = np.array([0.05, 0.1])

    def evaluate_speeds(self, x, speeds):
        from edge_runtime.surrogate import Evaluation

        return [Evaluation(h=self.H[w] @ x, H=self.H[w], Hc=self.Hc[w], var=self.var) for w in speeds]


def test_the_handover_carries_what_the_consider_parameters_do_to_the_first_fix():
    """A first fix made with c held at its mean: start_state's (P, C) is the covariance of its error with c's.

    Monte Carlo: c ~ N(0, P_cc), frames z_k = H_k x + H_c,k c + v_k; the fix x0 is the least-squares
    estimate with c = 0, P0 its covariance given c; the augmented error [x - x0; c] has NEES chi-square(n + p)
    with start_state's covariance, and far more with the plain one (P0, C = 0).
    """
    from edge_runtime.tracker import start_state

    rng = np.random.default_rng(5)
    speeds = (2900.0, 3000.0, 3100.0)
    model = _LinearModel(rng, speeds)
    n, p = model.n, model.p
    Pcc = np.array([[0.3, 0.1], [0.1, 0.2]])
    cfg = FilterConfig(np.full(n, -1e9), np.full(n, 1e9), np.zeros(n), Pcc, 0.01, window=0)
    R = np.diag(cfg.sensor_var + model.var)
    Lam = sum(model.H[w].T @ np.linalg.solve(R, model.H[w]) for w in speeds)
    P0 = np.linalg.solve(Lam, np.eye(n))
    st = start_state(np.zeros(n), P0, speeds, model, cfg)
    Pa = np.block([[st.P, st.C], [st.C.T, Pcc]])
    Pa_plain = np.block([[P0, np.zeros((n, p))], [np.zeros((p, n)), Pcc]])
    Lr, Lc = np.linalg.cholesky(R), np.linalg.cholesky(Pcc)
    runs = 3000
    nees, nees_plain = np.empty(runs), np.empty(runs)
    for r in range(runs):
        x, c = rng.normal(size=n), Lc @ rng.standard_normal(p)
        b = sum(model.H[w].T @ np.linalg.solve(R, model.H[w] @ x + model.Hc[w] @ c + Lr @ rng.standard_normal(2))
                for w in speeds)
        e = np.concatenate([x - np.linalg.solve(Lam, b), c])
        nees[r], nees_plain[r] = e @ np.linalg.solve(Pa, e), e @ np.linalg.solve(Pa_plain, e)
    lo, hi = stats.chi2.ppf([0.005, 0.995], runs * (n + p)) / runs
    assert lo < nees.mean() < hi
    assert nees_plain.mean() > 1.5 * hi
