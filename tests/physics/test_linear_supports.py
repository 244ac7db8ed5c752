"""Linear supports in the model format and the solver: the RK-4 rig model, equal to ROSS."""

from __future__ import annotations

import numpy as np
import pytest

from offline_tools.physics.rotor_model import LinearBearing, ModelFileError, load_model

RIG = "offline_tools/physics/models/rk4_rig.toml"


@pytest.fixture(scope="module")
def rk4():
    from offline_tools.physics.solver import ImbalanceSolver

    spec = load_model(RIG)
    return spec, ImbalanceSolver(spec)


def test_rig_model_declares_linear_supports_and_a_linear_two_plane_fault(rk4):
    spec, _ = rk4
    assert spec.bearing_kind == "linear" and all(isinstance(b, LinearBearing) for b in spec.bearings)
    assert spec.unbalance_planes == ("disk1", "disk2") and spec.linear_in_unbalance
    assert [p.name for p in spec.probes] == ["plane1_x", "plane1_y", "plane2_x", "plane2_y"]


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("kxx = 2.0e6\nkyy = 2.0e6\ncxx = 50.0", "kyy = 2.0e6\ncxx = 50.0", "key .kxx."),
        ('kind = "linear"\nx = 0.52', 'kind = "rolling"\nx = 0.52', "kind = 'rolling'"),
        ('planes = ["disk1", "disk2"]', 'planes = ["disk1", "disk3"]', "not disk names"),
        ("cyy = 50.0\n[[bearings]]", "cyy = -50.0\n[[bearings]]", "must be positive"),
    ],
)
def test_bad_linear_support_files_are_refused(tmp_path, old, new, message):
    text = open(RIG).read()
    assert old in text
    path = tmp_path / "m.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(ModelFileError, match=message):
        load_model(path)


def test_transfer_is_linear_and_uses_the_given_supports(rk4):
    spec, solver = rk4
    w = np.array([105.0, 126.0])
    nominal = solver.unbalance_transfer([0.16, 0.40], w)
    same = solver.unbalance_transfer([0.16, 0.40], w, np.array([[[2e6, 2e6, 50, 50], [2e6, 2e6, 50, 50]]]))
    np.testing.assert_allclose(same, nominal, rtol=1e-12)
    soft = solver.unbalance_transfer([0.16, 0.40], w, np.array([[[2e6, 2e6, 50, 50], [2e4, 2e4, 50, 50]]]))
    assert np.abs(soft[0, :, 2:] / nominal[0, :, 2:]).min() > 1.2  # a softer outboard support moves plane 2 more
    with pytest.raises(ValueError, match="shape"):
        solver.unbalance_transfer([0.16], w, np.ones((1, 2, 3)))
    with pytest.raises(ValueError, match="> 0 rad/s"):
        solver.unbalance_transfer([0.16], np.array([0.0]))
    with pytest.raises(ValueError, match="use unbalance_transfer"):
        solver.response(np.zeros((1, 4)), w)


@pytest.mark.ross
def test_linear_supports_equal_ross(rk4):
    pytest.importorskip("ross")
    from offline_tools.physics import ross_model

    spec, solver = rk4
    w = np.array([60.0, 105.0, 126.0, 300.0])
    ours = solver.unbalance_transfer([0.16, 0.40], w)[0]  # (s, P, 2) m per kg m
    for j, x in enumerate((0.16, 0.40)):
        ref = ross_model.ross_linear_support_response(spec, 1e-5, spec.node_at(x, "disk"), w) / 1e-5
        assert np.abs(ours[..., j] - ref).max() / np.abs(ref).max() <= 1e-8
