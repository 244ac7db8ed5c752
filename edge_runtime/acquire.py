"""First fix of a node's filter: the posterior on a grid over the state domain (a point-mass filter).

From the bundle's broad prior, one frame of 1X amplitudes can fit more than one state (the
measurement is not one-to-one), and a Gauss-Newton update started at the prior mean lands on
whichever solution is nearest, with a covariance as small as the right one's. So the first
``frames`` diagnosed frames of a node are scored on a grid of the state domain instead
(uniform prior on the box: the bundle's initial covariance is that box's range^2 / 12), and the
tracker's mode check after a jump uses the same grid.

A likelihood narrower than a grid cell must not miss the cell that holds the truth, so each
point g stands for its cell: x = x_g + delta, h_k(x) ~ h_k(x_g) + G_k delta (G_k = dh/dx from
the grid's own differences), delta ~ N(0, D), D = diag(Delta^2 / 12) (Delta the spacing), and
delta is marginalised jointly over all frames (the offset is the same in every frame).

The surrogate's error is shared by the frames: at one speed the same state gives the same
surrogate error every frame, so, unlike the sensor noise, it does not average out. Per output
channel j the frames' residuals r_j = (z_kj - h_kj(x_g))_k are N(0, Sigma_j), Sigma_j =
sigma_s^2 I + s_j s_j^T with s_kj = sigma_BVS,j(x_g, omega_k) (fully correlated across frames),
and by Sherman-Morrison, gamma_j = 1 / (sigma_s^2 + sum_k s_kj^2):

    A = sum_j [sum_k G_kj G_kj^T - gamma_j (sum_k s_kj G_kj)(sum_k s_kj G_kj)^T] / sigma_s^2
    b = sum_j [sum_k G_kj r_kj - gamma_j (sum_k s_kj G_kj)(sum_k s_kj r_kj)] / sigma_s^2
    c = sum_j [(sum_k r_kj^2 - gamma_j (sum_k s_kj r_kj)^2) / sigma_s^2 + log(1 + sum_k s_kj^2 / sigma_s^2)]
    log w_g = -1/2 [ c - b^T (A + D^-1)^-1 b + log det(I + D A) ]      (constants dropped)

(G_kj the row of dh_j/dx). One ONNX call per frame, of at most G rows (G <= ``MAX_POINTS``;
fewer once points are pruned, below); the mode check's frames, all there at once, in one call
(``grid_steps``). Why
shared: with the errors independent frame to frame, log(sigma_s^2 + sigma_BVS^2) was charged
once per frame and, at one steady speed, after 20 frames the truth's mode lay 15 nats below
two others that the surrogate gives a smaller sd (docs/edge.md, "Ambiguous frames").
An earlier version added G_k D G_k^T to each frame's R separately: that charges the cell's
log-determinant once per frame, so after a few frames it preferred points where h is flat over
the truth (measured: after a location step to 1.00 m, 9 frames made the grid's mode 0.58 m
although the likelihood there is 28 nats lower). The consider parameters are held at their
mean here; the filter takes over their uncertainty (tracker.start_state adds what they do to
the estimate, and its correlation with them). Handover: the mean and covariance of the
grid posterior around its most probable point (cells within ``BASIN_CELLS``), each point at its
refined position x_g + (A + D^-1)^-1 b with its covariance (A + D^-1)^-1.

Pruning: after each frame, a point whose log w lies more than ``PRUNE_NATS`` = Delta below the
best point's is dropped (log w = -inf): later frames evaluate only the points left and their axis
neighbours (for the differences G_k), so a node's first grid frame costs ``len(points)`` ONNX
rows and the next ones the survivors' (measured on the ``segments`` scenario: 30-120 points
within 30 nats after one frame, 100-300 rows with their neighbours). Why it is safe: under the
grid's model a cell's likelihood ratio over the true cell's, L = p_g(Z) / p_t(Z), has E_t[L] = 1,
so P(L >= e^a) <= e^-a (Markov), over the frames seen and, given them, over any later ones.
(i) The true cell is pruned only if another beats it by Delta: probability <= G e^-Delta (union
over the G points; 1024 e^-30 = 1e-10 per frame). (ii) A pruned cell's final weight relative to
the truth's is e^(log w_g - log w_t) L_later <= e^(delta - Delta) L_later, delta = log w_best -
log w_t the truth's deficit when it was pruned (P(delta >= 15) <= G e^-15 = 3e-4), so the expected
mass pruned, relative to the truth's, is <= G e^-15 = 3e-4 outside that event. The guarantee is
the model's: where the cell linearisation is wrong, it is wrong with or without pruning.

Ambiguity: the posterior mass outside that basin (``grid_mixture``'s ``outside``). Above
``AMBIGUITY_MASS`` the handed-over basin is one mode among others that fit as well (at one
steady speed two 1X amplitudes fit more than one (magnitude, location)), and the pipeline
reports the whole grid mixture instead (docs/edge.md, "Ambiguous frames").
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from .surrogate import SurrogateModel

__all__ = ["Grid", "GridState", "Mixture", "make_grid", "grid_step", "grid_steps", "grid_from_frames",
           "grid_mixture", "mixture_moments", "grid_moments", "MAX_POINTS", "BASIN_CELLS", "AMBIGUITY_MASS",
           "PRUNE_NATS"]

MAX_POINTS = 1024
"""Largest grid: 32 x 32 for two states, 5^4 for four."""
BASIN_CELLS = 3
"""Half-width, in cells per dimension, of the neighbourhood of the most probable point handed over."""
PRUNE_NATS = 30.0
"""A point whose log-likelihood falls this far below the best point's is pruned: no later frame
evaluates it (module docstring: the truth's cell is pruned with probability <= G e^-30)."""
AMBIGUITY_MASS = 0.05
"""Grid posterior mass outside the handed-over basin above which a frame is ``ambiguous``."""


class Grid(NamedTuple):
    """A regular grid over the state domain."""

    points: np.ndarray
    """(G, n) states, the bundle inputs' units."""
    shape: tuple[int, ...]
    """Points per dimension."""
    spacing: np.ndarray
    """(n,) cell size per dimension."""


class GridState(NamedTuple):
    """Accumulated log-likelihood of each grid point, how many frames it holds, and its statistics.

    Per point g and output channel j, over the frames k: sums of G_kj G_kj^T, G_kj r_kj,
    r_kj^2, s_kj G_kj, s_kj r_kj and s_kj^2 (G_kj the row of dh/dx, r the residual, s the BVS sd),
    what ``_cell`` needs for the shared-error likelihood of the module docstring.
    """

    loglik: np.ndarray
    """(G,) log-likelihood of each cell (up to a constant)."""
    frames: int
    sensor_var: float = 0.0
    """sigma_s^2, um^2: the sensor noise variance the statistics were gathered with."""
    Sgg: np.ndarray | None = None
    """(G, m, n, n) sum_k G_kj G_kj^T."""
    Sgr: np.ndarray | None = None
    """(G, m, n) sum_k G_kj r_kj."""
    Srr: np.ndarray | None = None
    """(G, m) sum_k r_kj^2."""
    Ssg: np.ndarray | None = None
    """(G, m, n) sum_k s_kj G_kj."""
    Ssr: np.ndarray | None = None
    """(G, m) sum_k s_kj r_kj."""
    Sss: np.ndarray | None = None
    """(G, m) sum_k s_kj^2."""
    active: np.ndarray | None = None
    """(G,) bool: the points still scored (the others were pruned: log w = -inf); None: all."""
    speeds: tuple[float, ...] = ()
    """rad/s: the speed of each frame it holds (what the filter's handover, tracker.start_state, needs)."""


class Mixture(NamedTuple):
    """The grid posterior as a Gaussian mixture: one component per cell, at its refined position."""

    weights: np.ndarray
    """(G,) normalised posterior weights."""
    means: np.ndarray
    """(G, n) refined positions x_g + (A + D^-1)^-1 b, the bundle inputs' units."""
    covs: np.ndarray
    """(G, n, n) their covariances (A + D^-1)^-1."""
    basin: np.ndarray
    """(G,) bool: the cells within ``BASIN_CELLS`` of the most probable one (what the filter is handed)."""
    outside: float
    """Posterior mass outside the basin, 0-1."""


@functools.lru_cache(maxsize=8)
def make_grid(model: SurrogateModel, max_points: int = MAX_POINTS) -> Grid:
    """The largest regular grid over the model's state domain with <= max_points points (>= 3 per axis).

    One Grid object per model (cached; never modified): the pipeline and the tracker share it, so
    ``grid_mixture`` knows a grid it has just been asked about."""
    n = model.n
    k = max(3, int(np.floor(max_points ** (1.0 / n) + 1e-9)))
    axes = [np.linspace(lo, hi, k) for lo, hi in zip(model.low, model.high, strict=True)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n)
    return Grid(points, (k,) * n, (model.high - model.low) / (k - 1))


def _cell(gs: GridState, grid: Grid, *,
          moments: bool = True) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """(log w (G,), refined offsets (G, n), their covariances (G, n, n)): delta marginalised over the cell.

    Pruned points (``gs.active`` False) get log w = -inf, offset 0 and the cell's own covariance D.
    ``moments=False``: only log w (offsets and covariances None), what the pruning after each frame needs.
    """
    n = grid.spacing.size
    d = grid.spacing**2 / 12.0
    G = len(grid.points)
    idx = np.arange(G) if gs.active is None else np.flatnonzero(gs.active)
    if idx.size == 0:
        return np.full(G, -np.inf), np.zeros((G, n)), np.broadcast_to(np.diag(d), (G, n, n)).copy()
    stats = (gs.Sgg, gs.Sgr, gs.Srr, gs.Ssg, gs.Ssr, gs.Sss)
    every = idx.size == G  # all points active: the statistics as they are, no gather and no scatter
    Sgg, Sgr, Srr, Ssg, Ssr, Sss = stats if every else (a[idx] for a in stats)
    # per channel: Sigma^-1 = (I - s s^T / (sigma^2 + |s|^2)) / sigma^2 (Sherman-Morrison)
    sensor_var = gs.sensor_var
    gamma = 1.0 / (sensor_var + Sss)  # (g, m): (sigma^2 + |s|^2)^-1
    A = ((Sgg - gamma[..., None, None] * np.einsum("gmi,gmj->gmij", Ssg, Ssg)) / sensor_var).sum(axis=1)
    b = ((Sgr - gamma[..., None] * Ssg * Ssr[..., None]) / sensor_var).sum(axis=1)
    c = ((Srr - gamma * Ssr**2) / sensor_var + np.log1p(Sss / sensor_var)).sum(axis=1)
    M = A + np.diag(1.0 / d)  # (g, n, n): A + D^-1
    if n == 2:
        off, half_logdet, cov_2 = _solve_2x2(M, b, moments)
        logdet = np.log(d).sum() + 2.0 * half_logdet
    else:
        L = np.linalg.cholesky(M)
        off = np.linalg.solve(M, b[..., None])[..., 0]
        # log det(I + D A) = log det(D) + log det(A + D^-1)
        logdet = np.log(d).sum() + 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
    values = -0.5 * (c - np.einsum("gi,gi->g", b, off) + logdet)
    if every and not moments:
        return values, None, None
    loglik = values if every else np.full(G, -np.inf)
    if not every:
        loglik[idx] = values
    if not moments:
        return loglik, None, None
    cov_g = cov_2 if n == 2 else np.linalg.solve(M, np.broadcast_to(np.eye(n), M.shape))
    if every:
        return loglik, off, cov_g
    offset = np.zeros((G, n))
    cov = np.broadcast_to(np.diag(d), (G, n, n)).copy()
    offset[idx] = off
    cov[idx] = cov_g
    return loglik, offset, cov


def _solve_2x2(M: np.ndarray, b: np.ndarray, inverse: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(M^-1 b (g, 2), log det(M) / 2 (g,), M^-1 (g, 2, 2) or None) for g symmetric positive definite 2x2
    matrices M (g, 2, 2) and b (g, 2); LinAlgError when one is not positive definite.

    From each Cholesky factor L (l00 = sqrt(m00), l10 = m10 / l00, l11 = sqrt(m11 - l10^2)), in
    closed form over all g at once: a two-state grid's cells (the default bundle's) are 2x2, where
    numpy's batched factorisation and two solves cost ~6x these elementwise operations on 1024 cells.
    M^-1 = L^-T L^-1 (``inverse``: the cells' covariances).
    """
    m00, m10, m11 = M[:, 0, 0], M[:, 1, 0], M[:, 1, 1]  # the lower triangle, as numpy's Cholesky reads it
    with np.errstate(invalid="ignore"):
        l00 = np.sqrt(m00)
        l10 = m10 / l00
        e = m11 - l10 * l10
        l11 = np.sqrt(e)
    if not (np.all(m00 > 0.0) and np.all(e > 0.0)):  # NaN fails too
        raise np.linalg.LinAlgError("a grid cell's A + D^-1 is not positive definite")
    u0 = b[:, 0] / l00
    x1 = (b[:, 1] - l10 * u0) / l11 / l11
    x0 = (u0 - l10 * x1) / l00
    half_logdet = np.log(l00 * l11)
    if not inverse:
        return np.stack((x0, x1), axis=1), half_logdet, None
    i00, i11 = 1.0 / l00, 1.0 / l11
    i10 = -l10 * i00 * i11  # L^-1 = [[i00, 0], [i10, i11]]
    c01 = i10 * i11
    cov = np.stack((i00 * i00 + i10 * i10, c01, c01, i11 * i11), axis=1).reshape(-1, 2, 2)
    return np.stack((x0, x1), axis=1), half_logdet, cov


def _with_neighbours(active: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """(G,) bool: the active points and their axis neighbours (what their central differences need)."""
    cube = active.reshape(shape)
    need = cube.copy()
    for a in range(len(shape)):
        lead = [slice(None)] * len(shape)
        lag = [slice(None)] * len(shape)
        lead[a], lag[a] = slice(1, None), slice(None, -1)
        need[tuple(lead)] |= cube[tuple(lag)]
        need[tuple(lag)] |= cube[tuple(lead)]
    return need.reshape(-1)


def _gradients(f: np.ndarray, spacing: np.ndarray) -> list[np.ndarray]:
    """np.gradient of f (K, *shape, m) along axes 1..n, spacing (n,): central differences inside, one-sided
    at the edges; the same operations as np.gradient's uniform-spacing case, without its per-axis set-up."""
    out = []
    for a, h in enumerate(spacing.tolist(), start=1):
        g = np.empty_like(f)
        inner, up, down = [slice(None)] * f.ndim, [slice(None)] * f.ndim, [slice(None)] * f.ndim
        inner[a], up[a], down[a] = slice(1, -1), slice(2, None), slice(None, -2)
        g[tuple(inner)] = (f[tuple(up)] - f[tuple(down)]) / (2.0 * h)
        first, second, last, before = ([slice(None)] * f.ndim for _ in range(4))
        first[a], second[a], last[a], before[a] = 0, 1, -1, -2
        g[tuple(first)] = (f[tuple(second)] - f[tuple(first)]) / h
        g[tuple(last)] = (f[tuple(last)] - f[tuple(before)]) / h
        out.append(g)
    return out


def grid_step(gs: GridState | None, z: np.ndarray, speed: float, model: SurrogateModel, grid: Grid,
              sensor_var: float, *, prune_nats: float = PRUNE_NATS) -> GridState:
    """Add one frame's statistics (z (m,) um at speed rad/s) to every active grid point; loglik updated.

    One ONNX call of the active points and their axis neighbours (<= ``len(grid.points)`` rows);
    then the points more than ``prune_nats`` below the best are pruned (module docstring).
    """
    return grid_steps(gs, np.asarray(z, dtype=float)[None, :], (speed,), model, grid, sensor_var,
                      prune_nats=prune_nats)


def grid_from_frames(frames, model: SurrogateModel, grid: Grid, sensor_var: float) -> GridState:
    """A fresh grid posterior of ``frames`` ((z (m,) um, speed rad/s) pairs) in one call (``grid_steps``):
    the tracker's mode check and restart, and a stale ambiguous grid's rebuild."""
    return grid_steps(None, np.stack([z for z, _ in frames]), [w for _, w in frames], model, grid, sensor_var)


def grid_steps(gs: GridState | None, zs: np.ndarray, speeds, model: SurrogateModel, grid: Grid,
               sensor_var: float, *, prune_nats: float = PRUNE_NATS) -> GridState:
    """Add K frames' statistics (zs (K, m) um at speeds (K,) rad/s) to every active grid point at once.

    One ONNX call for all K frames; the pruning runs once, after them: the same as K ``grid_step``
    calls that prune only after the last (a frame's statistics do not depend on the others', only
    which points are still evaluated does). What the tracker's mode check uses: its frames are all
    there when it runs, and one call with one pass over the grid costs about what one frame does.
    """
    zs = np.asarray(zs, dtype=float)
    K = zs.shape[0]
    G, n = grid.points.shape
    active = np.ones(G, dtype=bool) if gs is None or gs.active is None else gs.active
    idx = np.flatnonzero(active)
    rows = np.flatnonzero(_with_neighbours(active, grid.shape)) if idx.size < G else idx
    mean_r, var_r = model.predict_speeds(grid.points[rows], speeds)  # (K, rows, m) um, um^2
    m = mean_r.shape[2]
    every = idx.size == G  # every point active (a grid's first frame): whole arrays, no gather or scatter
    if every:
        mean, var = mean_r, var_r
    else:
        mean = np.full((K, G, m), np.nan)  # points not evaluated stay NaN: no active point's difference uses them
        mean[:, rows] = mean_r
        var = np.zeros((K, G, m))
        var[:, rows] = var_r
    grads = _gradients(mean.reshape(K, *grid.shape, m), grid.spacing)
    # (K, g, m, n): dh/dx of every frame at every active point
    Gk = np.stack([g.reshape(K, -1, m) if every else g.reshape(K, -1, m)[:, idx] for g in grads], axis=-1)
    mean_a, var_a = (mean, var) if every else (mean[:, idx], var[:, idx])
    r = zs[:, None, :] - mean_a  # (K, g, m)
    sd = np.sqrt(np.clip(var_a, 0.0, None))
    add = (np.einsum("kgmi,kgmj->gmij", Gk, Gk), (Gk * r[..., None]).sum(axis=0), (r * r).sum(axis=0),
           (Gk * sd[..., None]).sum(axis=0), (sd * r).sum(axis=0), var_a.sum(axis=0))
    first = gs is None or gs.Sgg is None
    if first and every:
        new = add  # a grid's first frames on every point: the sums are these frames' terms (fresh arrays)
    else:
        new = ((np.zeros((G, m, n, n)), np.zeros((G, m, n)), np.zeros((G, m)), np.zeros((G, m, n)), np.zeros((G, m)),
                np.zeros((G, m))) if first else tuple(old.copy() for old in gs[3:9]))
        for acc, a in zip(new, add, strict=True):
            if every:
                acc += a
            else:
                acc[idx] += a
    frames = K if gs is None else gs.frames + K
    speeds = (*(() if gs is None else gs.speeds), *(float(w) for w in np.asarray(speeds, dtype=float).reshape(-1)))
    out = GridState(np.zeros(G), frames, float(sensor_var), *new, active=active, speeds=speeds)
    loglik = _cell(out, grid, moments=False)[0]
    keep = loglik >= loglik.max() - prune_nats
    return out._replace(loglik=np.where(keep, loglik, -np.inf), active=keep)


_last_mixture: list[tuple[GridState, Grid, Mixture] | None] = [None]
"""The last (grid state, grid, mixture) of ``grid_mixture``: a mode check's grid is asked for by the
tracker (its basin's moments) and then by the pipeline (its ambiguity) on the same frame. One
entry, read and replaced as a whole (one reference: a thread sees the old or the new one)."""


def grid_mixture(gs: GridState, grid: Grid) -> Mixture:
    """The grid posterior as a mixture, its most probable point's basin and the mass outside it.

    The same objects as the last call (states are never modified in place) give its result again."""
    last = _last_mixture[0]
    if last is not None and last[0] is gs and last[1] is grid:
        return last[2]
    mix = _grid_mixture(gs, grid)
    _last_mixture[0] = (gs, grid, mix)
    return mix


def _grid_mixture(gs: GridState, grid: Grid) -> Mixture:
    loglik, offset, cov = _cell(gs, grid)
    w = np.exp(loglik - loglik.max())
    w = w / w.sum()
    idx = np.array(np.unravel_index(int(np.argmax(w)), grid.shape))
    cells = np.array(np.unravel_index(np.arange(w.size), grid.shape))  # (n, G)
    basin = np.abs(cells - idx[:, None]).max(axis=0) <= BASIN_CELLS
    return Mixture(w, grid.points + offset, cov, basin, float(max(0.0, 1.0 - w[basin].sum())))


def mixture_moments(mix: Mixture, *, basin: bool) -> tuple[np.ndarray, np.ndarray]:
    """(mean (n,), covariance (n, n)) of a mixture: all of it, or its basin's components."""
    w = mix.weights * mix.basin if basin else mix.weights
    w = w / w.sum()
    x = w @ mix.means
    dev = mix.means - x
    P = (dev * w[:, None]).T @ dev + np.einsum("g,gij->ij", w, mix.covs)
    return x, 0.5 * (P + P.T)


def grid_moments(gs: GridState, grid: Grid, *, basin: bool) -> tuple[np.ndarray, np.ndarray]:
    """(mean (n,), covariance (n, n)) of the grid posterior: all of it, or the basin of its mode.

    Each point at its refined position within its cell, with that position's covariance.
    """
    return mixture_moments(grid_mixture(gs, grid), basin=basin)
