"""Model files: the default compressor, a second rotor, statics and bad files."""

from __future__ import annotations

import math

import pytest

from offline_tools.physics.rotor_model import GRAVITY, ModelFileError, default_model_path, load_model


def test_default_compressor_layout(spec):
    assert spec.name == "six_stage_compressor"
    assert len(spec.element_lengths) == 71
    xs = [d.x for d in spec.disks]
    assert len(xs) == 6 and xs[0] >= 0.5 and xs[-1] <= 1.1 + 1e-12
    assert xs[1] == pytest.approx(0.636)
    gaps = [b - a for a, b in zip(xs, xs[1:], strict=False)]
    assert max(gaps) - min(gaps) < 1e-12  # evenly spaced
    # every disk, bearing and probe sits on a node; probes at the bearing nodes
    for thing in (*spec.disks, *spec.bearings, *spec.probes):
        spec.node_at(thing.x, "x")
    assert [p.x for p in spec.probes] == [b.x for b in spec.bearings]
    # finer mesh near the bearings than between the impellers
    lengths = spec.element_lengths
    near = min(lengths[spec.node_at(spec.bearings[0].x, "b") - 1], lengths[spec.node_at(spec.bearings[0].x, "b")])
    mid = lengths[spec.node_at(spec.disks[2].x, "d")]
    assert near < 0.5 * mid


def test_bearing_loads_balance_forces_and_moments(spec):
    loads = spec.bearing_loads()
    a, b = spec.bearings
    total = spec.total_mass * GRAVITY
    assert loads[a.name] + loads[b.name] == pytest.approx(total, rel=1e-12)
    moment = sum(m * GRAVITY * x for m, x in spec.mass_distribution())
    assert loads[a.name] * a.x + loads[b.name] * b.x == pytest.approx(moment, rel=1e-12)


def test_disk_from_geometry_matches_formula(spec):
    d = spec.disks[0]
    rho, w, do, di = 7810.0, 0.05, 0.36, 0.12
    m = rho * math.pi * w * (do**2 - di**2) / 4
    assert d.mass == pytest.approx(m)
    assert d.Ip == pytest.approx(m * (do**2 + di**2) / 8)
    assert d.Id == pytest.approx(d.Ip / 2 + m * w**2 / 12)


def test_second_model_loads_with_four_probes(rig_spec):
    assert rig_spec.name == "two_disk_rig_test"
    assert [p.name for p in rig_spec.probes] == ["plane1_x", "plane1_y", "plane2_x", "plane2_y"]
    assert len(rig_spec.disks) == 2


def _write(tmp_path, text):
    p = tmp_path / "m.toml"
    p.write_text(text)
    return p


def test_missing_file_names_the_path(tmp_path):
    with pytest.raises(ModelFileError, match="nope.toml"):
        load_model(tmp_path / "nope.toml")


def test_invalid_toml(tmp_path):
    with pytest.raises(ModelFileError, match="not valid TOML"):
        load_model(_write(tmp_path, "[model\nname = 1"))


def test_disk_off_node_is_named(tmp_path):
    text = default_model_path().read_text().replace("x = 0.752", "x = 0.7531")
    with pytest.raises(ModelFileError, match="impeller3.*not on a shaft node"):
        load_model(_write(tmp_path, text))


def test_bad_number_is_named(tmp_path):
    text = default_model_path().read_text().replace("rho = 7810.0", 'rho = "heavy"')
    with pytest.raises(ModelFileError, match="rho"):
        load_model(_write(tmp_path, text))


def test_range_out_of_shaft(tmp_path):
    text = default_model_path().read_text().replace("location = [0.5, 1.1]", "location = [0.5, 2.0]")
    with pytest.raises(ModelFileError, match="location"):
        load_model(_write(tmp_path, text))
