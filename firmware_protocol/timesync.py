"""The node's clock discipline of PROTOCOL.md 5.4: what ``TIME_SYNCED`` means and how it is reached.

Reference implementation (pure functions over a small immutable state, integers only, so
that ``fp_timesync_*`` in the C header reproduces it exactly; a test compares them).  The
node keeps an offset with host time = local time + offset:

    measured_k = host_us_k + link_delay_us - latch_local_us_k     (one TIME_SYNC frame)
    e_k        = measured_k - offset_{k-1}
    offset_k   = measured_k                 first sync, or |e_k| > STEP_US (a step)
               = offset_{k-1} + trunc(e_k / SLEW_DIV)   otherwise (slewing)

``TIME_SYNCED`` is set once AGREE_COUNT consecutive syncs have |e_k| <= AGREE_US (the first
sync counts as one); it is cleared by a step and when no sync came for LOSS_PERIODS x
sync_period_ms.  With a sync
every second, a node clock within 100 ppm of the host's stays inside AGREE_US (the offset
lags a drift d by about d x period x SLEW_DIV: 400 us at 100 ppm).
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = [
    "AGREE_US",
    "STEP_US",
    "AGREE_COUNT",
    "LOSS_PERIODS",
    "SLEW_DIV",
    "ClockSync",
    "SyncInfo",
    "sync_step",
    "sync_check",
    "host_time_us",
]

AGREE_US = 500  # a sync "agrees" when it moves the estimate by at most this much, us
STEP_US = 1000  # a larger error steps the clock and clears TIME_SYNCED, us
AGREE_COUNT = 3  # consecutive agreeing syncs that set TIME_SYNCED
LOSS_PERIODS = 3  # sync periods without a TIME_SYNC that clear it
SLEW_DIV = 4  # the estimate moves by 1/SLEW_DIV of each small error


class ClockSync(NamedTuple):
    """The node's clock-discipline state; ``ClockSync()`` before the first TIME_SYNC."""

    offset_us: int = 0
    """host clock = local clock + offset_us, microseconds."""
    agree: int = 0
    """Consecutive syncs within AGREE_US (the first sync counts as one)."""
    synced: bool = False
    """TIME_SYNCED."""
    have_offset: bool = False
    last_sync_local_us: int = 0
    """Local clock at the last TIME_SYNC's latch, us."""
    period_ms: int = 1000
    """sync_period_ms of the last TIME_SYNC."""


class SyncInfo(NamedTuple):
    measured_offset_us: int
    """host_us + link_delay_us - latch_local_us of this sync."""
    error_us: int
    """measured - previous estimate (0 at the first sync)."""
    stepped: bool
    """The offset was set to the measurement (first sync or |error| > STEP_US)."""


def _trunc_div(a: int, b: int) -> int:
    """a / b rounded toward zero, as C's integer division."""
    q = abs(a) // b
    return q if a >= 0 else -q


def sync_step(
    state: ClockSync, host_us: int, latch_local_us: int, link_delay_us: int = 0, period_ms: int = 1000
) -> tuple[ClockSync, SyncInfo]:
    """One TIME_SYNC received: ``host_us`` from its header, ``latch_local_us`` the node's clock
    at its leading delimiter, ``link_delay_us`` the known link latency (serial: one byte time)."""
    if period_ms < 1 or link_delay_us < 0:
        raise ValueError("period_ms must be >= 1 and link_delay_us >= 0")
    measured = host_us + link_delay_us - latch_local_us
    if not state.have_offset:
        new = ClockSync(measured, 1, AGREE_COUNT <= 1, True, latch_local_us, period_ms)
        return new, SyncInfo(measured, 0, True)
    err = measured - state.offset_us
    if abs(err) > STEP_US:
        new = ClockSync(measured, 1, False, True, latch_local_us, period_ms)
        return new, SyncInfo(measured, err, True)
    agree = state.agree + 1 if abs(err) <= AGREE_US else 1
    offset = state.offset_us + _trunc_div(err, SLEW_DIV)
    # an error between AGREE_US and STEP_US restarts the count but keeps TIME_SYNCED once reached
    new = ClockSync(offset, agree, state.synced or agree >= AGREE_COUNT, True, latch_local_us, period_ms)
    return new, SyncInfo(measured, err, False)


def sync_check(state: ClockSync, local_now_us: int) -> ClockSync:
    """Clears TIME_SYNCED when no TIME_SYNC came for LOSS_PERIODS x period (call it periodically)."""
    if state.have_offset and local_now_us - state.last_sync_local_us > LOSS_PERIODS * state.period_ms * 1000:
        return state._replace(synced=False, agree=0)
    return state


def host_time_us(state: ClockSync, local_us: int) -> int:
    """The host-clock timestamp of a local instant (what a synced node puts in its frames)."""
    return local_us + state.offset_us
