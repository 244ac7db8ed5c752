"""The scipy-free distribution functions against scipy; the receivers never raise on any input."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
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


@pytest.fixture(scope="module")
def pipeline():
    from edge_runtime.bundle import load_bundle
    from edge_runtime.pipeline import Pipeline

    return Pipeline(load_bundle())


@settings(max_examples=int(os.environ.get("EDGE_FUZZ_EXAMPLES", 150)), deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    n=st.integers(1, 600),
    channels=st.integers(1, 4),
    fs=st.sampled_from([1000.0, 5120.0, 20000.0]),  # keyphasor blocks last < 2**32 ns
    speed=st.one_of(st.none(), st.floats(0.0, 5000.0)),
    n_edges=st.one_of(st.none(), st.integers(0, 40)),
    seed=st.integers(0, 2**31),
    fill=st.sampled_from(["noise", "zeros", "clipped"]),
)
def test_any_valid_block_gives_a_record_that_serialises(pipeline, n, channels, fs, speed, n_edges, seed, fill):
    # whatever a node sends inside the protocol's ranges, the stages never raise and the record is strict JSON
    from edge_runtime.protocol import Received
    from firmware_protocol import AccelBlock

    rng = np.random.default_rng(seed)
    samples = {"noise": rng.integers(-3000, 3000, (n, channels)), "zeros": np.zeros((n, channels)),
               "clipped": np.full((n, channels), 32767)}[fill].astype(np.int16)
    edges = None
    if n_edges is not None:
        span = int(n / fs * 1e9)
        edges = np.unique(rng.integers(0, max(span, 1), n_edges)).astype(np.uint32) if span > 1 else np.array([],
                                                                                                             np.uint32)
    block = AccelBlock(0, 0, fs, np.full(channels, 1e-3, np.float32), samples, speed, edges)
    record = pipeline.handle(Received(0, block))
    json.dumps(record, allow_nan=False)


@settings(max_examples=int(os.environ.get("EDGE_FUZZ_EXAMPLES", 150)), deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    amps=st.lists(st.floats(0.0, 1e6), min_size=1, max_size=8),
    speed=st.one_of(st.none(), st.floats(0.0, 5000.0)),
    phase=st.booleans(),
    version=st.sampled_from([1, 2]),
)
def test_any_valid_summary_gives_a_record_that_serialises(pipeline, amps, speed, phase, version):
    from edge_runtime.protocol import Received
    from firmware_protocol import Summary1X

    kw = {"window_s": 0.5} if version == 2 else {}
    try:
        s = Summary1X(0, 0, np.array(amps), np.zeros(len(amps)) if phase else None, speed, version=version, **kw)
    except ValueError:
        return  # outside what the protocol lets a node send
    json.dumps(pipeline.handle(Received(0, s)), allow_nan=False)
