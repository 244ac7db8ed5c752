"""Input checks of the exact solver: chunk, shapes given, the bad row named, complex refused."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ross", reason="building the solver needs ROSS's matrices (offline extra)")

GOOD = [3e-4, 0.636, 1e-4, 1e-4]


@pytest.mark.parametrize("chunk", [-1, 0, 1.5, True, "8", None])
def test_chunk_must_be_a_positive_integer(solver, chunk):
    p = np.array([GOOD, GOOD])
    with pytest.raises(ValueError, match=r"chunk must be a positive integer, got"):
        solver.response(p, np.array([100.0, 200.0]), chunk=chunk)


def test_any_positive_chunk_gives_the_same_result(solver):
    p = np.array([GOOD, [5e-4, 0.9, 6e-5, 1.4e-4], [1e-4, 1.0, 1.5e-4, 5e-5]])
    speeds = np.array([100.0, 900.0, 3000.0])
    ref = solver.response(p, speeds).complex_m
    for chunk in (1, 2, np.int64(3), 1000):
        np.testing.assert_array_equal(solver.response(p, speeds, chunk=chunk).complex_m, ref)


def test_bad_parameter_names_its_row(solver):
    p = np.array([GOOD] * 5)
    p[3, 2] = 1e-5
    with pytest.raises(ValueError, match=r"^params row 3: c_left = 1e-05 m is outside the allowed range \["):
        solver.response(p, np.array([100.0]))
    p[3, 2] = GOOD[2]
    p[1, 0] = np.inf
    with pytest.raises(ValueError, match=r"^params row 1: magnitude = inf kg m is outside"):
        solver.response(p, np.array([100.0]))


def test_bad_speed_names_its_index_or_row_and_column(solver):
    p = np.array([GOOD] * 3)
    with pytest.raises(ValueError, match=r"^speeds\[2\]: speed = -1.0 rad/s is outside the allowed range"):
        solver.response(p, np.array([100.0, 200.0, -1.0]))
    own = np.full((3, 4), 100.0)
    own[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"^speeds row 2, column 1: speed = nan rad/s is outside"):
        solver.response(p, own)


@pytest.mark.parametrize(
    "params,shape",
    [
        (np.empty(0), r"\(0,\)"),
        (np.ones(3), r"\(3,\)"),
        (np.ones((2, 3)), r"\(2, 3\)"),
        (np.ones((1, 2, 4)), r"\(1, 2, 4\)"),
    ],
)
def test_wrong_params_shape_reports_the_shape_given(solver, params, shape):
    with pytest.raises(ValueError, match=rf"params must have shape \(n, 4\).*got shape {shape}$"):
        solver.response(params, np.array([100.0]))


def test_one_parameter_set_may_be_1d(solver):
    speeds = np.array([100.0, 2000.0])
    np.testing.assert_array_equal(
        solver.response(np.array(GOOD), speeds).complex_m, solver.response(np.array([GOOD]), speeds).complex_m
    )


def test_wrong_speeds_shape_reports_the_shape_given(solver):
    p = np.array([GOOD] * 2)
    with pytest.raises(ValueError, match=r"speeds must have shape \(s,\) or \(2, s\).*got shape \(3, 4\)"):
        solver.response(p, np.full((3, 4), 100.0))
    with pytest.raises(ValueError, match=r"got shape \(2, 1, 4\)"):
        solver.response(p, np.full((2, 1, 4), 100.0))


def test_complex_input_is_refused_not_cast(solver):
    p = np.array([GOOD], dtype=complex)
    with pytest.raises(ValueError, match=r"params must be real, got complex"):
        solver.response(p, np.array([100.0]))
    with pytest.raises(ValueError, match=r"speeds must be real, got complex"):
        solver.response(np.array([GOOD]), np.array([100.0 + 1e-3j]))
    with pytest.raises(ValueError, match=r"params must be numeric"):
        solver.response(np.array([["a", "b", "c", "d"]]), np.array([100.0]))
