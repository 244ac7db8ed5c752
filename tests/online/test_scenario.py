"""Scenario files: every shipped one loads, and a wrong value or key is an error that names it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from online_fixtures import doc

from offline_tools.online.scenario import ScenarioError, load_scenario, parse_scenario, scenario_dir


def test_shipped_scenarios_load(spec):
    names = sorted(p.stem for p in scenario_dir().glob("*.toml"))
    assert {"constant", "step", "growth", "location_change", "faults", "can_constant"} <= set(names)
    for name in names:
        sc = load_scenario(name, spec)  # a bare name is looked up among the shipped ones
        assert sc.duration_s > 0 and sc.imbalance and sc.speed


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"clearances": {"c_left": 9e-5}}, "clearances.c_right is missing"),
        ({"clearances": {"c_left": 9e-5, "c_right": 1e-3}}, "clearances.c_right = 0.001 m is outside"),
        ({"imbalance": [{"duration_s": 1, "magnitude": 2e-3, "location": 0.8}]}, "imbalance[0].magnitude = 0.002"),
        ({"imbalance": [{"duration_s": 1, "magnitude": 1e-4, "location": 0.1}]}, "imbalance[0].location = 0.1"),
        ({"imbalance": [{"duration_s": 1, "magnitude": [1e-4, 2e-4, 3e-4], "location": 0.8}]}, "[start, end]"),
        ({"imbalance": [{"duration_s": 0, "magnitude": 1e-4, "location": 0.8}]}, "duration_s = 0 must be > 0"),
        ({"imbalance": [{"duration_s": 1, "magnitud": 1e-4, "location": 0.8}]}, "imbalance[0].magnitude is missing"),
        ({"imbalance": []}, "[[imbalance]] must be one or more tables"),
        ({"speed": [{"duration_s": 1, "rad_s": 5000}]}, "speed[0].rad_s = 5000"),
        ({"speed": [{"duration_s": 1, "rad_s": 3000, "variation_rad_s": 10}]}, "needs variation_period_s"),
        ({"speed": [{"duration_s": 1, "rad_s": "fast"}]}, "speed[0].rad_s = 'fast' must be a finite number"),
        ({"merge_signal": {"noise_rms_m_s2": 0.1}}, "snr_db or noise_rms_m_s2, not both"),
        ({"merge_signal": {"snr": 30}}, "signal: unknown key(s) snr"),
        ({"merge_node": {"payload": "raw"}}, "node.payload = 'raw' must be one of blocks, summaries"),
        ({"merge_node": {"sample_rate_hz": 2000.0}}, "above Nyquist"),
        ({"merge_node": {"firmware_version": [1, 2]}}, "node.firmware_version"),
        ({"merge_adc": {"bits": 20}}, "adc.bits = 20"),
        ({"faults": {"drop": {"rate": 0.7}, "bitflip": {"rate": 0.6}}}, "add up to more than 1"),
        ({"faults": {"drop": {"frames": [-1]}}}, "faults.drop.frames must be a list of frame indices"),
        ({"faults": {"bitflips": {"rate": 0.1}}}, "faults: unknown key(s) bitflips"),
        ({"faults": {"health": [{"at_s": 1, "duration_s": 1, "health": "BAD"}]}}, "must be one of DEGRADED, FAULT"),
        ({"extra": 1}, "top level: unknown key(s) extra"),
    ],
)
def test_bad_scenario_names_the_problem(spec, change, message):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(doc(**change), spec)
    assert message in str(info.value)


def test_bad_file_is_named(spec, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario\n")
    with pytest.raises(ScenarioError, match="bad.toml is not valid TOML"):
        load_scenario(bad, spec)
    with pytest.raises(ScenarioError, match="cannot read scenario file .*missing.toml"):
        load_scenario(tmp_path / "missing.toml", spec)
    bad.write_text('[clearances]\nc_left = 9e-5\nc_right = 1.3e-4\n[[imbalance]]\nduration_s = 1\nmagnitude = 1\n')
    with pytest.raises(ScenarioError, match=r"bad.toml: imbalance\[0\].magnitude = 1"):
        load_scenario(bad, spec)


def test_profiles(spec):
    sc = parse_scenario(doc(
        imbalance=[
            {"duration_s": 2.0, "magnitude": 1e-4, "location": 0.7},
            {"duration_s": 2.0, "magnitude": [1e-4, 5e-4], "location": 0.7},
            {"duration_s": 2.0, "magnitude": 5e-4, "location": 1.0, "angle_deg": 90},
        ],
        speed=[
            {"duration_s": 2.0, "rad_s": [1000, 3000]},
            {"duration_s": 4.0, "rad_s": 3000, "variation_rad_s": 100, "variation_period_s": 2.0},
        ],
    ), spec)
    mag, loc, ang = sc.imbalance_at(np.array([0.5, 3.0, 3.999, 5.0, 99.0]))
    np.testing.assert_allclose(mag, [1e-4, 3e-4, 5e-4, 5e-4, 5e-4], rtol=1e-3)
    np.testing.assert_allclose(loc, [0.7, 0.7, 0.7, 1.0, 1.0])
    assert ang[-1] == pytest.approx(math.pi / 2)
    t = np.linspace(0.01, 5.99, 500)
    w, dw = sc.speed_at(t)
    assert w[0] == pytest.approx(1010.0) and np.all(np.diff(w[t < 2.0]) > 0)
    h = 1e-6
    fd = (sc.speed_at(t + h)[0] - sc.speed_at(t - h)[0]) / (2 * h)
    np.testing.assert_allclose(dw, fd, rtol=1e-5, atol=1e-3)
    assert np.ptp(w[t > 2.0]) == pytest.approx(200.0, rel=0.01)
