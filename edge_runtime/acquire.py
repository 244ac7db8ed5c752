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

(G_kj the row of dh_j/dx). One ONNX call of G rows per frame (G <= ``MAX_POINTS``). Why
shared: with the errors independent frame to frame, log(sigma_s^2 + sigma_BVS^2) was charged
once per frame and, at one steady speed, after 20 frames the truth's mode lay 15 nats below
two others that the surrogate gives a smaller sd (docs/edge.md, "Ambiguous frames").
An earlier version added G_k D G_k^T to each frame's R separately: that charges the cell's
log-determinant once per frame, so after a few frames it preferred points where h is flat over
the truth (measured: after a location step to 1.00 m, 9 frames made the grid's mode 0.58 m
although the likelihood there is 28 nats lower). The consider parameters are held at their
mean here; the filter takes over their uncertainty. Handover: the mean and covariance of the
grid posterior around its most probable point (cells within ``BASIN_CELLS``), each point at its
refined position x_g + (A + D^-1)^-1 b with its covariance (A + D^-1)^-1.

Ambiguity: the posterior mass outside that basin (``grid_mixture``'s ``outside``). Above
``AMBIGUITY_MASS`` the handed-over basin is one mode among others that fit as well (at one
steady speed two 1X amplitudes fit more than one (magnitude, location)), and the pipeline
reports the whole grid mixture instead (docs/edge.md, "Ambiguous frames").
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .surrogate import SurrogateModel

__all__ = ["Grid", "GridState", "Mixture", "make_grid", "grid_step", "grid_mixture", "mixture_moments", "grid_moments",
           "MAX_POINTS", "BASIN_CELLS", "AMBIGUITY_MASS"]

MAX_POINTS = 1024
"""Largest grid: 32 x 32 for two states, 5^4 for four."""
BASIN_CELLS = 3
"""Half-width, in cells per dimension, of the neighbourhood of the most probable point handed over."""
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


def make_grid(model: SurrogateModel, max_points: int = MAX_POINTS) -> Grid:
    """The largest regular grid over the model's state domain with <= max_points points (>= 3 per axis)."""
    n = model.n
    k = max(3, int(np.floor(max_points ** (1.0 / n) + 1e-9)))
    axes = [np.linspace(lo, hi, k) for lo, hi in zip(model.low, model.high, strict=True)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n)
    return Grid(points, (k,) * n, (model.high - model.low) / (k - 1))


def _cell(gs: GridState, grid: Grid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(log w (G,), refined offsets (G, n), their covariances (G, n, n)): delta marginalised over the cell."""
    # per channel: Sigma^-1 = (I - s s^T / (sigma^2 + |s|^2)) / sigma^2 (Sherman-Morrison)
    sensor_var = gs.sensor_var
    gamma = 1.0 / (sensor_var + gs.Sss)  # (G, m): (sigma^2 + |s|^2)^-1
    A = ((gs.Sgg - gamma[..., None, None] * np.einsum("gmi,gmj->gmij", gs.Ssg, gs.Ssg)) / sensor_var).sum(axis=1)
    b = ((gs.Sgr - gamma[..., None] * gs.Ssg * gs.Ssr[..., None]) / sensor_var).sum(axis=1)
    c = ((gs.Srr - gamma * gs.Ssr**2) / sensor_var + np.log1p(gs.Sss / sensor_var)).sum(axis=1)
    d = grid.spacing**2 / 12.0
    M = A + np.diag(1.0 / d)  # (G, n, n): A + D^-1
    L = np.linalg.cholesky(M)
    offset = np.linalg.solve(M, b[..., None])[..., 0]
    # log det(I + D A) = log det(D) + log det(A + D^-1)
    logdet = np.log(d).sum() + 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
    loglik = -0.5 * (c - np.einsum("gi,gi->g", b, offset) + logdet)
    cov = np.linalg.solve(M, np.broadcast_to(np.eye(grid.spacing.size), M.shape))
    return loglik, offset, cov


def grid_step(gs: GridState | None, z: np.ndarray, speed: float, model: SurrogateModel, grid: Grid,
              sensor_var: float) -> GridState:
    """Add one frame's statistics (z (m,) um at speed rad/s) to every grid point; loglik updated."""
    mean, var = model.predict_many(grid.points, speed)  # (G, m) um, um^2
    m, n = mean.shape[1], grid.spacing.size
    cube = mean.reshape(*grid.shape, m)
    grads = np.gradient(cube, *grid.spacing, axis=tuple(range(n)))
    grads = grads if isinstance(grads, list | tuple) else [grads]
    Gk = np.stack([g.reshape(-1, m) for g in grads], axis=-1)  # (G, m, n) um per unit
    r = z - mean
    sd = np.sqrt(np.clip(var, 0.0, None))
    new = (np.einsum("gmi,gmj->gmij", Gk, Gk), Gk * r[..., None], r * r, Gk * sd[..., None], sd * r, var)
    if gs is not None and gs.Sgg is not None:
        new = tuple(old + add for old, add in zip(gs[3:], new, strict=True))
    frames = 1 if gs is None else gs.frames + 1
    out = GridState(np.zeros(len(grid.points)), frames, float(sensor_var), *new)
    return out._replace(loglik=_cell(out, grid)[0])


def grid_mixture(gs: GridState, grid: Grid) -> Mixture:
    """The grid posterior as a mixture, its most probable point's basin and the mass outside it."""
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
