"""The clock discipline of PROTOCOL.md 5.4 (firmware_protocol.timesync; the C one is compared in test_protocol_c)."""

from __future__ import annotations

import random

import pytest

from firmware_protocol.timesync import AGREE_COUNT, ClockSync, host_time_us, sync_check, sync_step


def _node_latch(true_us: int, ppm: float, offset_us: int, jitter_us: int, rnd: random.Random) -> int:
    return int(true_us * (1 + ppm * 1e-6)) + offset_us + rnd.randint(-jitter_us, jitter_us)


@pytest.mark.parametrize("ppm", [-100.0, -20.0, 0.0, 50.0, 100.0])
def test_time_synced_is_reached_after_three_agreeing_syncs_and_then_holds_within_1_ms(ppm: float) -> None:
    rnd = random.Random(int(ppm) + 7)
    state = ClockSync()
    for k in range(60):
        true_us = 5_000_000 + k * 1_000_000  # the host clock at each TIME_SYNC (1 s period)
        latch = _node_latch(true_us, ppm, -3_000_000, 150, rnd)
        state, info = sync_step(state, true_us, latch, link_delay_us=11, period_ms=1000)
        assert state.synced == (k >= AGREE_COUNT - 1), (k, info)
        if state.synced:  # what the node now stamps is host time within +-1 ms
            assert abs(host_time_us(state, latch) - true_us) < 1000, (k, info)


def test_a_step_clears_time_synced_and_a_moderate_error_only_restarts_the_count() -> None:
    state = ClockSync()
    for k in range(3):
        state, _ = sync_step(state, k * 1_000_000, k * 1_000_000 + 42)
    assert state.synced and state.agree == 3 and state.offset_us == -42
    state, info = sync_step(state, 3_000_000 + 800, 3_000_042)  # 800 us off: restart the count, keep the flag
    assert not info.stepped and info.error_us == 800 and state.synced and state.agree == 1
    state, info = sync_step(state, 4_000_000 + 5_000, 4_000_042)  # 5 ms off: a step
    assert info.stepped and not state.synced and state.offset_us == 5_000 - 42
    for k in range(5, 7):
        state, _ = sync_step(state, k * 1_000_000 + 5_000, k * 1_000_000 + 42)
    assert state.synced


def test_silence_for_three_periods_clears_time_synced() -> None:
    state = ClockSync()
    for k in range(3):
        state, _ = sync_step(state, k * 500_000, k * 500_000, period_ms=500)
    assert state.synced
    assert sync_check(state, 1_000_000 + 1_500_000).synced  # exactly three periods: still synced
    lost = sync_check(state, 1_000_000 + 1_500_001)
    assert not lost.synced and lost.agree == 0 and lost.offset_us == state.offset_us
    assert sync_check(ClockSync(), 10**12) == ClockSync()  # never synced: nothing to clear
    with pytest.raises(ValueError):
        sync_step(state, 0, 0, period_ms=0)
