"""Damped lateral modes of the rotor on its oil films: natural frequencies and log decrements.

Uses the same lateral matrices as the solver (shaft and disks from ROSS) plus the analytic
film coefficients at the running speed, in first-order form
    [q; q']' = [[0, I], [-M^-1 K(w), -M^-1 (C(w) + w G)]] [q; q'] ,
so that Campbell diagrams and stability figures describe exactly the model that makes the data.
Eigenvalues lambda = -zeta wn +- i wd; log decrement delta = -2 pi Re(lambda) / |Im(lambda)|.
A negative log decrement means the mode grows: the linear model is unstable at that speed.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from .solver import ImbalanceSolver, blas_single_thread

__all__ = ["damped_modes", "campbell"]


def damped_modes(
    solver: ImbalanceSolver, speed: float, c_left: float, c_right: float, n_modes: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """Lowest `n_modes` damped natural frequencies wd [rad/s] and their log decrements."""
    lat = solver.lateral
    K = lat["K"].copy()
    C = lat["C"].copy()
    k, c = solver.film_coefficients(max(speed, 1e-3), c_left, c_right)
    for b in range(2):
        dofs = solver.bearing_dofs[b]
        K[np.ix_(dofs, dofs)] += k[b]
        C[np.ix_(dofs, dofs)] += c[b]
    n = K.shape[0]
    Minv_K = sla.solve(lat["M"], K, assume_a="pos")
    Minv_C = sla.solve(lat["M"], C + speed * lat["G"], assume_a="pos")
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv_K, -Minv_C]])
    lam = sla.eigvals(A)
    lam = lam[lam.imag > 1e-6]  # one of each conjugate pair; drops overdamped roots
    lam = lam[np.argsort(lam.imag)][:n_modes]
    return lam.imag, -2 * np.pi * lam.real / lam.imag


def campbell(
    solver: ImbalanceSolver, speeds: np.ndarray, c_left: float, c_right: float, n_modes: int = 8, progress=None
) -> tuple[np.ndarray, np.ndarray]:
    """wd [rad/s] and log decrements, each (len(speeds), n_modes)."""
    wd = np.full((len(speeds), n_modes), np.nan)
    ld = np.full_like(wd, np.nan)
    for i, w in enumerate(speeds):
        with blas_single_thread():  # see solver: threaded OpenBLAS is slower here, badly so under load
            f, d = damped_modes(solver, float(w), c_left, c_right, n_modes)
        wd[i, : f.size] = f
        ld[i, : d.size] = d
        if progress is not None:
            progress(1)
    return wd, ld
