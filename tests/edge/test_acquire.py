"""The grid first fix (acquire.py): pruning hopeless points keeps the posterior and cuts the rows evaluated."""

from __future__ import annotations

import numpy as np
import pytest

from edge_runtime.acquire import PRUNE_NATS, grid_mixture, grid_step, grid_steps, make_grid, mixture_moments
from edge_runtime.surrogate import SurrogateModel

SENSOR_VAR = 1e-4
"""um^2: the default bundle's 0.01 um sensor noise."""


class _Counting:
    """The model with the rows of each predict_speeds call recorded."""

    def __init__(self, model: SurrogateModel) -> None:
        self.model, self.rows = model, []

    def predict_speeds(self, X, speeds):
        self.rows.append(len(X))
        return self.model.predict_speeds(X, speeds)


def _frames(model, truth, speeds, seed=0):
    rng = np.random.default_rng(seed)
    return [(model.predict(np.asarray(truth), w)[0] + 0.01 * rng.standard_normal(2), w) for w in speeds]


@pytest.mark.parametrize("truth, speeds", [
    ((3.0e-4, 0.80), [3000.0] * 4),                          # one steady speed: two modes hold mass
    ((4.0e-4, 1.00), [2800.0, 2950.0, 3100.0, 3250.0]),      # speed variation: one mode
    ((1.0e-5, 0.90), [3000.0, 3050.0, 3100.0]),              # a small magnitude: a broad posterior
])
def test_pruning_keeps_the_grid_posterior(model, truth, speeds):
    grid = make_grid(model)
    pruned = full = None
    for z, w in _frames(model, truth, speeds):
        pruned = grid_step(pruned, z, w, model, grid, SENSOR_VAR)
        full = grid_step(full, z, w, model, grid, SENSOR_VAR, prune_nats=np.inf)
    assert full.active.all() and 0 < pruned.active.sum() < 0.5 * len(grid.points)
    mp, mf = grid_mixture(pruned, grid), grid_mixture(full, grid)
    assert mf.weights[~pruned.active].sum() < 1e-9  # what was pruned held no mass on the full grid
    np.testing.assert_allclose(mp.weights, np.where(pruned.active, mf.weights, 0.0), atol=1e-12)
    assert mp.outside == pytest.approx(mf.outside, abs=1e-9)
    for basin in (True, False):
        (xp, Pp), (xf, Pf) = mixture_moments(mp, basin=basin), mixture_moments(mf, basin=basin)
        sd = np.sqrt(np.diag(Pf))
        assert np.all(np.abs(xp - xf) < 1e-6 * sd) and np.all(np.abs(Pp - Pf) < 1e-6 * np.outer(sd, sd))


def test_a_pruned_frame_evaluates_only_the_survivors_and_their_neighbours(model):
    grid = make_grid(model)
    counting = _Counting(model)
    gs = None
    for z, w in _frames(model, (4.0e-4, 0.70), [2900.0, 3000.0, 3100.0]):
        before = None if gs is None else gs.active
        gs = grid_step(gs, z, w, counting, grid, SENSOR_VAR)
        if before is not None:
            cube = before.reshape(grid.shape)
            need = cube.copy()
            need[1:] |= cube[:-1]
            need[:-1] |= cube[1:]
            need[:, 1:] |= cube[:, :-1]
            need[:, :-1] |= cube[:, 1:]
            assert counting.rows[-1] == need.sum()
    assert counting.rows[0] == len(grid.points)
    assert max(counting.rows[1:]) < 0.4 * len(grid.points)
    # every point left is within PRUNE_NATS of the best, every point dropped is not
    ll = gs.loglik[gs.active]
    assert np.all(ll >= ll.max() - PRUNE_NATS) and np.all(np.isneginf(gs.loglik[~gs.active]))


@pytest.mark.parametrize("start", [0, 1])
def test_frames_at_once_equal_frames_one_by_one_pruned_after_the_last(model, start):
    """grid_steps (the mode check's: K frames, one call) is K grid_step calls with the pruning after the last only."""
    grid = make_grid(model)
    frames = _frames(model, (4.0e-4, 1.00), [2800.0, 2950.0, 3100.0, 3250.0], seed=3)
    head = None if start == 0 else grid_step(None, *frames[0], model, grid, SENSOR_VAR)  # a grid already pruned
    rest = frames[start:]
    one_by_one = head
    for z, w in rest[:-1]:
        one_by_one = grid_step(one_by_one, z, w, model, grid, SENSOR_VAR, prune_nats=np.inf)
    one_by_one = grid_step(one_by_one, *rest[-1], model, grid, SENSOR_VAR)
    counting = _Counting(model)
    at_once = grid_steps(head, np.stack([z for z, _ in rest]), [w for _, w in rest], counting, grid, SENSOR_VAR)
    assert len(counting.rows) == 1  # one model call for all the frames
    assert at_once.frames == len(frames) and at_once.speeds == tuple(w for _, w in frames)
    np.testing.assert_array_equal(at_once.active, one_by_one.active)
    kept = at_once.active
    np.testing.assert_allclose(at_once.loglik[kept], one_by_one.loglik[kept], rtol=0, atol=1e-9)
    for a, b in zip(at_once[3:9], one_by_one[3:9], strict=True):
        np.testing.assert_allclose(a[kept], b[kept], rtol=1e-12, atol=1e-15)
