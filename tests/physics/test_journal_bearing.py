"""Short-bearing coefficients: the vectorised model equals ROSS's CylindricalBearing."""

from __future__ import annotations

import numpy as np
import pytest

from offline_tools.physics import journal_bearing as jb


def test_eccentricity_solves_the_quartic():
    ss = np.logspace(-4, 3, 200)
    e = jb.eccentricity_ratio(ss)
    x = e * e
    p = (1 - x) ** 4 - ss**2 * x * (np.pi**2 + (16 - np.pi**2) * x)
    assert np.all((e > 0) & (e < 1))
    assert np.abs(p).max() < 1e-13
    assert np.all(np.diff(e) < 0)  # lighter load (larger Ss) -> smaller eccentricity


@pytest.mark.ross
def test_coefficients_equal_ross(spec):
    pytest.importorskip("ross")
    from offline_tools.physics.ross_model import ross_bearing_coefficients

    b = spec.bearings[1]
    load = spec.bearing_loads()[b.name]
    for c, w in [(5e-5, 1.0), (1e-4, 500.0), (1.5e-4, 4000.0), (7e-5, 2345.6)]:
        ref = ross_bearing_coefficients(spec, c, w, which=1)
        k, d = jb.dynamic_coefficients(w, c, load, b.length, b.journal_diameter, b.oil_viscosity)
        ours = dict(
            kxx=k[0, 0], kxy=k[0, 1], kyx=k[1, 0], kyy=k[1, 1], cxx=d[0, 0], cxy=d[0, 1], cyx=d[1, 0], cyy=d[1, 1]
        )
        for key, val in ref.items():
            assert ours[key] == pytest.approx(val, rel=1e-10), key


def test_dynamic_stiffness_is_k_plus_i_w_c():
    k, c = jb.dynamic_coefficients(np.array([300.0, 3000.0]), 1e-4, 1500.0, 0.05, 0.1, 0.02)
    z = jb.dynamic_stiffness(np.array([300.0, 3000.0]), 1e-4, 1500.0, 0.05, 0.1, 0.02)
    np.testing.assert_allclose(z, k + 1j * np.array([300.0, 3000.0])[:, None, None] * c, rtol=1e-13)
