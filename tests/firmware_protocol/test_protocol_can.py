"""CAN: arbitration IDs, classic-CAN assembly errors, ISO-TP over python-can's virtual bus."""

from __future__ import annotations

import uuid

import numpy as np
import pytest

from firmware_protocol import (
    AccelBlock,
    CanId,
    ClassicCanAssembler,
    ErrorKind,
    Health,
    MalformedFrame,
    NodeFrame,
    Status,
    Summary1X,
    TruncatedFrame,
    arbitration_id,
    decode_frame,
    encode_frame,
    frame_to_can,
    split_arbitration_id,
)
from firmware_protocol.testvectors import load_vectors

SUM = Summary1X(300, 123, [1.0, 2.0], [0.5, 1.0], 100.0, version=1)
ST = Status(7, 99, Health.FAULT, 3, 4, (1, 2, 3), version=1)


def test_arbitration_id_map() -> None:
    assert arbitration_id(CanId.SUMMARY_HEAD, 5) == 0x105
    assert split_arbitration_id(0x32F) == (CanId.STATUS_INFO, 15)
    assert split_arbitration_id(0x7E8) is None  # someone else's traffic
    ids = [int(k) for k in CanId]
    assert len(set(ids)) == len(ids) and all(i % 16 == 0 and i + 15 < 0x800 for i in ids)
    with pytest.raises(ValueError):
        arbitration_id(CanId.SUMMARY_HEAD, 16)


def test_classic_can_limits() -> None:
    block = AccelBlock(0, 0, 5120.0, [1.0], np.zeros((4, 1), np.int16), version=1)
    with pytest.raises(ValueError):
        frame_to_can(block, 1)  # blocks need CAN FD + ISO-TP
    with pytest.raises(ValueError):
        frame_to_can(Status(0, 0, Health.OK, flags=0x100, version=1), 1)
    assert len(frame_to_can(SUM, 1)) == 4 and len(frame_to_can(ST, 1)) == 3


def test_assembler_reports_broken_trains_and_keeps_going() -> None:
    asm = ClassicCanAssembler()
    s = frame_to_can(SUM, 2)
    t = frame_to_can(ST, 2)
    out = []
    out += asm.feed(s[1].arbitration_id, s[1].data)  # TIME without HEAD
    out += asm.feed(s[0].arbitration_id, s[0].data)
    out += asm.feed(s[0].arbitration_id, s[0].data)  # a new HEAD cuts the first train short
    out += asm.feed(t[0].arbitration_id, t[0].data)  # another kind interleaves freely
    for m in s[1:]:
        out += asm.feed(m.arbitration_id, m.data)
    for m in t[1:]:
        out += asm.feed(m.arbitration_id, m.data)
    out += asm.feed(0x7DF, b"\x02\x01\x0c")  # foreign traffic is ignored
    out += asm.feed(s[0].arbitration_id, s[0].data[:7])  # wrong DLC
    assert [type(x) for x in out] == [TruncatedFrame, TruncatedFrame, NodeFrame, NodeFrame, MalformedFrame]
    assert out[2].frame == SUM and out[3].frame == ST
    assert asm.frames == 2 and asm.ignored == 1
    assert asm.errors[ErrorKind.TRUNCATED] == 2 and asm.errors[ErrorKind.MALFORMED] == 1


def test_assembler_keeps_nodes_apart() -> None:
    asm = ClassicCanAssembler()
    a, b = frame_to_can(SUM, 3), frame_to_can(SUM, 4)
    out = [x for pair in zip(a, b, strict=True) for m in pair for x in asm.feed(m.arbitration_id, m.data)]
    assert [(x.node_id, x.frame) for x in out] == [(3, SUM), (4, SUM)]


def test_isotp_carries_a_default_block_over_can_fd() -> None:
    can = pytest.importorskip("can")
    from firmware_protocol.isotp_link import isotp_address, isotp_params, make_isotp_stack

    with pytest.raises(ValueError):
        isotp_params(no_such_parameter=1)
    assert isotp_address(2, "sensor").get_tx_arbitration_id() == 0x402
    assert isotp_address(2, "host").get_tx_arbitration_id() == 0x442
    block = next(v for v in load_vectors() if v.name == "accel_default").frame
    raw = encode_frame(block)
    channel = f"fp-{uuid.uuid4().hex}"
    buses = [can.Bus(interface="virtual", channel=channel, fd=True) for _ in range(2)]
    notifiers = [can.Notifier(bus, [], timeout=0.05) for bus in buses]
    sensor = make_isotp_stack(buses[0], notifiers[0], 2, "sensor")
    host = make_isotp_stack(buses[1], notifiers[1], 2, "host")
    try:
        sensor.start()
        host.start()
        sensor.send(raw)
        got = host.recv(block=True, timeout=10)
        sensor.send(encode_frame(SUM))  # small frames travel as one ISO-TP single frame
        got_sum = host.recv(block=True, timeout=10)
    finally:
        sensor.stop()
        host.stop()
        for n in notifiers:
            n.stop(timeout=1)
        for bus in buses:
            bus.shutdown()
    assert got is not None and bytes(got) == raw
    assert decode_frame(bytes(got)) == block
    assert got_sum is not None and decode_frame(bytes(got_sum)) == SUM
