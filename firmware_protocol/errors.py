"""Error types of the protocol.

``decode_frame`` raises these; ``StreamDecoder.feed`` returns them as small values (one per
bad segment, detached from their traceback) so that a receive loop never needs a
try/except.  Encoders raise ``ValueError`` for bad arguments, not these.
"""

from __future__ import annotations

import enum

__all__ = [
    "ErrorKind",
    "ProtocolError",
    "DecodeError",
    "CrcError",
    "TruncatedFrame",
    "OversizeFrame",
    "UnknownVersion",
    "UnknownFrameType",
    "CobsError",
    "MalformedFrame",
]


class ErrorKind(enum.Enum):
    """What a decoder counts, one counter per kind."""

    BAD_CRC = "bad_crc"
    TRUNCATED = "truncated"
    OVERSIZE = "oversize"
    UNKNOWN_VERSION = "unknown_version"
    UNKNOWN_TYPE = "unknown_type"
    BAD_COBS = "bad_cobs"
    MALFORMED = "malformed"


class ProtocolError(Exception):
    """Base of every error this package defines."""


class DecodeError(ProtocolError):
    """Received bytes that are not a valid frame.  ``kind`` says which counter it belongs to."""

    kind: ErrorKind = ErrorKind.MALFORMED

    def __init__(self, message: str, *, size: int | None = None) -> None:
        super().__init__(message)
        #: bytes of the offending segment/frame, where known
        self.size = size

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self)!r}, size={self.size})"

    def detached(self) -> DecodeError:
        """This error without traceback, cause or context, so that keeping it keeps no bytes alive.

        A raised exception's traceback pins every frame it passed through, with their local
        variables (the fed chunk, the segment): 200 kept CRC errors on 16 kB frames held 6.9 MB.
        """
        self.__traceback__ = None
        self.__cause__ = None
        self.__context__ = None
        self.__suppress_context__ = True
        return self


class CrcError(DecodeError):
    """The CRC-32 trailer does not match the bytes before it."""

    kind = ErrorKind.BAD_CRC


class TruncatedFrame(DecodeError):
    """Fewer bytes than the minimum frame, or than the frame's length field declares."""

    kind = ErrorKind.TRUNCATED


class OversizeFrame(DecodeError):
    """Longer than MAX_FRAME_BYTES (or than its length field declares); discarded."""

    kind = ErrorKind.OVERSIZE


class UnknownVersion(DecodeError):
    """CRC is good but byte 0 names a protocol version this receiver does not speak."""

    kind = ErrorKind.UNKNOWN_VERSION

    def __init__(self, message: str, *, version: int, size: int | None = None) -> None:
        super().__init__(message, size=size)
        self.version = version


class UnknownFrameType(DecodeError):
    """CRC and version are good but byte 1 names a frame type this receiver does not know."""

    kind = ErrorKind.UNKNOWN_TYPE

    def __init__(self, message: str, *, frame_type: int, size: int | None = None) -> None:
        super().__init__(message, size=size)
        self.frame_type = frame_type


class CobsError(DecodeError):
    """The bytes between two delimiters are not valid COBS."""

    kind = ErrorKind.BAD_COBS


class MalformedFrame(DecodeError):
    """CRC is good but a field is out of range or inconsistent with the frame's length."""

    kind = ErrorKind.MALFORMED
