"""ISO-TP (ISO 15765-2) on CAN: addresses, parameters, and how many streaming nodes a bus carries.

On CAN FD every frame (a raw block too) is one ISO-TP message: the frame bytes exactly as
``encode_frame`` makes them, CRC-32 included, without COBS (ISO-TP delimits messages
itself).  Frames above 4095 bytes use ISO-TP's 32-bit FF_DL escape, which CAN FD allows.
Version-2 addresses: node -> host base + 0x20 + node, host -> node base + 0x40 + node
(base 0x680); version-1 nodes used 0x400 + node / 0x440 + node.

This module only configures ``can-isotp``; opening the bus and the receive loop belong to
the edge runtime.  ``make_isotp_stack`` is the one place both sides build their stack.
``isotp_bus_load`` computes the bus time of one frame (PROTOCOL.md 5.2).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import isotp

from ._can_v1 import CanIdV1
from .canbus import DEFAULT_BASE, isotp_ids
from .spec import MAX_FRAME_BYTES

__all__ = [
    "Role",
    "ISOTP_PARAMS",
    "isotp_address",
    "isotp_params",
    "make_isotp_stack",
    "canfd_frame_s",
    "isotp_frame_count",
    "isotp_bus_load",
]

Role = Literal["sensor", "host"]

#: can-isotp parameters of the protocol (both ends).  Why each value:
ISOTP_PARAMS: dict[str, Any] = {
    "can_fd": True,
    "tx_data_length": 64,  # CAN FD's largest payload: ~60 data bytes per consecutive frame
    "bitrate_switch": True,  # data phase at the fast bit rate
    "tx_padding": 0xCC,  # pad short final frames up to a valid FD DLC with a fixed byte
    "max_frame_size": MAX_FRAME_BYTES,  # receiver refuses (FC overflow) anything larger
    "blocksize": 0,  # one flow-control frame per message: the host never throttles mid-block
    "stmin": 0,  # no gap between consecutive frames; the sensor paces itself
    "rx_flowcontrol_timeout": 1000,  # ms, ISO 15765-2 N_Bs
    "rx_consecutive_frame_timeout": 1000,  # ms, N_Cr: a sensor that stops mid-block is dropped
}


def isotp_address(node_id: int, role: Role, *, base: int = DEFAULT_BASE, version: int = 2) -> isotp.Address:
    """Normal 11-bit addressing for ``node_id`` (version 2: 0..31; version 1: 0..15 on 0x400/0x440)."""
    if version == 1:
        if not 0 <= node_id <= 15:
            raise ValueError(f"node_id={node_id} outside 0..15 (version 1)")
        node_tx, host_tx = int(CanIdV1.ISOTP_SENSOR_TX) + node_id, int(CanIdV1.ISOTP_HOST_TX) + node_id
    else:
        node_tx, host_tx = isotp_ids(node_id, base)
    if role == "sensor":
        return isotp.Address(isotp.AddressingMode.Normal_11bits, txid=node_tx, rxid=host_tx)
    if role == "host":
        return isotp.Address(isotp.AddressingMode.Normal_11bits, txid=host_tx, rxid=node_tx)
    raise ValueError(f"role must be 'sensor' or 'host', got {role!r}")


def isotp_params(**overrides: Any) -> dict[str, Any]:
    """A copy of ISOTP_PARAMS with ``overrides`` applied (unknown keys: ValueError)."""
    unknown = set(overrides) - set(isotp.TransportLayer.Params.__slots__)
    if unknown:
        raise ValueError(f"unknown ISO-TP parameters: {sorted(unknown)}")
    return {**ISOTP_PARAMS, **overrides}


def make_isotp_stack(
    bus: Any, notifier: Any, node_id: int, role: Role, *, base: int = DEFAULT_BASE, version: int = 2, **overrides: Any
) -> isotp.NotifierBasedCanStack:
    """A (not yet started) can-isotp stack for ``node_id`` on a python-can ``bus``.

    Call ``start()`` before use and ``stop()`` before shutting the notifier/bus down.
    """
    address = isotp_address(node_id, role, base=base, version=version)
    return isotp.NotifierBasedCanStack(bus, notifier, address=address, params=isotp_params(**overrides))


def canfd_frame_s(data_bytes: int, arbitration_bps: float, data_bps: float, *, worst_case: bool = True) -> float:
    """Seconds one CAN FD frame (11-bit ID, bit-rate switch) holds the bus.

    Arbitration-rate bits: SOF, 11-bit ID, RRS, IDE, FDF, res, BRS (17) and CRC delimiter,
    ACK, ACK delimiter, EOF, IFS (13), plus up to 4 stuff bits.  Data-rate bits: ESI, DLC (5),
    the data, stuff count (4), CRC-17/21, fixed CRC stuff bits (one per 4), and, in the
    worst case, one dynamic stuff bit per 4 bits of ESI, DLC and data (ISO 11898-1:2015).
    """
    if data_bytes not in (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64):
        raise ValueError(f"{data_bytes} is not a CAN FD payload length")
    crc = 17 if data_bytes <= 16 else 21
    arb_bits = 17 + 13 + (4 if worst_case else 0)
    data_bits = 5 + 8 * data_bytes + 4 + crc + math.ceil((4 + crc) / 4)
    if worst_case:
        data_bits += (5 + 8 * data_bytes) // 4
    return arb_bits / arbitration_bps + data_bits / data_bps


def isotp_frame_count(message_bytes: int, data_length: int = 64) -> int:
    """CAN FD frames ISO-TP sends for one message (first + consecutive frames; single frame if it fits)."""
    single = data_length - 2 if data_length > 8 else data_length - 1
    if message_bytes <= single:
        return 1
    first = data_length - (6 if message_bytes > 4095 else 2)  # FF_DL escape above 4095 bytes
    return 1 + math.ceil((message_bytes - first) / (data_length - 1))


def isotp_bus_load(
    message_bytes: int,
    messages_per_s: float,
    arbitration_bps: float = 500_000.0,
    data_bps: float = 2_000_000.0,
    usable_fraction: float = 0.8,
) -> dict[str, float]:
    """Bus time of ``messages_per_s`` ISO-TP messages of one node, worst-case bit stuffing.

    Every frame is counted at the full 64 bytes (the last one is padded) plus one flow
    control (8 bytes) per message.  ``nodes`` = how many such nodes fit in
    ``usable_fraction`` of the bus (the rest is kept for summaries, status and retransmissions).
    """
    frames = isotp_frame_count(message_bytes)
    per_message = frames * canfd_frame_s(64, arbitration_bps, data_bps) + canfd_frame_s(8, arbitration_bps, data_bps)
    load = per_message * messages_per_s
    return {
        "can_frames_per_message": frames + 1,
        "frame_s": canfd_frame_s(64, arbitration_bps, data_bps),
        "message_s": per_message,
        "load_per_node": load,
        "nodes": math.floor(usable_fraction / load),
    }
