"""First fix of a node's filter: the posterior on a grid over the state domain (a point-mass filter).

From the bundle's broad prior, one frame of 1X amplitudes can fit more than one state (the
measurement is not one-to-one), and a Gauss-Newton update started at the prior mean lands on
whichever solution is nearest, with a covariance as small as the right one's. So the first
``frames`` diagnosed frames of a node are scored on a grid of the state domain instead
(uniform prior on the box: the bundle's initial covariance is that box's range^2 / 12):

    log w_g += -1/2 sum_j [ (z_j - h_j(x_g))^2 / R_gj + log R_gj ],
    R_gj = sigma_s^2 + sigma_BVS,gj^2 + sum_d (dh_j/dx_d  Delta_d)^2 / 12

one ONNX call of G rows per frame (G <= ``MAX_POINTS``). The last term is the spread of h
within a grid cell (Delta_d the spacing), so a likelihood narrower than a cell still lands on
the cell that holds the truth. The consider parameters are held at their mean here; the filter
takes over their uncertainty. Handover: the mean and covariance of the grid posterior around
its most probable point (cells within ``BASIN_CELLS``), plus the cell's own Delta^2 / 12.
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
    """Accumulated log-likelihood of each grid point, and how many frames it holds."""

    loglik: np.ndarray
    """(G,) log-likelihood (up to a constant)."""
    frames: int


def make_grid(model: SurrogateModel, max_points: int = MAX_POINTS) -> Grid:
    """The largest regular grid over the model's state domain with <= max_points points (>= 3 per axis)."""
    n = model.n
    k = max(3, int(np.floor(max_points ** (1.0 / n) + 1e-9)))
    axes = [np.linspace(lo, hi, k) for lo, hi in zip(model.low, model.high, strict=True)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n)
    return Grid(points, (k,) * n, (model.high - model.low) / (k - 1))


def grid_step(gs: GridState | None, z: np.ndarray, speed: float, model: SurrogateModel, grid: Grid,
              sensor_var: float) -> GridState:
    """Add one frame's log-likelihood (z (m,) um at speed rad/s) to every grid point."""
    mean, var = model.predict_many(grid.points, speed)  # (G, m) um, um^2
    m = mean.shape[1]
    cube = mean.reshape(*grid.shape, m)
    grads = np.gradient(cube, *grid.spacing, axis=tuple(range(len(grid.shape))))
    grads = grads if isinstance(grads, list | tuple) else [grads]
    cell = sum((g * d) ** 2 for g, d in zip(grads, grid.spacing, strict=True)) / 12.0
    R = sensor_var + var + cell.reshape(-1, m)
    ll = -0.5 * (((z - mean) ** 2) / R + np.log(R)).sum(axis=1)
    if gs is None:
        return GridState(ll, 1)
    return GridState(gs.loglik + ll, gs.frames + 1)


def grid_moments(gs: GridState, grid: Grid, *, basin: bool) -> tuple[np.ndarray, np.ndarray]:
    """(mean (n,), covariance (n, n)) of the grid posterior: all of it, or the basin of its mode.

    The covariance includes the cell's own spread, diag(Delta^2 / 12).
    """
    w = np.exp(gs.loglik - gs.loglik.max())
    if basin:
        idx = np.array(np.unravel_index(int(np.argmax(w)), grid.shape))
        cells = np.array(np.unravel_index(np.arange(w.size), grid.shape))  # (n, G)
        w = w * (np.abs(cells - idx[:, None]).max(axis=0) <= BASIN_CELLS)
    w = w / w.sum()
    x = w @ grid.points
    d = grid.points - x
    P = (d * w[:, None]).T @ d + np.diag(grid.spacing**2 / 12.0)
    return x, P
