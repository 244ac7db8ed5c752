"""The scipy-free distribution functions against scipy; the receivers never raise on any input."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from edge_runtime.receive import CanReceiver, StreamReceiver
from edge_runtime.stats import chi2_cdf, chi2_ppf, normal_cdf, truncated_normal_sf


def test_chi2_and_normal_match_scipy():
    for k in (1, 2, 4, 8, 16):
        for p in (0.025, 0.5, 0.975, 0.999):
            assert abs(chi2_ppf(p, k) - stats.chi2.ppf(p, k)) < 1e-8 * stats.chi2.ppf(p, k)
        for x in (0.1, 1.0, 5.0, 30.0):
            assert abs(chi2_cdf(x, k) - stats.chi2.cdf(x, k)) < 1e-10
    for z in (-3.0, -0.5, 0.0, 1.2, 4.0):
        assert abs(normal_cdf(z) - stats.norm.cdf(z)) < 1e-12


def test_truncated_normal_tail_matches_scipy():
    for mean, std, thr in [(2e-4, 5e-5, 2.04e-4), (1e-5, 4e-5, 2e-5), (9e-4, 2e-4, 5e-4)]:
        low, high = 0.0, 1e-3
        ref = stats.truncnorm((low - mean) / std, (high - mean) / std, loc=mean, scale=std).sf(thr)
        assert abs(truncated_normal_sf(thr, mean, std, low, high) - ref) < 1e-9


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=8))
def test_stream_receiver_never_raises(chunks):
    r = StreamReceiver()
    for c in chunks:
        r.feed(c)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["can", "isotp"]), st.integers(0, 0x7FF), st.binary(max_size=64)),
                max_size=40))
def test_can_receiver_never_raises(msgs):
    out = CanReceiver().feed(msgs)
    assert all(hasattr(r, "item") for r in out)
    assert np.all([isinstance(r.node, int) for r in out])
