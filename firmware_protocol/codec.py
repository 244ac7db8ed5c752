"""Frame <-> bytes (one frame, before COBS).  Pure functions; no I/O.

Layouts and the order of checks are in PROTOCOL.md; ``_codec_v1`` and ``_codec_v2`` hold
the two versions' layouts.  Decoding a block is zero-copy: the sample array of the
returned frame is a read-only numpy view on the decoded bytes.
"""

from __future__ import annotations

import struct
import zlib

from ._codec_v1 import DECODERS_V1, encode_v1
from ._codec_v2 import decode_v2, encode_v2
from .device import DeviceInfo, HostMessage
from .errors import (
    CrcError,
    MalformedFrame,
    OversizeFrame,
    TruncatedFrame,
    UnknownFrameType,
    UnknownVersion,
)
from .frames import Frame
from .spec import COMMON_HEADER, CRC_SIZE, MAX_FRAME_BYTES, MIN_FRAME_BYTES, FrameType

__all__ = ["encode_frame", "decode_frame", "frame_crc", "AnyFrame"]

_U32 = struct.Struct("<I")
_KNOWN_V1 = frozenset(int(t) for t in DECODERS_V1)
_KNOWN_V2 = frozenset(int(t) for t in FrameType)

#: everything ``decode_frame`` can return
AnyFrame = Frame | DeviceInfo | HostMessage


def frame_crc(data: bytes | bytearray | memoryview) -> int:
    """CRC-32 (zlib, IEEE 802.3 polynomial, reflected, init/xorout 0xFFFFFFFF) of ``data``."""
    return zlib.crc32(data)


def encode_frame(frame: AnyFrame) -> bytes:
    """The bytes of one frame (header, body, CRC-32) in ``frame.version``'s layout."""
    version = getattr(frame, "version", None)
    if version == 1:
        buf = encode_v1(frame)  # type: ignore[arg-type]
    elif version == 2:
        buf = encode_v2(frame)
    else:
        raise ValueError(f"not a frame: {type(frame).__name__}")
    _U32.pack_into(buf, len(buf) - CRC_SIZE, zlib.crc32(memoryview(buf)[:-CRC_SIZE]))
    return bytes(buf)


def decode_frame(data: bytes | bytearray | memoryview) -> AnyFrame:
    """Parse one frame of version 1 or 2 (COBS already removed).  Raises only ``DecodeError``.

    Checks, in this order: size limits, length field vs bytes received, CRC-32, version,
    frame type, then the type's own fields (PROTOCOL.md section 4).
    """
    data = bytes(data) if not isinstance(data, bytes) else data
    n = len(data)
    if n < MIN_FRAME_BYTES:
        raise TruncatedFrame(f"{n} bytes < minimum frame of {MIN_FRAME_BYTES}", size=n)
    if n > MAX_FRAME_BYTES:
        raise OversizeFrame(f"{n} bytes > MAX_FRAME_BYTES={MAX_FRAME_BYTES}", size=n)
    version, ftype, flags, length, seq, ts = COMMON_HEADER.unpack_from(data)
    if length > n:
        raise TruncatedFrame(f"length field says {length} bytes, received {n}", size=n)
    if length < n:
        raise OversizeFrame(f"length field says {length} bytes, received {n}", size=n)
    if zlib.crc32(memoryview(data)[:-CRC_SIZE]) != _U32.unpack_from(data, n - CRC_SIZE)[0]:
        raise CrcError("CRC-32 mismatch", size=n)
    if version not in (1, 2):
        raise UnknownVersion(f"protocol version {version}", version=version, size=n)
    if ftype not in (_KNOWN_V1 if version == 1 else _KNOWN_V2):
        raise UnknownFrameType(f"frame type {ftype} in version {version}", frame_type=ftype, size=n)
    try:
        if version == 1:
            return DECODERS_V1[FrameType(ftype)](data, flags, length, seq, ts)
        return decode_v2(FrameType(ftype), data, length)
    except ValueError as err:  # a field the frame's constructor rejects (NaN scale, zero rate, ...)
        raise MalformedFrame(str(err), size=n) from None  # no traceback kept: errors stay small
