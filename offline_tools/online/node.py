"""The simulated node's frames in the order it sends them: blocks (or 1X summaries) and status heartbeats.

A block is sent when its last sample is in (t_start + N / f_s); a status frame every
``status_period_s`` and at every change of health (PROTOCOL.md 3.3). Each frame type has its own
``seq`` counter starting at ``node.start_seq`` and wrapping at 2**32. Sensor timestamps are
``clock_start_us`` + scenario time. Frames are of the node's ``protocol_version`` (default 2: with
the node's address and a random non-zero ``boot_id`` drawn once per run, i.e. per boot).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from firmware_protocol import Frame, Health, Status

from ..physics.solver import ImbalanceSolver
from .faults import FaultInjector
from .scenario import Scenario
from .synthesis import BlockSynthesizer, BlockTruth, summary_frame

__all__ = ["NodeFrame", "node_frames"]

_U32 = 1 << 32


@dataclass(frozen=True, eq=False)
class NodeFrame:
    """One frame the node produces, with when it is sent and what was true."""

    index: int
    """Position among all frames the node produces (0-based; fault schedules name these)."""
    t_emit_s: float
    """Scenario time at which it is sent, s."""
    frame_type: str
    """'block', 'summary' or 'status'."""
    frame: Frame
    truth: BlockTruth | None = None


def node_frames(scenario: Scenario, solver: ImbalanceSolver, rng: np.random.Generator,
                faults: FaultInjector) -> Iterator[NodeFrame]:
    """The node's frames in sending order (health from ``faults``' schedule)."""
    node = scenario.node
    boot_id = int(rng.integers(1, 2**32)) if node.protocol_version == 2 else 0  # random at each boot, non-zero
    syn = BlockSynthesizer(scenario, solver, rng)
    n_blocks = syn.block_count
    block_dur = node.samples_per_channel / node.sample_rate_hz
    events: list[tuple[float, int, str, int]] = []  # (t_emit, order, kind, k)
    for k in range(n_blocks):
        events.append((k * node.block_period_s + block_dur, 1, "block", k))
    n_status = int(math.floor(scenario.duration_s / node.status_period_s + 1e-9)) + 1
    times = {round(j * node.status_period_s, 9) for j in range(n_status)}
    times |= {t for t in faults.health_changes() if t <= scenario.duration_s}
    events += [(t, 0, "status", 0) for t in sorted(times)]
    heapq.heapify(events)
    seq = {"block": node.start_seq, "summary": node.start_seq, "status": node.start_seq}
    index = 0
    while events:
        t, _, kind, k = heapq.heappop(events)
        ts = node.clock_start_us + int(round(t * 1e6))
        if kind == "status":
            health, bits = faults.health_at(t)
            v2 = {"boot_id": boot_id, "node": node.node_id} if node.protocol_version == 2 else {}
            frame = Status(seq["status"], ts, Health[health], bits, 0, node.firmware_version,
                           version=node.protocol_version, **v2)
            seq["status"] = (seq["status"] + 1) % _U32
            yield NodeFrame(index, t, "status", frame)
            index += 1
            continue
        t0_us = node.clock_start_us + int(round(k * node.block_period_s * 1e6))
        block, truth = syn.accel_block(k, seq["block"], t0_us, boot_id=boot_id)
        if node.payload == "blocks":
            seq["block"] = (seq["block"] + 1) % _U32
            yield NodeFrame(index, t, "block", block, truth)
            index += 1
            continue
        summary = summary_frame(block, seq["summary"])
        if summary is None:  # under two keyphasor edges: the node has no 1X to send
            continue
        seq["summary"] = (seq["summary"] + 1) % _U32
        yield NodeFrame(index, t, "summary", summary, truth)
        index += 1
