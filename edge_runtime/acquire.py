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
delta is marginalised jointly over all frames (the offset is the same in every frame):

    A = sum_k G_k^T R_k^-1 G_k,  b = sum_k G_k^T R_k^-1 r_k,  c = sum_k r_k^T R_k^-1 r_k,  r_k = z_k - h_k(x_g)
    log w_g = -1/2 [ c - b^T (A + D^-1)^-1 b + log det(I + D A) + sum_k log det R_k ]

R_k = diag(sigma_s^2 + sigma_BVS,k^2(x_g)); one ONNX call of G rows per frame (G <= ``MAX_POINTS``).
An earlier version added G_k D G_k^T to each frame's R separately: that charges the cell's
log-determinant once per frame, so after a few frames it preferred points where h is flat over
the truth (measured: after a location step to 1.00 m, 9 frames made the grid's mode 0.58 m
although the likelihood there is 28 nats lower). The consider parameters are held at their
mean here; the filter takes over their uncertainty. Handover: the mean and covariance of the
grid posterior around its most probable point (cells within ``BASIN_CELLS``), each point at its
refined position x_g + (A + D^-1)^-1 b with its covariance (A + D^-1)^-1.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .surrogate import SurrogateModel

__all__ = ["Grid", "GridState", "make_grid", "grid_step", "grid_moments", "MAX_POINTS", "BASIN_CELLS"]

MAX_POINTS = 1024
"""Largest grid: 32 x 32 for two states, 5^4 for four."""
BASIN_CELLS = 3
"""Half-width, in cells per dimension, of the neighbourhood of the most probable point handed over."""


class Grid(NamedTuple):
    """A regular grid over the state domain."""

    points: np.ndarray
    """(G, n) states, the bundle inputs' units."""
    shape: tuple[int, ...]
    """Points per dimension."""
    spacing: np.ndarray
    """(n,) cell size per dimension."""


class GridState(NamedTuple):
    """Accumulated log-likelihood of each grid point, how many frames it holds, and its statistics."""

    loglik: np.ndarray
    """(G,) log-likelihood of each cell (up to a constant)."""
    frames: int
    A: np.ndarray | None = None
    """(G, n, n) sum of G_k^T R_k^-1 G_k."""
    b: np.ndarray | None = None
    """(G, n) sum of G_k^T R_k^-1 r_k."""
    c: np.ndarray | None = None
    """(G,) sum of r_k^T R_k^-1 r_k + log det R_k."""


def make_grid(model: SurrogateModel, max_points: int = MAX_POINTS) -> Grid:
    """The largest regular grid over the model's state domain with <= max_points points (>= 3 per axis)."""
    n = model.n
    k = max(3, int(np.floor(max_points ** (1.0 / n) + 1e-9)))
    axes = [np.linspace(lo, hi, k) for lo, hi in zip(model.low, model.high, strict=True)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n)
    return Grid(points, (k,) * n, (model.high - model.low) / (k - 1))


def _cell(gs: GridState, grid: Grid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(log w (G,), refined offsets (G, n), their covariances (G, n, n)): delta marginalised over the cell."""
    d = grid.spacing**2 / 12.0
    M = gs.A + np.diag(1.0 / d)  # (G, n, n): A + D^-1
    L = np.linalg.cholesky(M)
    offset = np.linalg.solve(M, gs.b[..., None])[..., 0]
    # log det(I + D A) = log det(D) + log det(A + D^-1)
    logdet = np.log(d).sum() + 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
    loglik = -0.5 * (gs.c - np.einsum("gi,gi->g", gs.b, offset) + logdet)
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
    R = sensor_var + var
    r = z - mean
    A = np.einsum("gmi,gm,gmj->gij", Gk, 1.0 / R, Gk)
    b = np.einsum("gmi,gm->gi", Gk, r / R)
    c = (r * r / R + np.log(R)).sum(axis=1)
    if gs is not None and gs.A is not None:
        A, b, c = gs.A + A, gs.b + b, gs.c + c
    frames = 1 if gs is None else gs.frames + 1
    new = GridState(np.zeros(len(grid.points)), frames, A, b, c)
    return new._replace(loglik=_cell(new, grid)[0])


def grid_moments(gs: GridState, grid: Grid, *, basin: bool) -> tuple[np.ndarray, np.ndarray]:
    """(mean (n,), covariance (n, n)) of the grid posterior: all of it, or the basin of its mode.

    Each point at its refined position within its cell, with that position's covariance.
    """
    loglik, offset, cov = _cell(gs, grid)
    w = np.exp(loglik - loglik.max())
    if basin:
        idx = np.array(np.unravel_index(int(np.argmax(w)), grid.shape))
        cells = np.array(np.unravel_index(np.arange(w.size), grid.shape))  # (n, G)
        w = w * (np.abs(cells - idx[:, None]).max(axis=0) <= BASIN_CELLS)
    w = w / w.sum()
    pts = grid.points + offset
    x = w @ pts
    dev = pts - x
    P = (dev * w[:, None]).T @ dev + np.einsum("g,gij->ij", w, cov)
    return x, 0.5 * (P + P.T)
