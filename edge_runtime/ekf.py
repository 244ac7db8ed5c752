"""Adaptive Schmidt-Kalman EKF over the bundle's fault parameters: (state, info) = step(state, ...).

Model (random walk, per frame k):

    x_k = x_{k-1} + w_k,        w_k ~ N(0, Q_k)
    z_k = h(x_k, c, omega_k) + v_k,   v_k ~ N(0, R_k),  R_k = diag(sigma_s^2 + sigma_BVS^2(x_k))

with c the consider parameters (the bundle's influential parameters, posterior N(c_bar, P_cc)): a
Schmidt-Kalman ("consider") filter (Schmidt 1966; Simon, *Optimal State Estimation*, 2006,
sec. 7.5) keeps the cross-covariance C = cov(x, c) and the fixed P_cc, never updates c (unless
the partial update below is set), and so carries their uncertainty into every gain and
covariance, including its correlation from frame to frame, which a white term H_c P_cc H_c^T added to R would ignore.

Update (H = dh/dx, H_c = dh/dc at the predicted state, y = z - h(x^-)):

    S   = H P^- H^T + H C H_c^T + H_c C^T H^T + H_c P_cc H_c^T + R
    K   = (P^- H^T + C H_c^T) S^-1                  (a linear solve, no inverse; Cholesky for log det S)
    x^+ = x^- + K y
    [P^+ C^+; C^+T P_cc] = A P_aug A^T + [K; 0] R [K; 0]^T,   A = I - [K; 0] [H  H_c]

the Joseph form on the augmented covariance, valid for the consider gain [K; 0] that is not
the optimal gain of the augmented system, evaluated block by block:

    P^+ = ((I - K H) P - K H_c C^T) (I - K H)^T - C^+ (K H_c)^T + K R K^T,   C^+ = (I - K H) C - K H_c P_cc

With P_cc = 0 (and C = 0) it is the textbook EKF update.

Partial update of the consider parameters (``FilterConfig.consider_update`` = beta in [0, 1];
Brink, "Partial-update Schmidt-Kalman filter", J. Guidance, Control, and Dynamics 40(9), 2017):
the augmented state a = [x; c] gets the optimal gain K_a = P_a H_a^T S^-1 = [K; K_c], and the
consider part of the correction is applied with weight beta, gain K' = [K; beta K_c]:

    x^+ = x^- + K y,   c^+ = c^- + beta K_c y
    P_a^+ = (I - K' H_a) P_a (I - K' H_a)^T + K' R K'^T      (Joseph form: the covariance of any gain)

beta = 0 is the Schmidt filter above (c and P_cc never change); beta = 1 the EKF on the augmented
state. With beta > 0 the filter keeps its own c (as dc = c - c_bar) and P_cc in the state, and h
at c is taken to first order from the bundle's evaluation at c_bar: h(x, c) = h(x, c_bar) +
H_c dc (the consider parameters move by a few of their prior sd: H_c is a difference over one
sd). Why: the static posterior the filter approximates (docs/hil.md, "The online experiment")
learns the consider parameters from the frames, which the Schmidt filter by design does not;
a weight between 0 and 1 lets them learn without over-converging on a poorly observed
parameter, Brink's argument, here the surrogate's local error that would leak into them.

Process noise adaptation: innovation-based covariance matching over a sliding window
(Mohamed & Schwarz, "Adaptive Kalman filtering for INS/GPS", J. Geodesy 73, 193-203, 1999,
eq. 29: Q = (1/N) sum dx_j dx_j^T, dx_j = K_j y_j), with the part of each correction that the
filter's own prior uncertainty already explains removed, as in the covariance-matching
estimator of Myers & Tapley ("Adaptive sequential estimation with unknown noise statistics",
IEEE TAC 21(4), 520-523, 1976):

    q_j = K_j (y_j y_j^T - S0_j) K_j^T,   S0_j = S_j - H_j Q_{j-1} H_j^T
    Q_k = max(0, (1/N) sum_{j in window} q_j)   (eigenvalues clipped at 0), diagonal floored

(always divided by N: before the window is full, e.g. after a (re)start, the missing frames
count as no excess, so one noisy sample does not set Q on its own).

S0 is the innovation covariance without the process noise: an innovation no larger than the
prior P and R predict contributes nothing, a step in the truth contributes its excess. Why
not the plain form: E[K y y^T K^T] = K S K^T = P^- - P^+ whatever Q is, so one large but
expected correction (the first update after the grid first fix, whose P is a grid cell) sat in
the window for N frames and kept Q, and the intervals, inflated long after it (measured:
the location's process-noise std 5.7e-3 m per frame after the first fix, 10x the floor, and a
20-frame plateau after each step; docs/hil.md). Chosen because the bundle's adaptation
settings name a window (N frames), it needs no tuning constant beyond N, and it raises Q
exactly when the innovations exceed what the filter expects (the truth moves).

Iterated update (Bell & Cathey, "The iterated Kalman filter update as a Gauss-Newton method",
IEEE TAC 38(2), 1993): h is relinearised at the iterate x_i,

    x_{i+1} = x^- + K_i (z - h(x_i) - H_i (x^- - x_i)),

K_i from H_i, until the step is below ``tol`` standard deviations or ``max_iter`` is reached;
the covariance uses the last linearisation; no iteration when the first step is within
``ITERATE_ABOVE_STD`` = 1 posterior standard deviation (steps are measured in it).
``max_iter = 1`` is the EKF update above. The iterations move x only; with a partial update
(beta > 0) the consider correction is the last linearisation's. Why:
one frame's 1X is far more precise than the prior (a few hundredths of a micrometre against
micrometres), so a single linearisation at a distant prior mean can jump to a wrong point with
a collapsed covariance; Gauss-Newton iterations land on the posterior mode instead.

Gating: NIS = y^T S^-1 y beyond the chi-square quantile (m dof, ``gate_prob``) marks the frame an
outlier: the state is not updated (predict-only), but its excess correction still enters the
adaptation window, so a real step change inflates Q until it passes the gate.

Constraints: after the update the mean is clipped into the training domain [low, high] of each
state input (estimate projection with W = I, Simon 2010 "Kalman filtering with state
constraints: a survey", IET CTA 4(8)); the covariance is left as it is. A non-negative
magnitude is the case low = 0.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .stats import chi2_ppf

ITERATE_ABOVE_STD = 1.0
"""First-step size, in posterior standard deviations, above which the update is relinearised."""

__all__ = [
    "ITERATE_ABOVE_STD",
    "FilterConfig",
    "FilterState",
    "StepInfo",
    "initial_state",
    "predict",
    "update",
    "iterated_update",
    "adapt_q",
    "excess_correction",
]


@dataclass(frozen=True)
class FilterConfig:
    """Fixed settings of one filter (arrays are not modified)."""

    low: np.ndarray
    """(n,) lower bound of each state, its unit."""
    high: np.ndarray
    """(n,) upper bound of each state, its unit."""
    q_floor: np.ndarray
    """(n,) process-noise variance floor per frame, unit^2."""
    P_cc: np.ndarray
    """(p, p) covariance of the consider parameters, their unit^2 (zeros to ignore them)."""
    sensor_var: float
    """Sensor noise variance, um^2."""
    window: int = 20
    """Frames in the adaptation window (0: Q stays at the floor, the non-adaptive filter)."""
    gate_prob: float = 0.999
    """Chi-square probability of the outlier gate."""
    consider_update: float = 0.0
    """beta in [0, 1]: weight of the consider parameters' update (0: Schmidt filter, 1: augmented EKF)."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.consider_update <= 1.0:
            raise ValueError(f"consider_update={self.consider_update} must lie in [0, 1]")

    @functools.cached_property
    def bounds(self) -> list[tuple[float, float]]:
        """[(low_i, high_i)] as Python floats: the per-update domain check on n values (built once)."""
        return list(zip(np.asarray(self.low, dtype=float).tolist(), np.asarray(self.high, dtype=float).tolist(),
                        strict=True))

    def gate(self, m: int) -> float:
        """NIS above which an innovation of m components is an outlier (inf when gating is off)."""
        return math.inf if self.gate_prob >= 1.0 else chi2_ppf(self.gate_prob, m)  # cached there


class FilterState(NamedTuple):
    """Filter state after frame k. Arrays are never modified in place."""

    x: np.ndarray
    """(n,) state mean, the bundle inputs' units."""
    P: np.ndarray
    """(n, n) state covariance."""
    C: np.ndarray
    """(n, p) cross-covariance of state and consider parameters."""
    Q: np.ndarray
    """(n, n) process noise the next predict adds."""
    window: tuple[np.ndarray, ...]
    """The last <= N excess corrections q_j = K (y y^T - S0) K^T, (n, n) each."""
    k: int
    """Frames processed."""
    pending: tuple[tuple[np.ndarray, float], ...] = ()
    """The frames (z (m,) um, speed rad/s) gated as outliers in a row (tracker.py's mode check uses them)."""
    rival: FilterState | None = None
    """A second hypothesis tracked beside this one after a jump (tracker.py), or None."""
    rival_llr: float = 0.0
    """Log-likelihood ratio of the rival over this state, summed over the frames since it started."""
    rival_frames: int = 0
    """Frames the rival has been tracked."""
    window_sum: np.ndarray | None = None
    """(n, n) sum of ``window`` (None while it is empty), kept by :func:`adapt_q`; ignored when ``window`` is ()."""
    dc: np.ndarray | None = None
    """(p,) consider parameters' estimate minus the bundle's mean c_bar, their units; None: 0 (beta = 0 keeps it)."""
    P_cc: np.ndarray | None = None
    """(p, p) their covariance, their unit^2; None: the bundle's (``FilterConfig.P_cc``; beta = 0 keeps it)."""


class StepInfo(NamedTuple):
    """Diagnostics of one update."""

    y: np.ndarray
    """(m,) innovation, um."""
    S: np.ndarray
    """(m, m) innovation covariance, um^2."""
    nis: float
    """Normalised innovation squared y^T S^-1 y."""
    log_likelihood: float
    """log N(y; 0, S)."""
    updated: bool
    """False when the frame was gated as an outlier (state not updated)."""
    clipped: bool
    """True when the mean was clipped into the domain."""


def initial_state(x0: np.ndarray, P0: np.ndarray, p: int, q_floor: np.ndarray) -> FilterState:
    """The prior: mean x0 (n,), covariance P0 (n, n), no correlation with the p consider parameters."""
    x0, P0 = np.asarray(x0, dtype=float), np.asarray(P0, dtype=float)
    n = x0.size
    if P0.shape != (n, n):
        raise ValueError(f"P0 has shape {P0.shape}, the state has {n} components")
    return FilterState(x0, P0, np.zeros((n, p)), np.diag(np.asarray(q_floor, dtype=float)), (), 0)


def predict(state: FilterState) -> FilterState:
    """Random walk: x^- = x, P^- = P + Q, C^- = C (the consider parameters are constant)."""
    return state._replace(P=state.P + state.Q, k=state.k + 1)


def adapt_q(state: FilterState, q: np.ndarray | None, cfg: FilterConfig) -> FilterState:
    """Append the excess correction q (n, n) (if any) to the window; Q = mean(window), PSD, diagonal floored.

    The window's sum is kept beside it (``window_sum``): one term in, one out per frame, instead
    of re-adding N matrices. When the term leaving is larger (Frobenius norm) than what remains,
    the subtraction would leave its rounding in the sum (the first fix's large correction
    leaving a window of small ones): the sum is then re-added from the window, so it stays
    what ``sum(window)`` gives to a few units of the last place.
    """
    if cfg.window <= 0:
        return state._replace(Q=np.diag(cfg.q_floor))
    window = state.window
    total = None  # a window emptied by hand (tracker.py after a run of outliers) takes its sum with it
    if window:
        total = sum(window) if state.window_sum is None else state.window_sum
    if q is not None:
        full = (*window, q)
        window = full[-cfg.window :]
        total = q if total is None else total + q
        for old in full[: -cfg.window]:  # the term leaving a full window
            total = total - old
            if float(np.vdot(old, old)) > float(np.vdot(total, total)):
                total = sum(window)
    if window:
        Q = _nearest_psd(total / cfg.window)  # negative excess is no process noise
        Q.flat[:: Q.shape[0] + 1] = np.maximum(Q.diagonal(), cfg.q_floor)  # the diagonal floored
    else:
        Q = np.diag(np.maximum(cfg.q_floor, 0.0))  # an empty window: no excess, the zero matrix floored
    return state._replace(Q=Q, window=window, window_sum=total)


def _nearest_psd(M: np.ndarray) -> np.ndarray:
    """The nearest (Frobenius) positive semi-definite matrix to the symmetric part of M (n, n): V max(w, 0) V^T.

    For n = 2 in closed form on Python floats (the default bundle's state; numpy's eigh was a third
    of adapt_q): eigenvalues l = t/2 +- sqrt(((a - d)/2)^2 + b^2) (the smaller in magnitude as
    det / the larger); both >= 0: the matrix itself; both <= 0: zero; else l_max v v^T, v its unit eigenvector.
    """
    if M.shape[0] != 2:
        w, V = np.linalg.eigh(0.5 * (M + M.T))
        return (V * np.maximum(w, 0.0)) @ V.T
    q00, q01, q11 = _psd_2x2(M)
    return np.array([[q00, q01], [q01, q11]])


def _psd_2x2(M: np.ndarray) -> tuple[float, float, float]:
    """:func:`_nearest_psd` of a 2x2 M as its entries (q00, q01, q11), Python floats."""
    (a, b01), (b10, d) = M.tolist()
    b = 0.5 * (b01 + b10)
    mid, rad = 0.5 * (a + d), math.hypot(0.5 * (a - d), b)
    # the eigenvalue of the larger magnitude from mid +- rad (no cancellation), the other as det / it:
    # mid + rad alone loses the small one's digits (one 6e-12 beside -3.6e-5: 1e-9 relative)
    if not math.isfinite(mid + rad):
        raise np.linalg.LinAlgError(f"process-noise window mean is not finite: {M.tolist()}")
    big = mid + rad if mid >= 0.0 else mid - rad
    if big == 0.0:
        return 0.0, 0.0, 0.0
    small = (a * d - b * b) / big
    top, low = (big, small) if big >= small else (small, big)
    if low >= 0.0:
        return a, b, d
    if not top > 0.0:
        return 0.0, 0.0, 0.0
    # the eigenvector of top: (b, top - a) and (top - d, b) both are; the longer one has the smaller rounding
    u, v = (b, top - a) if abs(top - a) >= abs(top - d) else (top - d, b)
    norm2 = u * u + v * v
    if norm2 == 0.0:  # b = 0 and top = a = d: a multiple of the identity, handled above unless top <= 0
        return max(a, 0.0), 0.0, max(d, 0.0)
    f = top / norm2
    return f * u * u, f * u * v, f * v * v


def excess_correction(K: np.ndarray, y: np.ndarray, S: np.ndarray, H: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """q = K (y y^T - S0) K^T with S0 = S - H Q H^T: the correction's excess over the prior's (n, n)."""
    S0 = S - H @ Q @ H.T
    return K @ (y[:, None] * y[None, :] - S0) @ K.T  # y y^T: np.outer's products, without its reshapes


class _Gain(NamedTuple):
    K: np.ndarray
    x: np.ndarray
    P: np.ndarray
    C: np.ndarray
    y: np.ndarray
    S: np.ndarray
    nis: float
    loglik: float
    clipped: bool
    dc: np.ndarray | None = None
    P_cc: np.ndarray | None = None

    def apply(self, state: FilterState) -> FilterState:
        """``state`` with this gain's posterior (the consider part only when it was updated)."""
        if self.dc is None:
            return state._replace(x=self.x, P=self.P, C=self.C)
        return state._replace(x=self.x, P=self.P, C=self.C, dc=self.dc, P_cc=self.P_cc)


_LOG_2PI = math.log(2.0 * math.pi)


def _plus_noise(HPHt: np.ndarray, R: np.ndarray) -> np.ndarray:
    """S = sym(H_a P_a H_a^T) + R (m, m) for R (m, m) or its diagonal (m,).

    A diagonal R is added to the diagonal only: the same sums as adding the matrix (its zeros
    change nothing), and symmetrising first leaves the diagonal as it is (0.5 (d + d) = d), so
    this is what ``0.5 (S + S^T)`` of ``H_a P_a H_a^T + R`` gives, bit for bit, in fewer calls.
    """
    if R.ndim == 1:
        S = 0.5 * (HPHt + HPHt.T)
        S.flat[:: S.shape[0] + 1] += R
        return S
    S = HPHt + R
    return 0.5 * (S + S.T)


def _clip(x: np.ndarray, cfg: FilterConfig) -> tuple[np.ndarray, bool]:
    """(x (n,) clipped into [low, high], whether it had to be): checked on Python floats, clipped only then."""
    if not any(v < lo or v > hi for v, (lo, hi) in zip(x.tolist(), cfg.bounds, strict=True)):
        return x, False
    return np.minimum(np.maximum(x, cfg.low), cfg.high), True  # np.clip's result, without its overhead


def _spd_solve(S: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, float]:
    """(S^-1 B (m, k), log det S) for S (m, m) symmetric positive definite, B (m, k); LinAlgError if S is not.

    Both from the Cholesky factor S = L L^T (L u = B, L^T x = u). For m = 2 (two probes' 1X, the
    default bundle) on Python floats in closed form, l00 = sqrt(s00), l10 = s10 / l00, l11 =
    sqrt(s11 - l10^2): numpy's factorisation, solve and log were ~15 us of the update on a 2x2
    matrix, their wrappers' per-call cost. Otherwise numpy's (LU) solve and Cholesky factor.
    """
    if S.shape[0] == 2:
        (s00, s01), (_, s11) = S.tolist()
        if not s00 > 0.0:  # also NaN
            raise np.linalg.LinAlgError("innovation covariance is not positive definite")
        l00 = math.sqrt(s00)
        l10 = s01 / l00
        e = s11 - l10 * l10
        if not e > 0.0:
            raise np.linalg.LinAlgError("innovation covariance is not positive definite")
        l11 = math.sqrt(e)
        b0, b1 = B.tolist()
        u0 = [v / l00 for v in b0]
        x1 = [(v - l10 * u) / l11 / l11 for v, u in zip(b1, u0, strict=True)]
        x0 = [(u - l10 * v) / l00 for u, v in zip(u0, x1, strict=True)]
        return np.array([x0, x1]), 2.0 * (math.log(l00) + math.log(l11))
    L = np.linalg.cholesky(S)
    return np.linalg.solve(S, B), 2.0 * float(np.log(L.diagonal()).sum())


def _noise_term(K: np.ndarray, R: np.ndarray) -> np.ndarray:
    """K R K^T for R (m, m) or its diagonal (m,): (K r) K^T is K R K^T term for term (R is zero off its diagonal)."""
    return (K * R) @ K.T if R.ndim == 1 else K @ R @ K.T


@functools.lru_cache(maxsize=16)
def _state_rows(n: int, p: int) -> np.ndarray:
    """[I_n 0] (n, n+p): the state rows of the augmented identity (read-only, built once per shape)."""
    E = np.eye(n, n + p)
    E.flags.writeable = False
    return E


def _schmidt(state: FilterState, z, h, H, Hc, R, cfg: FilterConfig) -> _Gain:
    """The Schmidt-Kalman update equations of the module docstring (no gating, no adaptation).

    Evaluated on the augmented system a = [x; c], H_a = [H  H_c], P_a = [[P, C], [C^T, P_cc]]:
    the block sums of the docstring are then single products of (n+p)-sized matrices, a few
    numpy calls instead of two dozen (the matrices are 2x2 to 4x4: each call's overhead, not
    its arithmetic, is the cost). The algebra is the docstring's; only the rounding differs.
    """
    x, P, C = state.x, state.P, state.C
    n, m = x.size, z.size
    y = z - h if state.dc is None else z - h - Hc @ state.dc  # h(x, c) = h(x, c_bar) + H_c dc
    Ha = np.concatenate((H, Hc), axis=1)  # (m, n+p)
    Pa = np.empty((n + Hc.shape[1],) * 2)
    Pa[:n, :n], Pa[:n, n:], Pa[n:, :n], Pa[n:, n:] = P, C, C.T, cfg.P_cc if state.P_cc is None else state.P_cc
    if cfg.consider_update > 0.0:
        return _partial(state, y, Ha, Pa, R, cfg)
    PaHt = Pa @ Ha.T  # (n+p, m): cov(a, z); its first n rows are cov(x, z) = P H^T + C H_c^T
    S = _plus_noise(Ha @ PaHt, R)  # = H P H^T + H C H_c^T + H_c C^T H^T + H_c P_cc H_c^T + R
    # K^T = S^-1 (P H^T + C H_c^T)^T and S^-1 y from one solve with both right-hand sides
    # (S must be positive definite; its Cholesky factor gives log det S)
    sol, logdet = _spd_solve(S, np.concatenate((PaHt[:n].T, y[:, None]), axis=1))
    K = sol[:, :n].T  # (n, m)
    nis = float(y @ sol[:, n])
    loglik = -0.5 * (nis + logdet + m * _LOG_2PI)
    # Joseph form of the augmented covariance with gain [K; 0]: A = I - [K; 0] H_a, whose state
    # rows are A_x = [I - K H, -K H_c] and consider rows [0, I]; so [P^+, C^+] = A_x P_a A^T + [K R K^T, 0]:
    #   C^+ = (A_x P_a)[:, n:] = (I - K H) C - K H_c P_cc
    #   P^+ = (A_x P_a) A_x^T + K R K^T = ((I - K H) P - K H_c C^T) (I - K H)^T - C^+ (K H_c)^T + K R K^T
    Ax = _state_rows(n, Pa.shape[0] - n) - K @ Ha
    AP = Ax @ Pa
    C_new = AP[:, n:]
    P_new = AP @ Ax.T + _noise_term(K, R)
    x_new, clipped = _clip(x + K @ y, cfg)
    return _Gain(K, x_new, 0.5 * (P_new + P_new.T), C_new, y, S, nis, loglik, clipped)


@functools.lru_cache(maxsize=16)
def _partial_rows(n: int, p: int, beta: float) -> tuple[np.ndarray, np.ndarray]:
    """(I_{n+p}, the gain's row weights [1 (n); beta (p)] as a column): read-only, built once per shape and beta."""
    eye = np.eye(n + p)
    w = np.concatenate((np.ones(n), np.full(p, beta)))[:, None]
    eye.flags.writeable = w.flags.writeable = False
    return eye, w


def _partial(state: FilterState, y, Ha, Pa, R, cfg: FilterConfig) -> _Gain:
    """The partial-update equations of the module docstring (beta = ``cfg.consider_update`` > 0).

    On the augmented system like :func:`_schmidt`: the identity and the gain's row weights are
    built once per shape, beta = 1 takes the optimal gain as it is (no copy), and the Joseph
    form's two terms are two products each. The algebra is the docstring's.
    """
    n, m = state.x.size, y.size
    eye, w = _partial_rows(n, Pa.shape[0] - n, cfg.consider_update)
    PaHt = Pa @ Ha.T  # (n+p, m): cov(a, z)
    S = _plus_noise(Ha @ PaHt, R)
    sol, logdet = _spd_solve(S, np.concatenate((PaHt.T, y[:, None]), axis=1))
    Ka = sol[:, :-1].T  # (n+p, m): the augmented system's optimal gain [K; K_c]
    nis = float(y @ sol[:, -1])
    loglik = -0.5 * (nis + logdet + m * _LOG_2PI)
    Kp = Ka if cfg.consider_update == 1.0 else Ka * w  # K' = [K; beta K_c]
    A = eye - Kp @ Ha
    Pa_new = A @ Pa @ A.T + _noise_term(Kp, R)
    Pa_new = 0.5 * (Pa_new + Pa_new.T)
    corr = Kp @ y
    x_new, clipped = _clip(state.x + corr[:n], cfg)
    dc = corr[n:] if state.dc is None else state.dc + corr[n:]  # dc^- = 0 when the state has none yet
    return _Gain(Ka[:n], x_new, Pa_new[:n, :n], Pa_new[:n, n:], y, S, nis, loglik, clipped, dc, Pa_new[n:, n:])


def update(
    state: FilterState,
    z: np.ndarray,
    h: np.ndarray,
    H: np.ndarray,
    Hc: np.ndarray,
    R: np.ndarray,
    cfg: FilterConfig,
) -> tuple[FilterState, StepInfo]:
    """Schmidt-Kalman update of the predicted ``state`` with z (m,) um, h (m,), H (m, n), Hc (m, p), R (m, m)."""
    g = _schmidt(state, z, h, H, Hc, R, cfg)
    q = excess_correction(g.K, g.y, g.S, H, state.Q)
    if g.nis > cfg.gate(z.size):
        return adapt_q(state, q, cfg), StepInfo(g.y, g.S, g.nis, g.loglik, False, False)
    new = adapt_q(g.apply(state), q, cfg)
    return new, StepInfo(g.y, g.S, g.nis, g.loglik, True, g.clipped)


def _steps(x: np.ndarray, ref: np.ndarray, std: list[float]) -> float:
    """max_i |x_i - ref_i| / std_i: the largest component of a step, in standard deviations (NaN if one is,
    as numpy's max gives)."""
    top = 0.0
    for a, b, s in zip(x.tolist(), ref.tolist(), std, strict=True):
        v = abs(a - b) / s
        if v > top or v != v:
            top = v
        if top != top:
            break
    return top


def iterated_update(
    state: FilterState,
    z: np.ndarray,
    evaluate: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    sensor_var: float,
    cfg: FilterConfig,
    *,
    max_iter: int = 5,
    tol: float = 1e-2,
) -> tuple[FilterState, StepInfo, int]:
    """Iterated Schmidt-Kalman update; ``evaluate(x) -> (h, H, Hc, var)``. Returns (state, info, iterations).

    The gate and the y, S, NIS reported are those of the first linearisation, at the predicted
    mean, so an outlier is judged exactly as by :func:`update`; the window gets one correction.
    """
    x_bar = state.x
    h, H, Hc, var = evaluate(x_bar)
    g = _schmidt(state, z, h, H, Hc, sensor_var + var, cfg)  # R = diag(sensor_var + var), passed as its diagonal
    first = g
    # the adaptation sees the first linearisation's innovation (the one the gate judges)
    q = excess_correction(g.K, g.y, g.S, H, state.Q)
    if g.nis > cfg.gate(z.size):
        return adapt_q(state, q, cfg), StepInfo(g.y, g.S, g.nis, g.loglik, False, False), 1
    # steps in posterior sd, on Python floats (n values: numpy's per-call cost would be most of it)
    std = [math.sqrt(max(v, 1e-300)) for v in g.P.diagonal().tolist()]
    it = 1
    # a first step within the posterior's standard deviation stays where the linearisation is
    # trusted anyway (the EKF's own assumption); only larger corrections are relinearised
    if _steps(g.x, x_bar, std) < ITERATE_ABOVE_STD:
        max_iter = 1
    while it < max_iter:
        x_i = g.x
        h, H, Hc, var = evaluate(x_i)
        it += 1
        # linearised at x_i: the innovation about x^- is z - h(x_i) - H_i (x^- - x_i)
        g = _schmidt(state, z, h + H @ (x_bar - x_i), H, Hc, sensor_var + var, cfg)
        if _steps(g.x, x_i, std) < tol:
            break
    new = adapt_q(g.apply(state), q, cfg)
    return new, StepInfo(first.y, first.S, first.nis, first.loglik, True, g.clipped or first.clipped), it
