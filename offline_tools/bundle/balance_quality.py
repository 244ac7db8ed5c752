"""Permissible residual unbalance by ISO 21940-11 (formerly ISO 1940-1) balance quality grades.

A grade G is the product e_per * Omega of the permissible specific unbalance e_per and the
maximum service angular speed Omega, in mm/s. So

    e_per = G / Omega            [m], with G in m/s and Omega in rad/s,
    U_per = m * e_per            [kg m], with m the rotor mass [kg].

Grade G 2.5 is the one the standard lists for turbo compressors, gas and steam turbines.
"""

from __future__ import annotations

__all__ = ["GRADE_TURBO_COMPRESSOR_MM_S", "permissible_unbalance"]

GRADE_TURBO_COMPRESSOR_MM_S = 2.5


def permissible_unbalance(
    rotor_mass_kg: float, max_service_speed_rad_s: float, grade_mm_s: float = GRADE_TURBO_COMPRESSOR_MM_S
) -> float:
    """U_per [kg m] for a rotor of `rotor_mass_kg` at `max_service_speed_rad_s` and grade G [mm/s]."""
    for name, v in (
        ("rotor mass", rotor_mass_kg),
        ("maximum service speed", max_service_speed_rad_s),
        ("balance grade", grade_mm_s),
    ):
        if not v > 0:
            raise ValueError(f"{name} must be > 0, got {v!r}")
    return rotor_mass_kg * (grade_mm_s * 1e-3) / max_service_speed_rad_s
