"""Robustness of the stages after the link: what is not diagnosed, predict-only, budget, drops, reconnects."""

from __future__ import annotations

import json

import numpy as np
import pytest
from edge_signals import blocks_for_truth, synthetic_block

from edge_runtime import cli
from edge_runtime.bundle import load_bundle
from edge_runtime.errors import LinkLost
from edge_runtime.pipeline import Pipeline, Settings
from edge_runtime.protocol import Received
from edge_runtime.transport import ReplayLink
from firmware_protocol import AccelBlock, Flag, Health, Status, Summary1X, encode_wire

TRUTH = np.array([3e-4, 0.9])


@pytest.fixture(scope="module")
def bundle():
    return load_bundle()


@pytest.fixture()
def pipe(bundle):
    return Pipeline(bundle)


def _summary(pipe, speed, amp_um=None, seq=0, flags=0):
    amp_um = pipe.model.predict(TRUTH, speed)[0] if amp_um is None else amp_um
    acc = np.asarray(amp_um) * 1e-6 * speed**2
    return Summary1X(seq, seq * 800_000, acc, np.zeros(2), speed, flags=flags, version=1)


def test_clipped_fault_and_slow_frames_are_not_diagnosed(pipe):
    before = pipe._filter(0)[0]
    r = pipe.handle(Received(0, _summary(pipe, 2000.0, flags=int(Flag.CLIPPED))))
    assert not r["diagnosed"] and "clipped" in r["flags"] and not r["updated"]
    r = pipe.handle(Received(0, _summary(pipe, 100.0, seq=1)))
    assert "below_min_speed" in r["flags"]
    pipe.handle(Received(0, Status(0, 0, Health.FAULT)))
    r = pipe.handle(Received(0, _summary(pipe, 2000.0, seq=2)))
    assert "node_fault" in r["flags"]
    after = pipe._filter(0)[0]
    assert np.array_equal(before.x, after.x) and np.array_equal(before.P, after.P) and after.k == before.k
    pipe.handle(Received(0, Status(1, 0, Health.OK)))
    assert pipe.handle(Received(0, _summary(pipe, 2000.0, seq=3)))["diagnosed"]
    assert pipe.counters.skipped == {"clipped": 1, "below_min_speed": 1, "node_fault": 1}


def test_out_of_domain_frames_are_predict_only(pipe):
    r = pipe.handle(Received(0, _summary(pipe, 2000.0, amp_um=[500.0, 900.0])))
    assert "amplitude_out_of_domain" in r["flags"] and r["diagnosed"] and not r["updated"]
    r = pipe.handle(Received(0, _summary(pipe, 4500.0, amp_um=[1.0, 1.0], seq=1)))
    assert "speed_out_of_domain" in r["flags"] and not r["updated"]
    state = pipe._filter(0)[0]
    assert np.array_equal(state.x, pipe.bundle.config["filter"]["initial_state"]) and state.k == 2
    assert pipe.counters.predict_only == 2


def test_a_frame_over_budget_is_predict_only_and_counted(bundle):
    pipe = Pipeline(bundle, Settings(budget_s=1e-6))
    r = pipe.handle(Received(0, _summary(pipe, 2000.0)))
    assert "over_budget" in r["flags"] and not r["updated"]
    assert pipe.counters.over_budget == 1 and pipe.summary()["over_budget"] == 1


def test_harmonic_ambiguity_and_missing_1x_are_not_diagnosed(pipe):
    rng = np.random.default_rng(0)
    block, _ = synthetic_block(rng, 1500.0, np.array([2.0, 1.0]), keyphasor=False, reported_speed=3000.0)
    r = pipe.handle(Received(0, block))
    assert "harmonic_ambiguous" in r["flags"] and not r["diagnosed"]
    bare = AccelBlock(1, 0, block.sample_rate_hz, block.scale, block.samples)
    assert "no_1x" in pipe.handle(Received(0, bare))["flags"]


def test_a_full_queue_drops_the_oldest_and_counts_it(tmp_path, bundle):
    pipe = Pipeline(bundle)
    blocks = blocks_for_truth(pipe.model, TRUTH, 40, np.random.default_rng(1))
    f = tmp_path / "wire.bin"
    out = tmp_path / "out.jsonl"
    # paced in real time a replay is a live sensor: a full queue drops (timestamps 0.2 ms apart, faster than the filter)
    blocks = [AccelBlock(b.seq, b.seq * 200, b.sample_rate_hz, b.scale, b.samples, b.speed_rad_s, b.keyphasor_ns)
              for b in blocks]
    f.write_bytes(b"".join(encode_wire(b) for b in blocks))
    assert cli.main(["--replay", str(f), "--output", str(out), "--queue-size", "1", "--realtime"]) == 0
    s = json.loads(out.read_text().splitlines()[-1])
    assert s["dropped"] > 0 and s["frames"] + s["dropped"] == 40 and s["lost"] == 0
    # as fast as possible it waits for room: nothing dropped
    out2 = tmp_path / "out2.jsonl"
    assert cli.main(["--replay", str(f), "--output", str(out2), "--queue-size", "1"]) == 0
    s = json.loads(out2.read_text().splitlines()[-1])
    assert s["dropped"] == 0 and s["frames"] == 40


class FlakyReplay(ReplayLink):
    """A replay that loses the link once after its first chunk (a USB adapter unplugged)."""

    def __init__(self, path):
        super().__init__(path)
        self.reads = 0

    def read(self, timeout):
        self.reads += 1
        if self.reads == 2:
            raise LinkLost("unplugged")
        return super().read(timeout)


def test_link_loss_reconnects_and_keeps_the_filter(tmp_path, bundle):
    pipe = Pipeline(bundle)
    blocks = blocks_for_truth(pipe.model, TRUTH, 8, np.random.default_rng(2))
    f = tmp_path / "wire.bin"
    f.write_bytes(b"".join(encode_wire(b) for b in blocks))
    out = tmp_path / "out.jsonl"
    link = FlakyReplay(f)
    assert cli.main(["--replay", str(f), "--output", str(out)], link=link) == 0
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert lines[-1]["reconnects"] == 1
    # the replay reopens at its start: the filter kept its state and saw the frames again as out of order
    assert lines[-1]["frames"] >= 8 and lines[-1]["out_of_order"] >= 1
