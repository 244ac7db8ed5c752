"""CAN: identifiers, classic-CAN assembly (both versions, python-can messages, double reception),
the DBC file through cantools, ISO-TP over python-can's virtual bus and its bus-load arithmetic."""

from __future__ import annotations

import math
import uuid

import numpy as np
import pytest

from firmware_protocol import (
    DEFAULT_BASE,
    AccelBlock,
    ClassicCanAssembler,
    ErrorKind,
    Health,
    MalformedFrame,
    NodeFrame,
    Status,
    Summary1X,
    TruncatedFrame,
    decode_frame,
    encode_frame,
    frame_to_can,
    isotp_ids,
    train_id,
)
from firmware_protocol.dbc import DBC_PATH, dbc_text
from firmware_protocol.testvectors import load_vectors

SUM = Summary1X(
    300, 123, [1.0, 2.0], [0.5, 1.0], 100.0, boot_id=77, node=2, window_s=0.8, revolutions=12,
    quantity=[1, 3], group_delay_s=[1e-3, 0.0], clipped=[False, True], quality_pct=[90, 80],
)  # fmt: skip
ST = Status(7, 99, Health.FAULT, 3, 4, (1, 2, 3), boot_id=77, node=2, channel_faults=2)
SUM_V1 = Summary1X(300, 123, [1.0, 2.0], [0.5, 1.0], 100.0, version=1)
ST_V1 = Status(7, 99, Health.FAULT, 3, 4, (1, 2, 3), version=1)
CANOPEN_PREDEFINED = [(0x000, 0x000), (0x080, 0x0FF), (0x100, 0x100), (0x180, 0x57F), (0x580, 0x67F), (0x700, 0x77F)]
CIA301_RESTRICTED = [(0x001, 0x07F), (0x101, 0x180), (0x581, 0x5FF), (0x601, 0x67F), (0x6E0, 0x6FF), (0x701, 0x7FF)]


def _feed_all(asm: ClassicCanAssembler, msgs) -> list:
    return [x for m in msgs for x in asm.feed(m.arbitration_id, m.data)]


def test_version_2_ids_avoid_canopen_and_serve_32_nodes() -> None:
    used = set()
    for node in range(32):
        used |= {train_id(node), *isotp_ids(node)}
    assert len(used) == 96 and min(used) == 0x680 and max(used) == 0x6DF
    for lo, hi in CANOPEN_PREDEFINED + CIA301_RESTRICTED:
        assert not any(lo <= i <= hi for i in used), (hex(lo), hex(hi))
    with pytest.raises(ValueError):
        train_id(32)
    with pytest.raises(ValueError):
        ClassicCanAssembler(base=0x681)  # not a multiple of 0x20
    with pytest.raises(ValueError):
        ClassicCanAssembler(base=0x7C0)  # its ISO-TP IDs would not fit 11 bits
    assert train_id(3, base=0x300) == 0x303


def test_classic_can_limits() -> None:
    block = AccelBlock(0, 0, 5120.0, [1.0], np.zeros((4, 1), np.int16))
    with pytest.raises(ValueError):
        frame_to_can(block, 1)  # blocks need CAN FD + ISO-TP
    with pytest.raises(ValueError):
        frame_to_can(Status(0, 0, Health.OK, flags=0x100, version=1), 1)  # v1 carried 8 flag bits
    with pytest.raises(ValueError):
        frame_to_can(SUM, 3)  # the frame says node 2
    with pytest.raises(ValueError):
        frame_to_can(SUM_V1)  # a version-1 frame has no node address
    assert len(frame_to_can(SUM)) == 9 and len(frame_to_can(ST)) == 5
    assert len(frame_to_can(SUM_V1, 1)) == 4 and len(frame_to_can(ST_V1, 1)) == 3
    st = Status(0, 0, Health.OK, flags=0xFF80, node=1)  # version 2 carries all 16 flag bits
    assert _feed_all(ClassicCanAssembler(), frame_to_can(st))[0].frame == st


@pytest.mark.parametrize(("summary", "status", "node"), [(SUM, ST, 2), (SUM_V1, ST_V1, 2)], ids=["v2", "v1"])
def test_assembler_reports_broken_trains_and_keeps_going(summary, status, node) -> None:
    asm = ClassicCanAssembler()
    s, t = frame_to_can(summary, node), frame_to_can(status, node)
    kw = dict(node=node) if status.version == 2 else dict(version=1)
    other_head = frame_to_can(Status(8, 99, Health.OK, **kw), node)[0]
    out = []
    out += asm.feed(s[1].arbitration_id, s[1].data)  # a message without its HEAD
    out += asm.feed(other_head.arbitration_id, other_head.data)
    out += asm.feed(t[0].arbitration_id, t[0].data)  # a different HEAD cuts the first train short
    out += _feed_all(asm, s)  # another kind interleaves freely
    out += _feed_all(asm, t[1:])
    out += asm.feed(0x7DF, b"\x02\x01\x0c")  # foreign traffic is ignored
    out += asm.feed(s[0].arbitration_id, s[0].data[:7])  # wrong DLC
    assert [type(x) for x in out] == [TruncatedFrame, TruncatedFrame, NodeFrame, NodeFrame, MalformedFrame]
    assert out[2].frame == summary and out[3].frame == status and out[2].node_id == node
    assert asm.frames == 2 and asm.ignored == 1
    assert asm.errors[ErrorKind.TRUNCATED] == 2 and asm.errors[ErrorKind.MALFORMED] == 1


@pytest.mark.parametrize("frame", [SUM, ST, SUM_V1, ST_V1], ids=["v2-summary", "v2-status", "v1-summary", "v1-status"])
def test_a_doubly_received_message_does_not_drop_the_train(frame) -> None:
    msgs = frame_to_can(frame, 2)
    for k in range(len(msgs)):  # each message of the train received twice, the last one after completion
        asm = ClassicCanAssembler()
        doubled = msgs[: k + 1] + msgs[k:]
        out = _feed_all(asm, doubled)
        assert [(x.node_id, x.frame) for x in out] == [(2, frame)], k
        assert asm.duplicates == 1 and sum(asm.errors.values()) == 0
    asm = ClassicCanAssembler()
    bad = [msgs[0], msgs[1], type(msgs[1])(msgs[1].arbitration_id, msgs[1].data[:-1] + b"\x7f")]
    out = _feed_all(asm, bad + msgs)  # a *different* message for a part already held: the train is dropped
    assert isinstance(out[0], MalformedFrame) and out[-1].frame == frame


def test_assembler_takes_python_can_messages_and_refuses_what_is_not_a_train() -> None:
    can = pytest.importorskip("can")
    asm = ClassicCanAssembler()
    arb = train_id(2)
    refused = [
        can.Message(arbitration_id=arb, data=bytes(8), is_extended_id=True),  # 29-bit, same number
        can.Message(arbitration_id=0x18FEF100, data=bytes(8), is_extended_id=True),  # J1939 traffic
        can.Message(arbitration_id=arb, is_remote_frame=True, dlc=8, is_extended_id=False),
        can.Message(arbitration_id=arb, is_error_frame=True, is_extended_id=False),
        can.Message(arbitration_id=arb, data=bytes(8), is_fd=True, is_extended_id=False),
    ]
    for m in refused:
        assert asm.feed(m) == []
    assert asm.refused == {"extended_id": 2, "remote": 1, "error_frame": 1, "can_fd": 1}
    msgs = [can.Message(arbitration_id=m.arbitration_id, data=m.data, is_extended_id=False) for m in frame_to_can(SUM)]
    out = [x for m in msgs for x in asm.feed(m)]
    assert [(x.node_id, x.frame) for x in out] == [(2, SUM)] and sum(asm.errors.values()) == 0


def test_assembler_keeps_nodes_apart_and_legacy_can_be_turned_off() -> None:
    asm = ClassicCanAssembler()
    a = frame_to_can(Summary1X(1, 2, [1.0], window_s=1.0, node=3))
    b = frame_to_can(Summary1X(1, 2, [1.0], window_s=1.0, node=31))
    c = frame_to_can(SUM_V1, 4)
    out = [x for trio in zip(a, b, c, strict=False) for m in trio for x in asm.feed(m.arbitration_id, m.data)]
    out += _feed_all(asm, c[len(a) :] + a[len(c) :] + b[len(c) :])
    assert sorted(x.node_id for x in out) == [3, 4, 31] and all(isinstance(x, NodeFrame) for x in out)
    off = ClassicCanAssembler(legacy_v1=False)
    assert _feed_all(off, c) == [] and off.ignored == len(c)  # CANopen's IDs are left alone


def test_dbc_loads_in_cantools_and_decodes_every_vector() -> None:
    cantools = pytest.importorskip("cantools")
    assert DBC_PATH.read_text() == dbc_text()  # the committed file is the generator's
    db = cantools.database.load_file(str(DBC_PATH))
    assert len(db.messages) == 32 and {m.frame_id for m in db.messages} == {DEFAULT_BASE + n for n in range(32)}
    checked = 0
    for vec in load_vectors():
        if vec.can is None or vec.frame.version != 2:
            continue
        f = vec.frame
        sig: dict = {}
        for m in vec.can:
            sig.update(db.decode_message(m.arbitration_id, m.data, decode_choices=False))
        if isinstance(f, Summary1X):
            assert (sig["S_seq"], sig["S_timestamp_us"], sig["S_boot_id"]) == (f.seq, f.timestamp_us, f.boot_id)
            assert sig["S_channels"] == f.channels and sig["S_revolutions"] == f.revolutions
            assert sig["S_window_s"] == pytest.approx(f.window_s, rel=1e-7)
            for c in range(f.channels):
                assert sig[f"S_amplitude_{c}"] == pytest.approx(float(f.amplitude[c]), rel=1e-7, abs=1e-30)
                assert sig[f"S_group_delay_s_{c}"] == pytest.approx(float(f.group_delay_s[c]), rel=1e-7, abs=1e-30)
                phase = 0.0 if f.phase_rad is None else f.phase_rad[c]
                assert sig[f"S_phase_{c}"] == pytest.approx(phase, abs=1e-9)
                assert sig[f"S_quantity_{c}"] == f.quantity[c] and sig[f"S_clipped_{c}"] == f.clipped[c]
                assert sig[f"S_sensor_fault_{c}"] == f.sensor_fault[c]
                assert sig[f"S_quality_pct_{c}"] == f.quality_pct[c]
        else:
            assert (sig["T_seq"], sig["T_timestamp_us"], sig["T_boot_id"]) == (f.seq, f.timestamp_us, f.boot_id)
            assert (sig["T_health"], sig["T_error_bits"], sig["T_flags"]) == (f.health, f.error_bits, f.flags)
            assert sig["T_dropped_samples"] == f.dropped_samples and sig["T_channel_faults"] == f.channel_faults
            assert (sig["T_fw_major"], sig["T_fw_minor"], sig["T_fw_patch"]) == f.firmware_version
        checked += 1
    assert checked == 5


def test_isotp_bus_load_arithmetic() -> None:
    from firmware_protocol.isotp_link import canfd_frame_s, isotp_bus_load, isotp_frame_count

    assert isotp_frame_count(62) == 1 and isotp_frame_count(63) == 2
    assert isotp_frame_count(4095) == 1 + math.ceil((4095 - 62) / 63)
    assert isotp_frame_count(18500) == 1 + 293  # first frame (58 bytes, length escape) + consecutive frames
    # 64 data bytes at 500 kbit/s / 2 Mbit/s, worst-case stuffing: 34 nominal bits and 678 data bits
    assert canfd_frame_s(64, 500e3, 2e6) == pytest.approx(34 / 500e3 + 678 / 2e6)
    assert canfd_frame_s(64, 500e3, 2e6, worst_case=False) < canfd_frame_s(64, 500e3, 2e6)
    with pytest.raises(ValueError):
        canfd_frame_s(9, 500e3, 2e6)
    r = isotp_bus_load(18500, 1.25)
    assert r["can_frames_per_message"] == 295 and r["load_per_node"] == pytest.approx(0.1497, abs=1e-4)
    assert r["nodes"] == 5 and isotp_bus_load(18500, 1.25, data_bps=5e6)["nodes"] == 10


def test_isotp_carries_a_default_block_over_can_fd() -> None:
    can = pytest.importorskip("can")
    from firmware_protocol.isotp_link import isotp_address, isotp_params, make_isotp_stack

    with pytest.raises(ValueError):
        isotp_params(no_such_parameter=1)
    assert isotp_address(2, "sensor").get_tx_arbitration_id() == 0x6A2
    assert isotp_address(2, "host").get_tx_arbitration_id() == 0x6C2
    assert isotp_address(2, "sensor", version=1).get_tx_arbitration_id() == 0x402
    block = next(v for v in load_vectors() if v.name == "v2_accel_default").frame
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


def test_isotp_on_classic_can_carries_device_info_and_host_messages() -> None:
    """PROTOCOL.md 5.2: on classic CAN the same ISO-TP addresses carry device info and host messages."""
    can = pytest.importorskip("can")
    from firmware_protocol import ChannelInfo, DeviceInfo, Quantity, SensorType, SetConfig
    from firmware_protocol.isotp_link import make_isotp_stack

    info = DeviceInfo(
        0, 1, "RIG-A-0007", (2, 0, 1), (ChannelInfo(SensorType.PROXIMITY_PROBE, Quantity.DISPLACEMENT, 7874.0),),
        5120.0, 4096, node=4,
    )  # fmt: skip
    cfg = SetConfig(1, 2, 10240.0, 8192, node=4)
    classic = dict(can_fd=False, tx_data_length=8, bitrate_switch=False)
    channel = f"fp-{uuid.uuid4().hex}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
    notifiers = [can.Notifier(bus, [], timeout=0.05) for bus in buses]
    node = make_isotp_stack(buses[0], notifiers[0], 4, "sensor", **classic)
    host = make_isotp_stack(buses[1], notifiers[1], 4, "host", **classic)
    seen: list = []
    notifiers[1].add_listener(seen.append)
    try:
        node.start()
        host.start()
        host.send(encode_frame(cfg))
        got_cfg = node.recv(block=True, timeout=10)
        node.send(encode_frame(info))
        got_info = host.recv(block=True, timeout=10)
    finally:
        node.stop()
        host.stop()
        for n in notifiers:
            n.stop(timeout=1)
        for bus in buses:
            bus.shutdown()
    assert got_cfg is not None and decode_frame(bytes(got_cfg)) == cfg
    assert got_info is not None and decode_frame(bytes(got_info)) == info
    assert {m.arbitration_id for m in seen} <= {0x6A4, 0x6C4} and all(len(m.data) <= 8 for m in seen)
