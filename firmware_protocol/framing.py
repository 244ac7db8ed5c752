"""Serial framing: COBS between 0x00 delimiters, and an incremental stream decoder.

Version 2 puts a delimiter before every frame as well as after it, so that line noise
before a frame ends at that delimiter instead of swallowing the frame (version-1 nodes send
only the trailing one; the decoder reads both).  Pure byte-in / items-out; the serial port
belongs to the caller (edge runtime).  The decoder keeps at most one partial segment of
``MAX_ENCODED_BYTES``; a longer run without delimiter is reported once as ``OversizeFrame``
and discarded up to the next delimiter, which is also where it resynchronises after any
other error.  One ``feed`` returns at most ``max_errors_per_feed`` error values; the rest
are only counted (``stats.errors_not_returned``), so a megabyte of junk costs no memory.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from types import ModuleType
from typing import Generic, TypeVar

import cobs.cobs as _cobs

from .codec import AnyFrame, decode_frame, encode_frame
from .errors import CobsError, DecodeError, ErrorKind, OversizeFrame
from .spec import MAX_FRAME_BYTES, cobs_max_encoded

__all__ = [
    "DELIMITER",
    "cobs_backend",
    "frame_to_wire",
    "encode_wire",
    "DecoderStats",
    "StreamDecoder",
]

DELIMITER = b"\x00"
T = TypeVar("T")


def cobs_backend(module: ModuleType = _cobs) -> str:
    """'c-extension' when the cobs package runs its compiled codec, else 'pure-python'."""
    return "c-extension" if getattr(module, "_using_extension", False) else "pure-python"


def frame_to_wire(frame_bytes: bytes, *, leading_delimiter: bool = True) -> bytes:
    """The bytes to write to the UART: 0x00, COBS(frame), 0x00 (version 2's serial rule).

    ``leading_delimiter=False`` gives what a version-1 node sends (no delimiter before).
    """
    if len(frame_bytes) > MAX_FRAME_BYTES:
        raise ValueError(f"frame of {len(frame_bytes)} bytes > MAX_FRAME_BYTES={MAX_FRAME_BYTES}")
    return (DELIMITER if leading_delimiter else b"") + _cobs.encode(frame_bytes) + DELIMITER


def encode_wire(frame: AnyFrame) -> bytes:
    """Serial bytes of ``frame`` with the serial rule of its version (leading delimiter from 2)."""
    return frame_to_wire(encode_frame(frame), leading_delimiter=getattr(frame, "version", 2) >= 2)


@dataclass
class DecoderStats:
    """Counters of a StreamDecoder since its creation (or ``reset(stats=True)``)."""

    bytes_in: int = 0
    frames: int = 0
    #: zero-length segments (back-to-back delimiters): legal idle/flush bytes, not errors
    empty_segments: int = 0
    #: bytes thrown away while skipping an oversize run
    discarded_bytes: int = 0
    #: errors counted in ``errors`` but not returned, beyond a feed's ``max_errors_per_feed``
    errors_not_returned: int = 0
    errors: dict[ErrorKind, int] = field(default_factory=lambda: dict.fromkeys(ErrorKind, 0))

    @property
    def total_errors(self) -> int:
        return sum(self.errors.values())

    def as_dict(self) -> dict[str, int]:
        d = {
            "bytes_in": self.bytes_in,
            "frames": self.frames,
            "empty_segments": self.empty_segments,
            "discarded_bytes": self.discarded_bytes,
            "errors_not_returned": self.errors_not_returned,
        }
        d.update({k.value: v for k, v in self.errors.items()})
        return d


class StreamDecoder(Generic[T]):
    """Feed it bytes as they arrive; get back good frames and typed errors, in stream order.

    ``feed`` never raises for any input and never buffers more than ``max_encoded_bytes``.
    ``parse`` turns one COBS-decoded frame into an item and must raise only ``DecodeError``
    for bad input (default: ``decode_frame``).  Returned errors carry no traceback; at most
    ``max_errors_per_feed`` of them per ``feed`` (good frames are always returned).
    ``cobs_module`` exists to measure the pure-Python fallback (``cobs.cobs._cobs_py``).
    """

    def __init__(
        self,
        parse: Callable[[bytes], T] = decode_frame,  # type: ignore[assignment]
        *,
        max_frame_bytes: int = MAX_FRAME_BYTES,
        max_errors_per_feed: int = 64,
        cobs_module: ModuleType = _cobs,
    ) -> None:
        if max_frame_bytes < 1:
            raise ValueError("max_frame_bytes must be >= 1")
        if max_errors_per_feed < 0:
            raise ValueError("max_errors_per_feed must be >= 0")
        self.max_errors_per_feed = max_errors_per_feed
        self._returned_errors = 0
        self._parse = parse
        self._cobs_decode = cobs_module.decode
        self._cobs_error: type[Exception] = cobs_module.DecodeError
        self.max_encoded_bytes = cobs_max_encoded(max_frame_bytes)
        self._buf = bytearray()
        self._skipping = False  # inside an oversize run: drop bytes until the next delimiter
        self.stats = DecoderStats()

    @property
    def buffered_bytes(self) -> int:
        """Bytes of the partial segment held between calls (<= max_encoded_bytes)."""
        return len(self._buf)

    def reset(self, *, stats: bool = False) -> None:
        """Forget the partial segment (e.g. after reopening the port)."""
        self._buf.clear()
        self._skipping = False
        if stats:
            self.stats = DecoderStats()

    def feed(self, data: bytes | bytearray | memoryview) -> list[T | DecodeError]:
        """Consume ``data``; return the frames and errors completed by it."""
        if not isinstance(data, bytes | bytearray):
            data = bytes(data)
        out: list[T | DecodeError] = []
        self._returned_errors = 0
        self.stats.bytes_in += len(data)
        start = 0
        while (end := data.find(0, start)) >= 0:
            self._end_segment(data, start, end, out)
            start = end + 1
        tail = len(data) - start
        if tail:
            if self._skipping:
                self.stats.discarded_bytes += tail
            elif len(self._buf) + tail > self.max_encoded_bytes:
                self._oversize(len(self._buf) + tail, out)
                self._skipping = True
            else:
                self._buf += data[start:] if start else data
        return out

    def _oversize(self, size: int, out: list[T | DecodeError]) -> None:
        self.stats.discarded_bytes += size
        self._buf.clear()
        self._error(OversizeFrame(f"more than {self.max_encoded_bytes} bytes without a delimiter", size=size), out)

    def _error(self, err: DecodeError, out: list[T | DecodeError]) -> None:
        self.stats.errors[err.kind] += 1
        if self._returned_errors >= self.max_errors_per_feed:
            self.stats.errors_not_returned += 1
            return
        self._returned_errors += 1
        out.append(err.detached())

    def _end_segment(self, data: bytes | bytearray, start: int, end: int, out: list[T | DecodeError]) -> None:
        """A delimiter at ``data[end]`` closes the segment buffered + ``data[start:end]``."""
        if self._skipping:
            self._skipping = False
            self.stats.discarded_bytes += end - start
            return
        size = len(self._buf) + end - start
        if size == 0:
            self.stats.empty_segments += 1
            return
        if size > self.max_encoded_bytes:
            self._oversize(size, out)
            return
        if self._buf:
            self._buf += data[start:end]
            segment = bytes(self._buf)
            self._buf.clear()
        else:
            segment = bytes(data[start:end])
        try:
            raw = self._cobs_decode(segment)
        except self._cobs_error as err:
            self._error(CobsError(f"bad COBS: {err}", size=size), out)
            return
        try:
            item = self._parse(raw)
        except DecodeError as err:
            self._error(err, out)
            return
        self.stats.frames += 1
        out.append(item)
