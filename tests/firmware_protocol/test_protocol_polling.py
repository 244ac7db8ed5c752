"""Polled medium access on half-duplex RS-485 (PROTOCOL.md 5.1.1): the POLL message, the
node's turn accounting and a byte-level simulation of several nodes on one shared pair."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from firmware_protocol import (
    POLL_MIN_WIRE_BYTES,
    AccelBlock,
    Flag,
    Health,
    MalformedFrame,
    Poll,
    Status,
    StreamDecoder,
    decode_frame,
    encode_frame,
    encode_wire,
)
from firmware_protocol.polling import (
    CLOSE_WIRE_BYTES,
    GUARD_CHARS,
    POLL_WIRE_BYTES,
    TURN_SILENCE_S,
    NodeTxQueue,
    PollTurn,
    polled_line_load,
)
from firmware_protocol.spec import StatusError

BAUD = 921_600
CHAR_S = 10 / BAUD  # 8N1: one tick of the simulation is one character time
SILENCE_TICKS = round(TURN_SILENCE_S / CHAR_S)
REPLY_DELAY_TICKS = 20  # ~0.22 ms, inside REPLY_START_S


def _recrc(raw: bytearray) -> bytes:
    struct.pack_into("<I", raw, len(raw) - 4, zlib.crc32(raw[:-4]))
    return bytes(raw)


# ---- the message -----------------------------------------------------------------------------


def test_poll_round_trips_and_is_40_bytes() -> None:
    p = Poll(8, 125, 18_700, 4, node=3, boot_id=0xC0FFEE)
    raw = encode_frame(p)
    assert len(raw) == 40 and raw[1] == 0x84 and raw[24] == 3
    assert decode_frame(raw) == p and len(encode_wire(p)) == POLL_WIRE_BYTES == 43


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(node=255), "not 255"),
        (dict(max_wire_bytes=50), "closing status"),
        (dict(max_wire_bytes=2**32), "max_wire_bytes"),
        (dict(max_frames=-1), "max_frames"),
        (dict(max_frames=65536), "max_frames"),
    ],
)
def test_poll_refuses_bad_arguments(kw: dict, match: str) -> None:
    args = dict(seq=1, timestamp_us=2, max_wire_bytes=1000, max_frames=2, node=1) | kw
    with pytest.raises(ValueError, match=match):
        Poll(**args)


@pytest.mark.parametrize("offset, value", [(24, 255), (28, 50), (34, 1)])  # broadcast, no room, reserved
def test_decoder_refuses_bad_poll_frames(offset: int, value: int) -> None:
    raw = bytearray(encode_frame(Poll(1, 2, 1000, 2, node=1)))
    raw[offset : offset + 1] = bytes([value])
    if offset == 28:
        raw[29:32] = b"\0\0\0"
    with pytest.raises(MalformedFrame):
        decode_frame(_recrc(raw))


def test_turn_books_whole_frames_within_both_budgets() -> None:
    turn = PollTurn(Poll(1, 2, CLOSE_WIRE_BYTES + 250, 3, node=1))
    assert [turn.take(100), turn.take(100), turn.take(100)] == [True, True, False]  # bytes run out
    turn = PollTurn(Poll(1, 2, 10_000, 2, node=1))
    assert [turn.take(10), turn.take(10), turn.take(10)] == [True, True, False]  # count runs out
    assert PollTurn(Poll(1, 2, POLL_MIN_WIRE_BYTES, 5, node=1)).take(1) is False  # presence check only


def test_polled_line_load_default_block() -> None:
    # one default-block node streamed point to point needs 232 188 baud (PROTOCOL.md 5.1)
    one = polled_line_load(1, polls_per_s=1.25)
    assert one == pytest.approx((18575 * 1.25 + 1.25 * (43 + 51 + 2)) * 10 / BAUD + 1.25e-3)
    assert polled_line_load(3) < 0.8 < 1.0 < polled_line_load(4)  # three nodes per 921 600-baud pair
    with pytest.raises(ValueError, match="queues would grow"):
        polled_line_load(1, polls_per_s=1.0)


# ---- node queue ------------------------------------------------------------------------------


def _block(node: int, seq: int, rng: np.random.Generator, n: int = 48, flags: int = Flag.POLLED) -> AccelBlock:
    samples = rng.integers(-3000, 3000, size=(n, 2), dtype=np.int16)
    return AccelBlock(seq, seq * 9375, 5120.0, [0.01, 0.02], samples, flags=flags, node=node, boot_id=0x1000 + node)


def test_queue_drops_the_oldest_when_full_and_counts_it() -> None:
    rng = np.random.default_rng(0)
    q = NodeTxQueue(2)
    for s in range(5):
        q.push(_block(1, s, rng))
    assert len(q) == 2 and q.lost_frames == 3 and q.lost_samples == 3 * 48
    sent = [_unwire(w).seq for w in q.take_turn(Poll(1, 2, 10_000, 9, node=1))]
    assert sent == [3, 4] and len(q) == 0


def test_queue_drops_a_frame_no_turn_can_carry() -> None:
    rng = np.random.default_rng(1)
    q = NodeTxQueue(4)
    q.push(_block(1, 0, rng, n=400))  # ~1.6 kB on the line
    q.push(_block(1, 1, rng, n=8))
    out = q.take_turn(Poll(1, 2, CLOSE_WIRE_BYTES + 400, 4, node=1))
    assert [_unwire(w).seq for w in out] == [1] and q.lost_frames == 1 and q.lost_samples == 400


def _unwire(wire: bytes):
    (got,) = StreamDecoder().feed(wire)
    return got


# ---- three nodes on one shared half-duplex pair ------------------------------------------------


class _Node:
    """A node's serial side: listens, and drives the line only in a turn (or always if streaming)."""

    def __init__(self, address: int, capacity: int, period_ticks: int, rng: np.random.Generator, polled: bool = True):
        self.address, self.period, self.rng, self.polled = address, period_ticks, rng, polled
        self.queue = NodeTxQueue(capacity)
        self.rx: StreamDecoder = StreamDecoder()
        self.tx, self.start_at, self.made, self.status_seq = b"", 0, [], 0

    def produce(self, t: int) -> None:
        if t % self.period == self.address:  # staggered block clocks
            blk = _block(self.address, len(self.made), self.rng, flags=Flag.POLLED if self.polled else 0)
            self.made.append(blk)
            if self.polled:
                self.queue.push(blk)
            else:  # streaming (point-to-point / 4-wire) mode: send at once
                self.tx += encode_wire(blk)

    def drive(self, t: int) -> int | None:
        if self.tx and t >= self.start_at:
            b, self.tx = self.tx[0], self.tx[1:]
            return b
        return None

    def hear(self, t: int, byte: int) -> None:
        for item in self.rx.feed(bytes([byte])):
            if isinstance(item, Poll) and item.node == self.address:  # other types and addresses: ignored
                status = Status(
                    self.status_seq, t, Health.DEGRADED if self.queue.lost_frames else Health.OK,
                    StatusError.TX_OVERFLOW if self.queue.lost_frames else 0, self.queue.lost_samples,
                    flags=Flag.POLLED, node=self.address, boot_id=0x1000 + self.address,
                )  # fmt: skip
                self.status_seq += 1
                self.tx = b"".join(self.queue.take_turn(item)) + encode_wire(status)
                self.start_at = t + REPLY_DELAY_TICKS


class _Host:
    """Polls the addresses in turn; a turn ends at the node's closing status or after silence."""

    def __init__(self, addresses: list[int], max_wire_bytes: int, max_frames: int):
        self.addresses, self.max_wire_bytes, self.max_frames = addresses, max_wire_bytes, max_frames
        self.rx: StreamDecoder = StreamDecoder()
        self.turn, self.seq, self.tx, self.state, self.last = -1, 0, b"", "guard", 0
        self.got: dict[int, list] = {a: [] for a in addresses}
        self.timeouts: dict[int, int] = dict.fromkeys(addresses, 0)
        self.statuses: dict[int, Status] = {}

    def drive(self, t: int) -> int | None:
        if self.state == "guard" and t - self.last >= GUARD_CHARS:
            self.turn = (self.turn + 1) % len(self.addresses)
            poll = Poll(self.seq, t, self.max_wire_bytes, self.max_frames, node=self.addresses[self.turn])
            self.seq, self.tx, self.state = self.seq + 1, encode_wire(poll), "send"
        if self.state == "send":
            b, self.tx = self.tx[0], self.tx[1:]
            if not self.tx:
                self.state, self.last = "wait", t
            return b
        if self.state == "wait" and t - self.last > SILENCE_TICKS:
            self.timeouts[self.addresses[self.turn]] += 1
            self.state, self.last = "guard", t
        return None

    def hear(self, t: int, byte: int) -> None:
        self.last = t
        for item in self.rx.feed(bytes([byte])):
            assert not isinstance(item, Exception), item
            if isinstance(item, Status) and item.node == self.addresses[self.turn]:
                self.statuses[item.node] = item
                self.state = "guard"
            elif isinstance(item, AccelBlock):
                self.got[item.node].append(item)


def _simulate(nodes: list[_Node], host: _Host | None, produce_ticks: int, total_ticks: int) -> int:
    """Run the shared line one character time per tick; returns the number of collisions."""
    collisions = 0
    for t in range(total_ticks):
        if t < produce_ticks:
            for n in nodes:
                n.produce(t)
        talkers = [(p, b) for p in ([host] if host else []) + nodes if (b := p.drive(t)) is not None]
        if len(talkers) > 1:
            collisions += 1
        if len(talkers) == 1:  # a lone driver's byte reaches every receiver but its own
            src, byte = talkers[0]
            for p in ([host] if host else []) + nodes:
                if p is not src:
                    p.hear(t, byte)
    return collisions


def test_three_polled_nodes_share_one_line_without_collision() -> None:
    rng = np.random.default_rng(7)
    nodes = [_Node(a, capacity=8, period_ticks=1500, rng=rng) for a in (3, 17, 254)]
    # each block is 271 bytes on the line: one per node every 1500 ticks, 54 % of the line with three nodes
    host = _Host([3, 17, 254], max_wire_bytes=1200, max_frames=4)
    collisions = _simulate(nodes, host, produce_ticks=30_000, total_ticks=34_000)
    assert collisions == 0
    for n in nodes:
        assert len(n.made) == 20 and len(n.queue) == 0 and n.queue.lost_frames == 0
        assert host.got[n.address] == n.made  # every block, in order, bit-exact
        assert host.statuses[n.address].error_bits == 0 and host.timeouts[n.address] == 0
        assert all(b.flags & Flag.POLLED for b in host.got[n.address])  # the node says it is polled
    assert sum(host.rx.stats.errors.values()) == 0 and host.rx.stats.frames > 3 * 20


def test_an_absent_node_costs_a_timeout_not_the_others_data() -> None:
    rng = np.random.default_rng(8)
    nodes = [_Node(a, capacity=8, period_ticks=1500, rng=rng) for a in (1, 2)]
    host = _Host([1, 9, 2], max_wire_bytes=1200, max_frames=4)  # nothing answers at 9
    assert _simulate(nodes, host, produce_ticks=15_000, total_ticks=19_000) == 0
    assert host.timeouts[9] > 0 and host.timeouts[1] == host.timeouts[2] == 0
    assert all(host.got[n.address] == n.made and len(n.made) == 10 for n in nodes)


def test_a_node_polled_too_rarely_reports_what_it_dropped() -> None:
    rng = np.random.default_rng(9)
    node = _Node(5, capacity=2, period_ticks=300, rng=rng)  # a block every 300 ticks
    host = _Host([5], max_wire_bytes=CLOSE_WIRE_BYTES + 300, max_frames=1)  # one 271-byte block per turn
    assert _simulate([node], host, produce_ticks=6000, total_ticks=9000) == 0
    got = [b.seq for b in host.got[5]]
    lost = len(node.made) - len(got)
    assert len(got) > 5 and lost == node.queue.lost_frames > 0 and got == sorted(got)  # the gaps are the dropped blocks
    last = host.statuses[5]
    assert last.error_bits & StatusError.TX_OVERFLOW and last.dropped_samples == 48 * lost


def test_streaming_nodes_on_a_shared_pair_collide() -> None:
    """The reason for polling: two nodes left in streaming mode talk over each other."""
    rng = np.random.default_rng(10)
    nodes = [_Node(a, capacity=8, period_ticks=400, rng=rng, polled=False) for a in (0, 100)]
    assert _simulate(nodes, None, produce_ticks=4000, total_ticks=5000) > 0
