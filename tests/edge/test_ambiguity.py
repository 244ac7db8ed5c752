"""One steady speed: two (magnitude, location) modes fit the two 1X amplitudes; the record says so."""

from __future__ import annotations

import jsonschema
import numpy as np
import pytest

from edge_runtime.bundle import load_bundle
from edge_runtime.pipeline import Pipeline
from edge_runtime.protocol import Received
from edge_runtime.sink import load_output_schema
from firmware_protocol import Summary1X

TRUTH = np.array([3.0e-4, 0.80])
"""kg m, m: at 3000 rad/s the default bundle predicts nearly the same amplitudes at (1.35e-4, 0.97)."""


@pytest.fixture(scope="module")
def bundle():
    return load_bundle()


def _run(bundle, speeds, seed=1):
    pipe = Pipeline(bundle)
    rng = np.random.default_rng(seed)
    records = []
    for seq, speed in enumerate(speeds):
        amp = pipe.model.predict(TRUTH, speed)[0] + 0.01 * rng.standard_normal(2)  # the 0.01 um sensor noise
        item = Summary1X(seq, seq * 800_000, amp * 1e-6 * speed**2, np.zeros(2), speed, window_s=0.8)
        records.append(pipe.handle(Received(0, item)))
    return pipe, records


def _covers(rec, x):
    m, loc = rec["parameters"]["magnitude"], rec["parameters"]["location"]
    return m["lo95"] <= x[0] <= m["hi95"] and loc["lo95"] <= x[1] <= loc["hi95"]


def test_one_steady_speed_is_flagged_and_its_interval_covers_both_modes(bundle):
    pipe, records = _run(bundle, [3000.0] * 30)
    last = records[-1]
    assert all("ambiguous" in r["flags"] for r in records[3:])
    assert _covers(last, TRUTH) and _covers(last, [1.35e-4, 0.97])
    # the filter alone (one mode) would exclude one of them: the interval is the mixture's, not the mode's
    f = pipe.nodes[0].filter
    sd = np.sqrt(np.diag(f.P))
    assert not all((np.abs(f.x - np.asarray(x)) < 1.96 * sd).all() for x in (TRUTH, [1.35e-4, 0.97]))
    # the alarm steps on the mixture's P(exceed), which lies between the modes' (one above U_per, one below)
    assert 0.02 < last["p_exceed"] < 0.95 and last["alarm"] == "ok"
    jsonschema.Draft202012Validator(load_output_schema()).validate(last)


def test_speed_variation_resolves_the_ambiguity_to_the_truth(bundle):
    speeds = [3000.0] * 15 + [3000.0 + 100.0 * np.sin(k / 3.0) for k in range(40)]
    _, records = _run(bundle, speeds)
    assert "ambiguous" in records[14]["flags"]
    last = records[-1]
    assert "ambiguous" not in last["flags"] and pipe_free_of_grid(records)
    m = last["parameters"]["magnitude"]
    assert _covers(last, TRUTH) and not _covers(last, [1.35e-4, 0.97])
    assert m["hi95"] - m["lo95"] < 0.2 * (records[14]["parameters"]["magnitude"]["hi95"]
                                         - records[14]["parameters"]["magnitude"]["lo95"])
    assert last["alarm"] == "alarm"  # 3e-4 kg m is over the permissible unbalance once one mode is left


def pipe_free_of_grid(records):
    """The flag, once cleared, stays cleared over the varying-speed frames."""
    seen = [i for i, r in enumerate(records) if "ambiguous" in r["flags"]]
    return all("ambiguous" not in r["flags"] for r in records[seen[-1] + 1:])
