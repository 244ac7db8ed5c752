"""Stage 2 on the rig: DRAM calibration of the influential parameters on BASE + the two trial runs.

The information is the ICM's: the balanced baseline BASE (both speeds) and the trial runs A007
(48 g mm at 0 deg on disk 1) and A015 (48 g mm on disk 2). For the records r of trial run j at
speed s, with V0_s the mean BASE 1X (complex um) and u_j the trial unbalance (complex g mm):

    y_r - V0_s = H_s(theta) (u_j + delta_j) + d_js + e_r,
    e_r ~ CN(0, sigma_e^2 I_4),   delta_j ~ CN(0, tau^2 I_2),   d_js ~ CN(0, sigma_d^2 I_4)

H_s(theta) the physics model's influence matrix (`forward.RigForward`), sigma_e the sensor noise
estimated from the repeats of the three conditions (pooled within-condition scatter, not fitted),
and delta_j the model discrepancy: an equivalent unbalance of the mounting, shared by both speeds
and the repeats, integrated out exactly (Gaussian), and d_js a response-space discrepancy shared by
the repeats at one speed (what lies outside the span of the model's influence columns: a shape
error of H, which no unbalance offset can explain). Their scales tau [g mm] and sigma_d [um] are
calibrated with theta: they are what the calibration data say the physics model misses.

Priors (uniform in the box `PRIOR_LOW`..`PRIOR_HIGH`): log10 support stiffness in [4, 8] log10 N/m,
phase lag in [-180, 180] deg, probe plane 1 in [40, 160] mm
(between the inboard support and disk 1), plane 2 in [400, 520] mm (between disk 2 and the outboard
support), pair angle in [-90, 90] deg, log10 tau in [-1, 2] log10 g mm, log10 sigma_d in
[-2, 1.5] log10 um.
DRAM runs in the unit cube of that box, from starting points spread by least squares.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg as sla
from scipy.optimize import minimize

from ..calibration.diagnostics import diagnose
from ..calibration.dram import DramSettings, sample
from .dataset import SPEEDS, RigRecords
from .forward import THETA_NAMES, RigForward
from .icm import TRIAL_RUNS
from .posterior import to_real_design

__all__ = [
    "CAL_NAMES",
    "CALIBRATED",
    "FIXED",
    "PRIOR_LOW",
    "PRIOR_HIGH",
    "sensor_noise_um",
    "same_speed_block",
    "dwell_speeds",
    "TrialLikelihood",
    "RigCalibration",
    "calibrate",
]

FIXED = ("log10_c",)
"""Model parameters held at the model file's value: the support damping moves the influence matrices by
0.03 % for half a decade at the sub-critical dwell speeds (docs/rig.md, sensitivity study)."""
CALIBRATED = tuple(n for n in THETA_NAMES if n not in FIXED)
CAL_NAMES = (*CALIBRATED, "log10_tau_gmm", "log10_sigma_d_um")
PRIOR_LOW = np.array([4.0, 4.0, 4.0, 4.0, -180.0, 0.04, 0.40, -90.0, -1.0, -2.0])
PRIOR_HIGH = np.array([8.0, 8.0, 8.0, 8.0, 180.0, 0.16, 0.52, 90.0, 2.0, 1.5])
_CAL_INDEX = np.array([THETA_NAMES.index(n) for n in CALIBRATED])


def same_speed_block(s_idx: np.ndarray, n_probes: int) -> np.ndarray:
    """(2 R P, 2 R P) real pattern of a discrepancy shared by the records at one speed: 1 where two
    real coordinates are the same part of the same probe at the same speed, else 0."""
    same = (s_idx[:, None] == s_idx[None, :]).astype(float)  # (R, R)
    return np.kron(same, np.eye(2 * n_probes))


def sensor_noise_um(rec: RigRecords, conditions: list[str]) -> float:
    """Pooled record-to-record scatter sigma_e [um] (E|e|^2 = sigma_e^2 per complex channel) over the
    repeats of `conditions` at each speed (unbiased: residuals about each group mean, n - 1 per group)."""
    ss, dof = 0.0, 0
    for c in conditions:
        for s in SPEEDS:
            x = rec.x1[rec.rows(c, s)]
            ss += float(np.sum(np.abs(x - x.mean(axis=0)) ** 2))
            dof += (x.shape[0] - 1) * x.shape[1]
    if dof == 0:
        raise ValueError("sensor noise needs repeated records")
    return float(np.sqrt(ss / dof))


def dwell_speeds(rec: RigRecords) -> np.ndarray:
    """Mean measured speed of each dwell (SPEEDS order), rad/s."""
    return np.array([rec.rpm[rec.speed == s].mean() * 2 * np.pi / 60 for s in SPEEDS])


class TrialLikelihood:
    """Log posterior over the unit cube of (theta, log10 tau) from the trial runs (vectorised over points)."""

    def __init__(self, forward: RigForward, rec: RigRecords, sigma_e_um: float, trials: tuple[str, ...] = TRIAL_RUNS):
        self.forward = forward
        self.theta_fixed = forward.nominal_theta()  # FIXED parameters keep these values
        self.sigma2 = sigma_e_um**2
        v0 = {s: rec.mean_x1("BASE", s) for s in SPEEDS}
        self.data = []  # per trial: speed index per record (R,), residual (2 R P,), u_j (4,) real
        for t in trials:
            idx = rec.rows(t)
            s_idx = np.array([SPEEDS.index(s) for s in rec.speed[idx]])
            r = np.stack([rec.x1[i] - v0[rec.speed[i]] for i in idx]).ravel()
            u = rec.condition_unbalance([t])[0]
            self.data.append((s_idx, np.column_stack([r.real, r.imag]).ravel(), u))
        self.evaluations = 0

    def log_likelihood(self, z: np.ndarray) -> np.ndarray:
        """ln p(trial data | theta, tau, sigma_d), z (n, 10) in physical units (CAL_NAMES)."""
        z = np.atleast_2d(z)
        H = self.forward.influence(self.theta(z))  # (n, S, P, 2)
        tau2 = (10.0 ** z[:, -2]) ** 2
        sd2 = (10.0 ** z[:, -1]) ** 2
        out = np.zeros(z.shape[0])
        for k in range(z.shape[0]):
            for s_idx, r, u in self.data:
                Gc = H[k, s_idx]  # (R, P, 2)
                mu = (Gc @ u).ravel()
                G = to_real_design(Gc.reshape(-1, 2))
                S = 0.5 * self.sigma2 * np.eye(G.shape[0]) + 0.5 * tau2[k] * G @ G.T
                S += 0.5 * sd2[k] * same_speed_block(s_idx, Gc.shape[1])
                cf = sla.cho_factor(S, lower=True)
                d = r - np.column_stack([mu.real, mu.imag]).ravel()
                out[k] += -0.5 * (
                    d @ sla.cho_solve(cf, d) + 2 * np.sum(np.log(np.diag(cf[0]))) + d.size * np.log(2 * np.pi)
                )
        self.evaluations += z.shape[0]
        return out

    def theta(self, z: np.ndarray) -> np.ndarray:
        """Full model parameters (n, 9) (THETA_NAMES) from calibration points z (n, 10)."""
        z = np.atleast_2d(z)
        theta = np.repeat(self.theta_fixed[None, :], z.shape[0], axis=0)
        theta[:, _CAL_INDEX] = z[:, : _CAL_INDEX.size]
        return theta

    def __call__(self, u: np.ndarray) -> np.ndarray:
        u = np.atleast_2d(u)
        out = np.full(u.shape[0], -np.inf)
        inside = np.all((u >= 0) & (u <= 1), axis=1)
        if inside.any():
            out[inside] = self.log_likelihood(PRIOR_LOW + u[inside] * (PRIOR_HIGH - PRIOR_LOW))
        return out


@dataclass(frozen=True)
class RigCalibration:
    """DRAM result: draws (chains, n, 10) in physical units (CAL_NAMES), sensor noise, diagnostics;
    theta_median: the full model parameters (THETA_NAMES) at the posterior median."""

    draws: np.ndarray
    theta_median: np.ndarray
    theta_fixed: np.ndarray
    sigma_e_um: float
    accept_keep: np.ndarray
    convergence: dict
    wall_s: float

    def flat(self) -> np.ndarray:
        return self.draws.reshape(-1, self.draws.shape[-1])

    def parameter_draws(self, k: int) -> list[tuple[np.ndarray, float, float]]:
        """k draws spread evenly over the kept ones: (theta (9,) THETA_NAMES, tau g mm, sigma_d um) each."""
        f = self.flat()
        out = []
        for z in f[np.linspace(0, f.shape[0] - 1, k).astype(int)]:
            theta = self.theta_fixed.copy()
            theta[_CAL_INDEX] = z[: _CAL_INDEX.size]
            out.append((theta, float(10.0 ** z[-2]), float(10.0 ** z[-1])))
        return out

    def summary(self) -> dict:
        f = self.flat()
        q = np.quantile(f, [0.025, 0.5, 0.975], axis=0)
        return {
            n: {"median": float(q[1, i]), "q025": float(q[0, i]), "q975": float(q[2, i])}
            for i, n in enumerate(CAL_NAMES)
        }

    def convergence_figures(self) -> tuple[float, float]:
        """(largest R-hat, smallest bulk ESS) over the calibrated quantities (nan, 0 without diagnostics)."""
        per = self.convergence.get("parameters", {})
        if not per:
            return float("nan"), 0.0
        return max(p["rhat"] for p in per.values()), min(p["ess_bulk"] for p in per.values())

    def save(self, path: str | Path, settings: dict, rng_state: dict) -> Path:
        """Cache the result (.npz) with the settings that produced it and the generator's state after it."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"settings": settings, "rng_state": rng_state, "convergence": self.convergence,
                "sigma_e_um": self.sigma_e_um, "wall_s": self.wall_s}
        # compressed: a chain repeats its state at every rejection (95 % of the draws), 20x smaller, lossless
        np.savez_compressed(path, draws=self.draws, theta_median=self.theta_median, theta_fixed=self.theta_fixed,
                 accept_keep=self.accept_keep, meta=np.array(json.dumps(meta)))
        return path

    @staticmethod
    def load(path: str | Path) -> tuple[RigCalibration, dict, dict]:
        """(result, settings, generator state after it) from :meth:`save`; ValueError if it is not one."""
        try:
            with np.load(path, allow_pickle=False) as f:
                arrays = {k: f[k] for k in ("draws", "theta_median", "theta_fixed", "accept_keep", "meta")}
            meta = json.loads(str(arrays.pop("meta")))
        except (OSError, KeyError, ValueError) as err:
            raise ValueError(f"{path}: not a cached rig calibration: {err}") from err
        cal = RigCalibration(arrays["draws"], arrays["theta_median"], arrays["theta_fixed"], float(meta["sigma_e_um"]),
                             arrays["accept_keep"], meta["convergence"], float(meta["wall_s"]))
        return cal, meta["settings"], meta["rng_state"]

    @property
    def tau_gmm(self) -> float:
        """Posterior median of the discrepancy scale tau, g mm."""
        return float(10.0 ** np.median(self.flat()[:, -2]))

    @property
    def sigma_d_um(self) -> float:
        """Posterior median of the response-space discrepancy sigma_d, um."""
        return float(10.0 ** np.median(self.flat()[:, -1]))


def _starts(lik: TrialLikelihood, chains: int, n_starts: int, maxfev: int, rng: np.random.Generator) -> np.ndarray:
    """Unit-cube starting points: the best `chains` local maxima (Powell, within the box) from `n_starts`
    random points of the box, so the chains start near modes instead of spending the burn-in finding them."""
    found = []
    bounds = list(zip(PRIOR_LOW, PRIOR_HIGH, strict=True))
    for _ in range(max(n_starts, chains)):
        z0 = PRIOR_LOW + rng.random(PRIOR_LOW.size) * (PRIOR_HIGH - PRIOR_LOW)
        fit = minimize(
            lambda z: -lik.log_likelihood(z)[0], z0, method="Powell", bounds=bounds, options={"maxfev": maxfev}
        )
        found.append((fit.fun, fit.x))
    found.sort(key=lambda t: t[0])
    z = np.array([z for _, z in found[:chains]])
    return np.clip((z - PRIOR_LOW) / (PRIOR_HIGH - PRIOR_LOW), 1e-3, 1 - 1e-3)


def calibrate(
    forward: RigForward,
    rec: RigRecords,
    rng: np.random.Generator,
    settings: DramSettings = DramSettings(n_burn=4000, n_keep=4000),  # noqa: B008 - frozen dataclass
    chains: int = 4,
    n_starts: int = 12,
    maxfev: int = 1500,
) -> RigCalibration:
    """DRAM over (theta, log10 tau, log10 sigma_d) from BASE + A007 + A015 at both speeds.

    The chains start at the best `chains` of `n_starts` Powell searches (each at most `maxfev` evaluations).
    """
    sigma_e = sensor_noise_um(rec, ["BASE", *TRIAL_RUNS])
    lik = TrialLikelihood(forward, rec, sigma_e)
    x0 = _starts(lik, chains, n_starts, maxfev, rng)
    res = sample(lik, x0, np.eye(PRIOR_LOW.size) * 1e-4, rng, settings)
    draws = PRIOR_LOW + res.samples * (PRIOR_HIGH - PRIOR_LOW)
    conv = diagnose(draws, CAL_NAMES, ess_min=100.0).to_dict() if draws.shape[1] >= 8 else {}
    theta_med = lik.theta(np.median(draws.reshape(-1, draws.shape[-1]), axis=0))[0]
    return RigCalibration(draws, theta_med, lik.theta_fixed, sigma_e, res.accept_keep, conv, res.wall_s)
