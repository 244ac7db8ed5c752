"""Per-chain split R-hat and the two-sampler agreement check."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from offline_tools.calibration.diagnostics import (
    AGREEMENT_MCSE_MAX,
    diagnose,
    mean_agreement,
    rhat_of_segments,
    split_halves,
)

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    import arviz as az


def test_chain_rhat_compares_the_two_halves():
    """Split R-hat of one chain = its two halves compared (Vehtari et al. 2021). A chain whose
    quarters sit at levels 0, 1, 1, 0 has two halves with the same distribution (R-hat ~1);
    splitting it into quarters would see four different means (R-hat >> 1)."""
    rng = np.random.default_rng(0)
    q = 2000
    level = np.repeat([0.0, 1.0, 1.0, 0.0], q)
    chains = np.stack([level + 0.1 * rng.normal(size=4 * q), rng.normal(size=4 * q)])[:, :, None]
    conv = diagnose(chains, ("p",))
    assert conv.chain_rhat[0, 0] < 1.01
    quarters = float(az.rhat(chains[0, :, 0].reshape(2, 2 * q)))  # what splitting each half again gives
    assert quarters > 1.5
    # and a chain whose halves differ is flagged
    drift = np.concatenate([np.zeros(2 * q), np.ones(2 * q)]) + 0.1 * rng.normal(size=4 * q)
    assert diagnose(drift[None, :, None], ("p",)).chain_rhat[0, 0] > 1.5


def test_rhat_of_segments_is_arviz_rank_rhat_after_its_split():
    """Same rank normalisation as arviz: on arviz's own split of several chains it gives az.rhat."""
    rng = np.random.default_rng(4)
    for n in (1000, 1001):  # odd: arviz drops the middle draw, so does split_halves
        x = rng.normal(size=(3, n)) + np.array([[0.0], [0.05], [0.3]])
        x[1] = np.cumsum(x[1]) / 30  # some autocorrelation and a drift
        assert rhat_of_segments(split_halves(x)) == pytest.approx(float(az.rhat(x)), rel=1e-12)


def _iid(rng, shape=(4, 5000, 3)):
    return rng.normal(size=shape) * np.array([1.0, 1e-4, 30.0])


def test_mean_agreement_passes_on_the_same_posterior():
    rng = np.random.default_rng(1)
    out = mean_agreement(_iid(rng), _iid(rng), ("a", "b", "c"))
    assert out["means_agree"], out
    assert out["max_mean_diff_in_mcse"] < AGREEMENT_MCSE_MAX
    assert set(out["mean_diff_in_mcse"]) == {"a", "b", "c"}
    # iid draws: arviz's MCSE of the mean is sd / sqrt(n) to within a few per cent
    assert np.allclose(out["ours_mcse"], np.array([1.0, 1e-4, 30.0]) / np.sqrt(20000), rtol=0.05)


def test_mean_agreement_fails_on_a_shifted_sample():
    """A shift of 0.1 posterior SD passes a check in SDs (<= 0.2) but is ~10 MCSE apart: with 20 000
    iid draws each, the MCSE of the difference of means is sqrt(2 / 20 000) = 0.01 SD."""
    rng = np.random.default_rng(2)
    ours, ref = _iid(rng), _iid(rng)
    ref[..., 2] += 0.1 * 30.0
    out = mean_agreement(ours, ref, ("a", "b", "c"))
    assert out["max_mean_diff_in_sd"] < 0.2  # the SD check alone would call this agreement
    assert not out["means_agree"]
    assert out["mean_diff_in_mcse"]["c"] > 2 * AGREEMENT_MCSE_MAX
    assert out["mean_diff_in_mcse"]["a"] < AGREEMENT_MCSE_MAX


def test_mean_agreement_counts_autocorrelation():
    """Strongly autocorrelated chains have a larger MCSE, so the same shift is fewer MCSE apart."""
    rng = np.random.default_rng(3)

    def ar1(phi):
        e = rng.normal(size=(4, 5000, 1))
        x = np.empty_like(e)
        x[:, 0] = e[:, 0]
        for t in range(1, e.shape[1]):
            x[:, t] = phi * x[:, t - 1] + np.sqrt(1 - phi**2) * e[:, t]
        return x

    iid = mean_agreement(ar1(0.0), ar1(0.0) + 0.05, ("p",))["max_mean_diff_in_mcse"]
    sticky = mean_agreement(ar1(0.95), ar1(0.95) + 0.05, ("p",))["max_mean_diff_in_mcse"]
    assert sticky < iid / 2


def test_mean_agreement_checks_shapes():
    with pytest.raises(ValueError, match="chains, draws, 3"):
        mean_agreement(np.zeros((2, 10, 3)), np.zeros((2, 10, 2)), ("a", "b", "c"))
