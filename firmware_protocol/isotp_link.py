"""ISO-TP (ISO 15765-2) on CAN FD: addresses and parameters for carrying whole frames.

On CAN FD every frame (a raw block too) is one ISO-TP message: the frame bytes exactly as
``encode_frame`` makes them, CRC-32 included, without COBS (ISO-TP delimits messages
itself).  Frames above 4095 bytes use ISO-TP's 32-bit FF_DL escape, which CAN FD allows.

This module only configures ``can-isotp``; opening the bus and the receive loop belong to
the edge runtime.  ``make_isotp_stack`` is the one place both sides build their stack.
"""

from __future__ import annotations

from typing import Any, Literal

import isotp

from .canbus import CanId, arbitration_id
from .spec import MAX_FRAME_BYTES

__all__ = ["Role", "ISOTP_PARAMS", "isotp_address", "isotp_params", "make_isotp_stack"]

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


def isotp_address(node_id: int, role: Role) -> isotp.Address:
    """Normal 11-bit addressing: data on 0x400 + node, flow control on 0x440 + node."""
    sensor_tx = arbitration_id(CanId.ISOTP_SENSOR_TX, node_id)
    host_tx = arbitration_id(CanId.ISOTP_HOST_TX, node_id)
    if role == "sensor":
        return isotp.Address(isotp.AddressingMode.Normal_11bits, txid=sensor_tx, rxid=host_tx)
    if role == "host":
        return isotp.Address(isotp.AddressingMode.Normal_11bits, txid=host_tx, rxid=sensor_tx)
    raise ValueError(f"role must be 'sensor' or 'host', got {role!r}")


def isotp_params(**overrides: Any) -> dict[str, Any]:
    """A copy of ISOTP_PARAMS with ``overrides`` applied (unknown keys: ValueError)."""
    unknown = set(overrides) - set(isotp.TransportLayer.Params.__slots__)
    if unknown:
        raise ValueError(f"unknown ISO-TP parameters: {sorted(unknown)}")
    return {**ISOTP_PARAMS, **overrides}


def make_isotp_stack(
    bus: Any, notifier: Any, node_id: int, role: Role, **overrides: Any
) -> isotp.NotifierBasedCanStack:
    """A (not yet started) can-isotp stack for ``node_id`` on a python-can ``bus``.

    Call ``start()`` before use and ``stop()`` before shutting the notifier/bus down.
    """
    return isotp.NotifierBasedCanStack(
        bus, notifier, address=isotp_address(node_id, role), params=isotp_params(**overrides)
    )
