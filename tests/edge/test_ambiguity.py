"""One steady speed: two (magnitude, location) modes fit the two 1X amplitudes; the record says so."""

from __future__ import annotations

import jsonschema
import numpy as np

from edge_runtime.pipeline import Pipeline
from edge_runtime.protocol import Received
from edge_runtime.sink import load_output_schema
from firmware_protocol import Summary1X

TRUTH = np.array([3.0e-4, 0.80])
"""kg m, m: at 3000 rad/s the default bundle predicts nearly the same amplitudes at (1.35e-4, 0.97)."""


def _run(bundle, speeds, seed=1, truths=None):
    pipe = Pipeline(bundle)
    rng = np.random.default_rng(seed)
    records = []
    for seq, speed in enumerate(speeds):
        truth = TRUTH if truths is None else truths[seq]
        amp = pipe.model.predict(truth, speed)[0] + 0.01 * rng.standard_normal(2)  # the 0.01 um sensor noise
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
    assert "ambiguous" not in last["flags"] and _stays_cleared(records)
    m = last["parameters"]["magnitude"]
    assert _covers(last, TRUTH) and not _covers(last, [1.35e-4, 0.97])
    assert m["hi95"] - m["lo95"] < 0.2 * (records[14]["parameters"]["magnitude"]["hi95"]
                                         - records[14]["parameters"]["magnitude"]["lo95"])
    assert last["alarm"] == "alarm"  # 3e-4 kg m is over the permissible unbalance once one mode is left


def test_a_jump_into_the_ambiguous_state_is_flagged_by_the_mode_check(bundle):
    # (1.2e-4 kg m, 0.60 m) under speed variation, then a step to TRUTH held at exactly 3000 rad/s
    speeds = [3000.0 + 100.0 * np.sin(k / 3.0) for k in range(30)] + [3000.0] * 20
    truths = [np.array([1.2e-4, 0.60])] * 30 + [TRUTH] * 20
    _, records = _run(bundle, speeds, truths=truths)
    assert all("ambiguous" not in r["flags"] for r in records[5:30])
    flagged = [i for i, r in enumerate(records) if i >= 30 and "ambiguous" in r["flags"]]
    assert flagged and records[flagged[0]]["onnx_calls"] > 1  # raised by the mode check's grid after the run
    assert all("ambiguous" in r["flags"] for r in records[flagged[0]:])
    assert _covers(records[-1], TRUTH) and _covers(records[-1], [1.35e-4, 0.97])


def _stays_cleared(records):
    """The flag, once cleared, stays cleared over the varying-speed frames."""
    seen = [i for i, r in enumerate(records) if "ambiguous" in r["flags"]]
    return all("ambiguous" not in r["flags"] for r in records[seen[-1] + 1:])


def test_mixture_interval_and_exceedance_of_two_separated_modes():
    from edge_runtime.acquire import Mixture, mixture_moments
    from edge_runtime.estimate import AlarmConfig, mixture_exceed_probability, mixture_summary

    w = np.array([0.7, 0.3])
    means = np.array([[1.0, 0.0], [5.0, 0.0]])
    covs = np.array([np.diag([0.01, 1.0])] * 2)
    mix = Mixture(w, means, covs, np.array([True, False]), 0.3)
    low, high = np.array([-10.0, -10.0]), np.array([10.0, 10.0])
    x, P = mixture_moments(mix, basin=False)
    s = mixture_summary(["a", "b"], ["u", "u"], mix, x, P, low, high)["a"]
    assert s["lo95"] < 1.0 < 5.0 < s["hi95"] < 5.3 and s["lo95"] > 0.7  # each mode's tails, not a Gaussian's
    assert np.isclose(s["mean"], 0.7 * 1.0 + 0.3 * 5.0)
    scalar = AlarmConfig(3.0, 0, (), None)
    assert np.isclose(mixture_exceed_probability(mix, low, high, scalar), 0.3, atol=1e-9)
    # planes: |(a, b)| > 3 is the second mode's (its b sd 1 leaves the first mode above 3 with P ~ 0.005)
    planes = AlarmConfig(3.0, None, ((0, 1),), np.random.default_rng(0).standard_normal((4096, 2)))
    assert 0.3 <= mixture_exceed_probability(mix, low, high, planes) < 0.36


def test_the_kept_grid_lists_every_frame_of_its_first_fix(bundle):
    """The kept ambiguity's speeds are those of all the frames its grid holds (the first fix's three), not
    only the last one's. (First-fix frames 0.5 % apart in speed, where the rule would add a frame to the
    grid, already resolve this bundle's ambiguity: 3000 and 3016 rad/s do.)"""
    pipe, records = _run(bundle, [3000.0] * 6)
    amb = pipe.nodes[0].ambiguity
    assert all("ambiguous" in r["flags"] for r in records)
    assert amb.grid.frames == 3 and amb.speeds == amb.grid.speeds == (3000.0,) * 3
