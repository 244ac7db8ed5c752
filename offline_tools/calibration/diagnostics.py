"""Convergence diagnostics for MCMC draws: ESS, split R-hat and MCSE from arviz.

A run counts as converged only when every parameter's rank-normalised split R-hat is at most
`rhat_max` (1.01, Vehtari et al. 2021) and its bulk and tail ESS reach `ess_min`; anything
else is reported as NOT converged, with the failing parameters named.

Per chain, `chain_rhat` is the split R-hat of that chain alone: its two halves compared as two
chains (Vehtari et al. 2021: split each chain in half), rank-normalised, the larger of bulk and
folded. arviz refuses a single chain (it needs two), and handing it the two halves as two chains
would split them again (quarters), so `rhat_of_segments` does the rank normalisation arviz does and
leaves arviz only the R-hat of the segments as given (its "identity" method).
`mean_agreement` compares two samplers' posterior means in Monte Carlo standard errors.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

__all__ = ["Convergence", "diagnose", "rhat_of_segments", "split_halves", "mean_agreement", "AGREEMENT_MCSE_MAX"]

AGREEMENT_MCSE_MAX = 4.0
"""Largest |difference of means| / combined MCSE still counted as agreement. Under agreement the
ratio is ~N(0, 1) per parameter: P(max over 4 parameters > 4) is about 2.5e-4."""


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


def split_halves(x: np.ndarray) -> np.ndarray:
    """Draws (chains, n) -> (2 chains, n // 2): first and last halves; an odd n drops its middle draw (as arviz)."""
    half = x.shape[1] // 2
    return np.concatenate([x[:, :half], x[:, x.shape[1] - half :]])


def _z_scale(x: np.ndarray) -> np.ndarray:
    """Rank normalisation over all draws: Phi^-1((r - 3/8) / (S + 1/4)) (Vehtari et al. 2021, eq. 14)."""
    from scipy import stats

    r = stats.rankdata(x, method="average").reshape(x.shape)
    return stats.norm.ppf((r - 0.375) / (x.size + 0.25))


def rhat_of_segments(segments: np.ndarray) -> float:
    """Rank-normalised R-hat of draws (k, m) taken as k chains as they are (no further split):
    max(bulk, folded), the two R-hats arviz's "rank" method takes after its split."""
    az = _az()
    segments = np.asarray(segments, dtype=float)
    bulk = az.rhat(_z_scale(segments), method="identity")
    folded = az.rhat(_z_scale(np.abs(segments - np.median(segments))), method="identity")
    return float(max(bulk, folded))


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
    chain_rhat = np.array(
        [[rhat_of_segments(split_halves(samples[k : k + 1, :, i])) for i in range(d)] for k in range(c)]
    )
    return Convergence(
        tuple(names), rhat, bulk, tail, chain_ess.astype(float), chain_rhat.astype(float), rhat_max, ess_min
    )


def mean_agreement(
    ours: np.ndarray, ref: np.ndarray, names: tuple[str, ...], mcse_max: float = AGREEMENT_MCSE_MAX
) -> dict:
    """Do two samplers' draws (chains, draws, d), same units, have the same posterior means?

    Per parameter: |mean_o - mean_r| in posterior standard deviations (the mean of the two SDs)
    and in Monte Carlo standard errors, sqrt(MCSE_o^2 + MCSE_r^2) with MCSE of the mean from arviz
    (autocorrelation-aware). Only the second can fail on long runs: 0.2 SD is ~10 MCSE at 5000 ESS.
    `means_agree` is False when any parameter is more than `mcse_max` MCSE apart. Check convergence
    (R-hat) first: a stuck chain inflates the MCSE, so unconverged draws can "agree" with anything.
    """
    az = _az()
    ours, ref = np.asarray(ours, dtype=float), np.asarray(ref, dtype=float)
    if ours.ndim != 3 or ref.ndim != 3 or ours.shape[2] != ref.shape[2] or ours.shape[2] != len(names):
        raise ValueError(f"draws must be (chains, draws, {len(names)}) each, got {ours.shape} and {ref.shape}")
    d = len(names)
    po, pr = ours.reshape(-1, d), ref.reshape(-1, d)
    diff = np.abs(po.mean(axis=0) - pr.mean(axis=0))
    sd = 0.5 * (po.std(axis=0, ddof=1) + pr.std(axis=0, ddof=1))
    mcse_o = np.array([np.ravel(az.mcse(ours[:, :, i], method="mean"))[0] for i in range(d)], dtype=float)
    mcse_r = np.array([np.ravel(az.mcse(ref[:, :, i], method="mean"))[0] for i in range(d)], dtype=float)
    in_sd = diff / sd
    in_mcse = diff / np.hypot(mcse_o, mcse_r)
    return {
        "max_mean_diff_in_sd": float(in_sd.max()),
        "mean_diff_in_sd": dict(zip(names, in_sd.tolist(), strict=True)),
        "max_mean_diff_in_mcse": float(in_mcse.max()),
        "mean_diff_in_mcse": dict(zip(names, in_mcse.tolist(), strict=True)),
        "means_agree": bool(np.all(in_mcse <= mcse_max)),
        "agreement_mcse_max": mcse_max,
        "ours_mean": po.mean(axis=0).tolist(),
        "ref_mean": pr.mean(axis=0).tolist(),
        "ours_mcse": mcse_o.tolist(),
        "ref_mcse": mcse_r.tolist(),
    }
