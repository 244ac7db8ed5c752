"""Convergence diagnostics for MCMC draws: ESS and split R-hat from arviz.

A run counts as converged only when every parameter's rank-normalised split R-hat is at most
`rhat_max` (1.01, Vehtari et al. 2021) and its bulk and tail ESS reach `ess_min`; anything
else is reported as NOT converged, with the failing parameters named.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

__all__ = ["Convergence", "diagnose"]


@dataclass(frozen=True)
class Convergence:
    names: tuple[str, ...]
    rhat: np.ndarray  # (d,) across chains
    ess_bulk: np.ndarray  # (d,)
    ess_tail: np.ndarray  # (d,)
    chain_ess: np.ndarray  # (c, d) bulk ESS of each chain alone
    chain_rhat: np.ndarray  # (c, d) split R-hat of each chain alone (its two halves)
    rhat_max: float
    ess_min: float

    @property
    def converged(self) -> bool:
        return bool(
            np.all(self.rhat <= self.rhat_max) and np.all(np.minimum(self.ess_bulk, self.ess_tail) >= self.ess_min)
        )

    def problems(self) -> list[str]:
        out = []
        for i, n in enumerate(self.names):
            if not self.rhat[i] <= self.rhat_max:
                out.append(f"{n}: R-hat {self.rhat[i]:.4f} > {self.rhat_max}")
            if not min(self.ess_bulk[i], self.ess_tail[i]) >= self.ess_min:
                out.append(f"{n}: ESS bulk {self.ess_bulk[i]:.0f} / tail {self.ess_tail[i]:.0f} < {self.ess_min:.0f}")
        return out

    def to_dict(self) -> dict:
        return {
            "converged": self.converged,
            "problems": self.problems(),
            "rhat_max_allowed": self.rhat_max,
            "ess_min_required": self.ess_min,
            "parameters": {
                n: {
                    "rhat": float(self.rhat[i]),
                    "ess_bulk": float(self.ess_bulk[i]),
                    "ess_tail": float(self.ess_tail[i]),
                    "chain_ess_bulk": self.chain_ess[:, i].tolist(),
                    "chain_split_rhat": self.chain_rhat[:, i].tolist(),
                }
                for i, n in enumerate(self.names)
            },
        }


def _az():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # arviz announces its refactor on import
        import arviz

    return arviz


def diagnose(
    samples: np.ndarray, names: tuple[str, ...], rhat_max: float = 1.01, ess_min: float = 400.0
) -> Convergence:
    """Diagnostics of draws (chains, draws, d)."""
    az = _az()
    samples = np.asarray(samples, dtype=float)
    c, n, d = samples.shape
    if n < 8:
        raise ValueError(f"need at least 8 draws per chain for diagnostics, got {n}")
    rhat = np.array([az.rhat(samples[:, :, i]) for i in range(d)], dtype=float)
    bulk = np.array([az.ess(samples[:, :, i], method="bulk") for i in range(d)], dtype=float)
    tail = np.array([az.ess(samples[:, :, i], method="tail") for i in range(d)], dtype=float)
    chain_ess = np.array([[az.ess(samples[k : k + 1, :, i], method="bulk") for i in range(d)] for k in range(c)])
    half = n // 2  # one chain alone: its two halves as two chains (arviz splits each again)
    chain_rhat = np.array([[az.rhat(samples[k, : 2 * half, i].reshape(2, half)) for i in range(d)] for k in range(c)])
    return Convergence(
        tuple(names), rhat, bulk, tail, chain_ess.astype(float), chain_rhat.astype(float), rhat_max, ess_min
    )
