"""Sensor frame format (protocol version 1): accelerometer blocks, 1X summaries, status.

The specification is ``PROTOCOL.md`` beside this file; ``c/fp_protocol.h`` is the C99
encoder for sensor firmware; ``vectors/`` holds the test vectors both sides reproduce.
This package imports only numpy and cobs; ``firmware_protocol.isotp_link`` (can-isotp)
and ``firmware_protocol.fuzz`` are imported on demand.
"""

from .canbus import (
    MAX_NODE_ID,
    CanId,
    CanMessage,
    ClassicCanAssembler,
    NodeFrame,
    arbitration_id,
    frame_to_can,
    split_arbitration_id,
    status_to_can,
    summary_to_can,
)
from .codec import decode_frame, encode_frame, frame_crc
from .errors import (
    CobsError,
    CrcError,
    DecodeError,
    ErrorKind,
    MalformedFrame,
    OversizeFrame,
    ProtocolError,
    TruncatedFrame,
    UnknownFrameType,
    UnknownVersion,
)
from .frames import AccelBlock, Frame, Status, Summary1X
from .framing import DELIMITER, DecoderStats, StreamDecoder, cobs_backend, encode_wire, frame_to_wire
from .spec import (
    MAX_CHANNELS,
    MAX_ENCODED_BYTES,
    MAX_FRAME_BYTES,
    MAX_KEYPHASOR_EDGES,
    PROTOCOL_VERSION,
    Flag,
    FrameType,
    Health,
    StatusError,
    accel_block_size,
    required_baud,
    summary_size,
)

__all__ = [
    "PROTOCOL_VERSION",
    "FrameType",
    "Flag",
    "Health",
    "StatusError",
    "MAX_FRAME_BYTES",
    "MAX_ENCODED_BYTES",
    "MAX_CHANNELS",
    "MAX_KEYPHASOR_EDGES",
    "accel_block_size",
    "summary_size",
    "required_baud",
    "AccelBlock",
    "Summary1X",
    "Status",
    "Frame",
    "encode_frame",
    "decode_frame",
    "frame_crc",
    "DELIMITER",
    "frame_to_wire",
    "encode_wire",
    "StreamDecoder",
    "DecoderStats",
    "cobs_backend",
    "ProtocolError",
    "DecodeError",
    "ErrorKind",
    "CrcError",
    "TruncatedFrame",
    "OversizeFrame",
    "UnknownVersion",
    "UnknownFrameType",
    "CobsError",
    "MalformedFrame",
    "MAX_NODE_ID",
    "CanId",
    "CanMessage",
    "NodeFrame",
    "arbitration_id",
    "split_arbitration_id",
    "summary_to_can",
    "status_to_can",
    "frame_to_can",
    "ClassicCanAssembler",
]
