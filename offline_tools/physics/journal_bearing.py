"""Plain journal bearing coefficients by the short-bearing approximation, vectorised.

The same closed-form model as ROSS's `CylindricalBearing` (Friswell et al., *Dynamics of
Rotating Machines*, 2010, p. 177), written for numpy arrays so that a million
(clearance, speed) pairs take milliseconds instead of one ROSS object each.

The static eccentricity ratio eps solves, with x = eps^2 and the modified Sommerfeld
(Ocvirk) number Ss = D w mu L^3 / (8 c^2 W),

    p(x) = (1 - x)^4 - Ss^2 x (pi^2 + (16 - pi^2) x) = 0 .

p(0) = 1 > 0, p(1) = -16 Ss^2 < 0 and p is strictly decreasing on (0, 1), so there is one
root there (ROSS finds it among the quartic's four roots with numpy's `Polynomial.roots`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["modified_sommerfeld", "eccentricity_ratio", "dynamic_coefficients", "dynamic_stiffness"]

_PI2 = np.pi**2


def modified_sommerfeld(speed, clearance, load, length, diameter, viscosity):
    """Modified Sommerfeld number Ss (dimensionless).

    speed [rad/s], clearance (radial) [m], load [N], length [m], diameter [m], viscosity [Pa s].
    """
    return diameter * speed * viscosity * length**3 / (8.0 * clearance**2 * load)


def eccentricity_ratio(ss: np.ndarray, max_iter: int = 50) -> np.ndarray:
    """Static eccentricity ratio eps in (0, 1) for modified Sommerfeld numbers `ss` > 0.

    Newton's method on the logarithm of the quartic in the logit variable y = ln(x / (1 - x)),
        g(y) = 4 ln(1 - x) - ln(x) - ln(pi^2 + (16 - pi^2) x) - 2 ln(Ss) = 0,
    which is strictly decreasing with slope between -5 and -1 on the whole real line, so
    Newton converges from the asymptotic start in a handful of steps to machine precision.
    """
    ss = np.asarray(ss, dtype=float)
    c = 16.0 - _PI2
    two_ln_s = 2.0 * np.log(ss)
    # Start on the asymptote of the regime: heavy load (x -> 1) or light load (x -> 0).
    y = np.where(ss < 0.3, -(np.log(16.0) + two_ln_s) / 4.0, -(np.log(_PI2) + two_ln_s))
    for _ in range(max_iter):
        x = 1.0 / (1.0 + np.exp(-y))
        g = -4.0 * np.logaddexp(0.0, y) + np.logaddexp(0.0, -y) - np.log(_PI2 + c * x) - two_ln_s
        dg = -4.0 * x - (1.0 - x) - c * x * (1.0 - x) / (_PI2 + c * x)
        step = g / dg
        y = y - step
        if np.all(np.abs(step) <= 1e-14 * np.maximum(1.0, np.abs(y))):
            break
    # x = sigmoid(y); 1 - x = sigmoid(-y) keeps the heavy-load end accurate
    return np.sqrt(1.0 / (1.0 + np.exp(-y)))


def dynamic_coefficients(speed, clearance, load, length, diameter, viscosity):
    """Stiffness [N/m] and damping [N s/m] coefficients, each (..., 2, 2) as [[xx, xy], [yx, yy]].

    Arrays broadcast; speed must be > 0 rad/s (the damping coefficient scales as 1/speed).
    The formulas and the x/y convention are ROSS's `CylindricalBearing` (load along -y).
    """
    speed, clearance, k_nd, c_nd = _film(speed, clearance, load, length, diameter, viscosity)
    k = (load / clearance)[..., None, None] * k_nd
    c = (load / (clearance * speed))[..., None, None] * c_nd
    return k, c


def dynamic_stiffness(speed, clearance, load, length, diameter, viscosity):
    """Synchronous dynamic stiffness K + i w C of the oil film, complex (..., 2, 2), N/m.

    Because C scales as 1/speed, i w C = i (W / c) b(eps): speed enters only through eps.
    """
    _, clearance, k_nd, c_nd = _film(speed, clearance, load, length, diameter, viscosity)
    return (load / clearance)[..., None, None] * (k_nd + 1j * c_nd)


def _film(speed, clearance, load, length, diameter, viscosity):
    """(speed, clearance) as arrays and the non-dimensional coefficients at their eccentricity."""
    speed = np.asarray(speed, dtype=float)
    clearance = np.asarray(clearance, dtype=float)
    e = eccentricity_ratio(modified_sommerfeld(speed, clearance, load, length, diameter, viscosity))
    return (speed, clearance, *_nondimensional(e))


def _nondimensional(e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Non-dimensional stiffness a_ij and damping b_ij (Friswell 2010, eq. 5.88), (..., 2, 2)."""
    pi = np.pi
    e2 = e * e
    s = np.sqrt(1.0 - e2)
    h0 = 1.0 / (pi**2 * (1.0 - e2) + 16.0 * e2) ** 1.5
    auu = h0 * 4.0 * (pi**2 * (2.0 - e2) + 16.0 * e2)
    auv = h0 * pi * (pi**2 * (1.0 - e2) ** 2 - 16.0 * e2 * e2) / (e * s)
    avu = -h0 * pi * (pi**2 * (1.0 - e2) * (1.0 + 2.0 * e2) + 32.0 * e2 * (1.0 + e2)) / (e * s)
    avv = h0 * 4.0 * (pi**2 * (1.0 + 2.0 * e2) + 32.0 * e2 * (1.0 + e2) / (1.0 - e2))
    buu = h0 * 2.0 * pi * s * (pi**2 * (1.0 + 2.0 * e2) - 16.0 * e2) / e
    buv = -h0 * 8.0 * (pi**2 * (1.0 + 2.0 * e2) - 16.0 * e2)
    bvv = h0 * 2.0 * pi * (pi**2 * (1.0 - e2) ** 2 + 48.0 * e2) / (e * s)
    k = np.stack([np.stack([auu, auv], -1), np.stack([avu, avv], -1)], -2)
    c = np.stack([np.stack([buu, buv], -1), np.stack([buv, bvv], -1)], -2)
    return k, c
