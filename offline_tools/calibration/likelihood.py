"""Offline Bayesian calibration of the bearing clearances, jointly with an unknown imbalance.

Likelihood (seed Eq. 5.4), for a run-up of S speeds and P probes with observed amplitudes
y [micrometres]:

    ln L(theta) = -1/2 sum_{s,p} [ ln(2 pi v_sp) + (y_sp - mu_sp(theta))^2 / v_sp ],
    v_sp = sigma_noise^2 + V_sp(theta),

with mu and V the surrogate's mean and variance at (theta, speed_s). V depends on theta, so
the log-variance term stays in. Three variance configurations:
(a) "noise": V = 0; (b) "raw": the raw ensemble variance; (c) "bvs": the BVS-corrected one.

Parameters theta = (magnitude [kg m], location [m], c_left [m], c_right [m]) have uniform
priors over a box read from configuration. The sampler runs in the unit cube u = (theta -
low) / (high - low), so its regularising epsilon and initial covariance are scale-free.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from edge_runtime.variance_scaling import BinwiseVarianceScaler

from ..physics.rotor_model import PARAMETER_NAMES
from .dram import DramSettings

__all__ = [
    "Priors",
    "CalibrationConfig",
    "RunupLikelihood",
    "load_calibration_config",
    "VARIANCE_MODES",
    "DEFAULT_CONFIG",
]

# the seed case study's calibration settings, shipped beside this module
DEFAULT_CONFIG = Path(__file__).parent / "configs" / "six_stage_compressor_calibration.toml"

VARIANCE_MODES = ("noise", "raw", "bvs")
Predict = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]  # X (n, 5) -> mean um, var um^2 (n, P)


@dataclass(frozen=True)
class Priors:
    """Independent uniform priors: low, high (4,) in SI units, order PARAMETER_NAMES."""

    low: np.ndarray
    high: np.ndarray

    def to_unit(self, theta: np.ndarray) -> np.ndarray:
        return (np.asarray(theta, dtype=float) - self.low) / (self.high - self.low)

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        return self.low + np.asarray(u, dtype=float) * (self.high - self.low)


@dataclass(frozen=True)
class CalibrationConfig:
    """Everything `offline-tools calibrate` needs besides the surrogate (see the TOML file)."""

    priors: Priors
    truth: np.ndarray  # (4,) SI, for synthetic data
    speeds: np.ndarray  # (S,) rad/s
    noise_levels_um: tuple[float, ...]
    chains: int = 4
    n_burn: int = 100_000
    n_keep: int = 100_000
    adapt_interval: int = 100
    dr_scale: float = 0.5
    seed: int = 0
    ess_min: float = 400.0
    adapt_window: float = 0.5
    start_candidates: int = 1000
    extra: dict = field(default_factory=dict)

    def dram_settings(self) -> DramSettings:
        """The sampler settings of this config (ValueError when they are out of range)."""
        return DramSettings(
            n_burn=self.n_burn,
            n_keep=self.n_keep,
            adapt_interval=self.adapt_interval,
            dr_scale=self.dr_scale,
            adapt_window=self.adapt_window,
        )


def load_calibration_config(path: str | Path) -> CalibrationConfig:
    """Read a calibration TOML; ValueError naming the file and key when something is wrong."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"cannot read calibration config {path}: {err}") from err
    try:
        pri = doc["priors"]
        low = np.array([float(pri[n][0]) for n in PARAMETER_NAMES])
        high = np.array([float(pri[n][1]) for n in PARAMETER_NAMES])
        truth = np.array([float(doc["truth"][n]) for n in PARAMETER_NAMES])
        sp = doc["runup"]
        speeds = np.linspace(float(sp["first"]), float(sp["last"]), int(sp["count"]))
        noise = tuple(float(v) for v in doc["noise"]["levels_um"])
        s = doc.get("sampler", {})
    except (KeyError, TypeError, ValueError, IndexError) as err:
        raise ValueError(f"{path}: missing or malformed calibration setting: {err}") from err
    if np.any(high <= low):
        raise ValueError(f"{path}: every prior needs low < high")
    if np.any(speeds <= 0):
        raise ValueError(f"{path}: run-up speeds must be > 0 rad/s")
    if not noise or min(noise) <= 0:
        raise ValueError(f"{path}: noise levels must be > 0 um")
    cfg = CalibrationConfig(
        priors=Priors(low, high),
        truth=truth,
        speeds=speeds,
        noise_levels_um=noise,
        chains=int(s.get("chains", 4)),
        n_burn=int(s.get("n_burn", 100_000)),
        n_keep=int(s.get("n_keep", 100_000)),
        adapt_interval=int(s.get("adapt_interval", 100)),
        dr_scale=float(s.get("dr_scale", 0.5)),
        seed=int(s.get("seed", 0)),
        ess_min=float(s.get("ess_min", 400.0)),
        adapt_window=float(s.get("adapt_window", 0.5)),
        start_candidates=int(s.get("start_candidates", 1000)),
        extra={k: v for k, v in doc.items() if k not in {"priors", "truth", "runup", "noise", "sampler"}},
    )
    try:
        cfg.dram_settings()
    except ValueError as err:
        raise ValueError(f"{path}: [sampler] {err}") from err
    if cfg.chains < 1 or cfg.start_candidates < 1:
        raise ValueError(f"{path}: [sampler] chains and start_candidates must be >= 1")
    return cfg


class RunupLikelihood:
    """Log posterior over the unit cube for one observed run-up (vectorised over chains)."""

    def __init__(
        self,
        predict: Predict,
        speeds: np.ndarray,
        y_obs: np.ndarray,
        noise_um: float,
        priors: Priors,
        mode: str = "bvs",
        bvs: list[BinwiseVarianceScaler] | None = None,
    ):
        if mode not in VARIANCE_MODES:
            raise ValueError(f"variance mode must be one of {VARIANCE_MODES}, got {mode!r}")
        if mode == "bvs" and not bvs:
            raise ValueError("variance mode 'bvs' needs one fitted BVS calibrator per output")
        self.predict = predict
        self.speeds = np.asarray(speeds, dtype=float)
        self.y = np.asarray(y_obs, dtype=float)  # (S, P) um
        if self.y.shape[0] != self.speeds.size:
            raise ValueError(f"y_obs has {self.y.shape[0]} rows for {self.speeds.size} speeds")
        self.noise2 = float(noise_um) ** 2
        self.priors = priors
        self.mode = mode
        self.bvs = bvs or []
        self.evaluations = 0

    def mean_var(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Surrogate mean (n, S, P) um and likelihood variance (n, S, P) um^2 at theta (n, 4)."""
        n, s = theta.shape[0], self.speeds.size
        X = np.column_stack([np.repeat(theta, s, axis=0), np.tile(self.speeds, n)])
        mu, var = self.predict(X)
        if self.mode == "noise":
            v = np.zeros_like(var)
        elif self.mode == "raw":
            v = var
        else:
            v = np.column_stack([cal.transform(var[:, j]) for j, cal in enumerate(self.bvs)])
        p = mu.shape[1]
        return mu.reshape(n, s, p), (v + self.noise2).reshape(n, s, p)

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """Log posterior (up to a constant) at unit-cube points u (n, 4); -inf outside the prior."""
        u = np.atleast_2d(u)
        out = np.full(u.shape[0], -np.inf)
        inside = np.all((u >= 0) & (u <= 1), axis=1)
        if inside.any():
            theta = self.priors.from_unit(u[inside])
            mu, v = self.mean_var(theta)
            r = self.y[None] - mu
            out[inside] = -0.5 * np.sum(np.log(2 * np.pi * v) + r * r / v, axis=(1, 2))
            self.evaluations += int(inside.sum())
        return out
