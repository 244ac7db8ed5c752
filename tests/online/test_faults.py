"""Fault injectors: each does what it says to the bytes, and the counts are what was done."""

from __future__ import annotations

import numpy as np
import pytest
from online_fixtures import doc

from firmware_protocol import CrcError, Health, Status, TruncatedFrame, decode_frame, encode_frame
from offline_tools.online.faults import FaultInjector, flip_bit, truncate
from offline_tools.online.scenario import FRAME_FAULTS, parse_scenario


def _frame(seq: int) -> bytes:
    return encode_frame(Status(seq, 1000 * seq, Health.OK))


def test_every_bit_flip_is_a_crc_error_and_every_truncation_truncated():
    rng = np.random.default_rng(0)
    for seq in range(500):
        with pytest.raises(CrcError):
            decode_frame(flip_bit(_frame(seq), rng))
        with pytest.raises(TruncatedFrame):
            decode_frame(truncate(_frame(seq), rng))


def _injector(spec, faults: dict, seed: int = 0) -> FaultInjector:
    return FaultInjector(parse_scenario(doc(faults=faults), spec).faults, np.random.default_rng(seed))


def test_rates_give_binomial_counts(spec):
    n, rate = 20000, 0.04
    inj = _injector(spec, {k: {"rate": rate} for k in FRAME_FAULTS})
    out = []
    for i in range(n):
        items, _ = inj.apply(i, "status", _frame(i))
        out += items
    out += inj.flush()
    sd = (n * rate * (1 - rate)) ** 0.5
    counts = {k: inj.counts[k]["status"] for k in FRAME_FAULTS}
    for k, c in counts.items():
        assert abs(c - n * rate) < 4 * sd, (k, c)
    # what came out is exactly what the counts say went in
    assert len(out) == n - counts["drop"] + counts["duplicate"]
    bad = {"crc": 0, "trunc": 0}
    for b in out:
        try:
            decode_frame(b)
        except CrcError:
            bad["crc"] += 1
        except TruncatedFrame:
            bad["trunc"] += 1
    assert bad == {"crc": counts["bitflip"], "trunc": counts["truncate"]}


def test_schedules_and_reorder_semantics(spec):
    inj = _injector(spec, {"drop": {"frames": [1]}, "duplicate": {"frames": [3]}, "reorder": {"frames": [5]},
                           "bitflip": {"frames": [8]}})
    sent, faults = [], []
    for i in range(8):
        items, fault = inj.apply(i, "block" if i != 6 else "status", i)  # objects: no byte faults needed here
        sent += items
        faults.append(fault)
    assert faults == [None, "drop", None, "duplicate", None, "reorder", None, None]
    # 5 is held back past 6 (another type) and sent right after 7, the next block
    assert sent == [0, 2, 3, 3, 4, 6, 7, 5]
    with pytest.raises(ValueError, match="needs the frame's bytes"):
        inj.apply(8, "block", 8)
    assert inj.summary() == {"drop": {"block": 1}, "duplicate": {"block": 1}, "reorder": {"block": 1},
                             "bitflip": {"block": 1}}


def test_link_and_health_windows(spec):
    inj = _injector(spec, {"stall": [{"at_s": 2.0, "duration_s": 1.0}], "reopen": [{"at_s": 5.0, "duration_s": 0.5}],
                           "health": [{"at_s": 1.0, "duration_s": 3.0, "health": "DEGRADED", "error_bits": 4},
                                      {"at_s": 2.0, "duration_s": 1.0, "health": "FAULT"}]})
    assert [inj.link_state(t) for t in (1.9, 2.0, 2.99, 3.0, 5.2, 5.5)] == ["up", "stalled", "stalled", "up",
                                                                           "closed", "up"]
    assert [inj.health_at(t) for t in (0.5, 1.5, 2.5, 3.5, 4.0)] == [("OK", 0), ("DEGRADED", 4), ("FAULT", 0),
                                                                     ("DEGRADED", 4), ("OK", 0)]
    assert inj.health_changes() == [1.0, 2.0, 3.0, 4.0]
