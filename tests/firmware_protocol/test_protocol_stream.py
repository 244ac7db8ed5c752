"""StreamDecoder: resynchronisation, bounded buffer, counters, COBS backends."""

from __future__ import annotations

import platform
import sys

import numpy as np
import pytest
from cobs.cobs import _cobs_py

from firmware_protocol import (
    AccelBlock,
    CobsError,
    CrcError,
    DecodeError,
    ErrorKind,
    Health,
    OversizeFrame,
    Status,
    StreamDecoder,
    TruncatedFrame,
    cobs_backend,
    encode_frame,
    encode_wire,
    frame_to_wire,
)

ST = Status(3, 4, Health.DEGRADED, 1, 2, (1, 0, 0), boot_id=9)
BLOCK = AccelBlock(1, 2, 5120.0, [0.01], np.arange(-300, 300, dtype=np.int16).reshape(-1, 1), boot_id=9)
ST_V1 = Status(3, 4, Health.DEGRADED, 1, 2, (1, 0, 0), version=1)
BLOCK_V1 = AccelBlock(1, 2, 5120.0, [0.01], np.arange(-300, 300, dtype=np.int16).reshape(-1, 1), version=1)


def test_frames_split_across_reads() -> None:
    wire = encode_wire(BLOCK) + encode_wire(ST)
    dec = StreamDecoder()
    out = []
    for i in range(0, len(wire), 7):
        out += dec.feed(wire[i : i + 7])
    assert out == [BLOCK, ST]
    assert dec.stats.frames == 2 and dec.stats.total_errors == 0 and dec.buffered_bytes == 0


def test_resynchronises_at_the_next_delimiter() -> None:
    w = encode_wire(BLOCK_V1)  # version 1: a delimiter after each frame only
    # a frame cut short by a sensor reset: the sender starts its next frame with a delimiter
    stream = w[:100] + b"\x00" + w + b"\x13\x37\x00" + encode_wire(ST_V1)
    out = StreamDecoder().feed(stream)
    assert [type(x) for x in out][1:] == [AccelBlock, CobsError, Status]
    assert isinstance(out[0], CobsError | TruncatedFrame)  # cut COBS data usually fails COBS itself
    # without that delimiter the cut frame swallows the next one, and only that one
    out = StreamDecoder().feed(w[:100] + w + encode_wire(ST_V1))
    assert [type(x) for x in out][-1] is Status and len(out) == 2


def test_a_version_2_frame_right_after_line_noise_is_not_lost() -> None:
    """Version 2 sends a delimiter before every frame: noise without a delimiter costs no frame."""
    w = encode_wire(BLOCK)
    assert w[:1] == w[-1:] == b"\x00"
    noise = bytes(range(1, 200))  # no 0x00 in it, like most line noise
    for lead in (noise, noise[:3], w[:100]):  # junk, a short burst, a frame cut short by a reset
        out = StreamDecoder().feed(lead + w + noise[:7] + encode_wire(ST))
        good = [x for x in out if not isinstance(x, DecodeError)]
        assert good == [BLOCK, ST], [type(x).__name__ for x in out]


def test_oversize_run_is_reported_once_and_discarded() -> None:
    dec = StreamDecoder(max_frame_bytes=64)
    junk = bytes(range(1, 201))
    out = dec.feed(junk[:100]) + dec.feed(junk[100:])  # exceeds the bound across reads
    assert [type(x) for x in out] == [OversizeFrame]
    assert dec.buffered_bytes == 0
    out = dec.feed(junk + b"\x00" + encode_wire(ST))
    assert out == [ST]  # still skipping until that delimiter, then back in sync
    out = dec.feed(junk + b"\x00" + encode_wire(ST))  # a whole run within one read
    assert [type(x) for x in out] == [OversizeFrame, Status]
    assert dec.stats.errors[ErrorKind.OVERSIZE] == 2 and dec.stats.discarded_bytes == 600


def test_empty_segments_are_idle_not_errors() -> None:
    dec = StreamDecoder()
    assert dec.feed(b"\x00\x00\x00" + encode_wire(ST) + b"\x00") == [ST]
    assert dec.stats.empty_segments == 5 and dec.stats.total_errors == 0  # 3 idle, the leading one, 1 idle
    d = dec.stats.as_dict()
    assert d["frames"] == 1 and d["bad_crc"] == 0 and d["bytes_in"] == 3 + 1 + 48 + 1 + 1 + 1


def test_errors_are_small_values_and_bounded_per_feed() -> None:
    """Kept errors pin no bytes (no traceback); one feed returns at most max_errors_per_feed of them."""
    import gc
    import sys

    big = bytearray(encode_frame(AccelBlock(1, 2, 5120.0, [0.01] * 2, np.ones((4000, 2), np.int16), boot_id=1)))
    big[100] ^= 1  # CRC error on a 16 kB frame
    wire = frame_to_wire(bytes(big))
    dec = StreamDecoder()
    kept = [x for _ in range(20) for x in dec.feed(wire)]
    assert all(isinstance(x, CrcError) for x in kept) and len(kept) == 20
    for err in kept:
        assert err.__traceback__ is None and err.__context__ is None and err.__cause__ is None
        assert sys.getsizeof(err) + sys.getsizeof(str(err)) < 1000
        assert not any(isinstance(r, bytes | bytearray) for r in gc.get_referents(err))
    junk = b"\x01\x00" * 100_000  # 100,000 one-byte segments: each is a truncated frame
    dec = StreamDecoder(max_errors_per_feed=10)
    out = dec.feed(junk + encode_wire(ST))
    assert len(out) == 11 and out[-1] == ST  # good frames always come back
    assert dec.stats.errors[ErrorKind.TRUNCATED] == 100_000 and dec.stats.errors_not_returned == 99_990
    with pytest.raises(ValueError):
        StreamDecoder(max_errors_per_feed=-1)


def test_pure_python_cobs_gives_the_same_results() -> None:
    stream = encode_wire(BLOCK) + b"\x05\x01\x00" + encode_wire(ST)
    fast = StreamDecoder().feed(stream)
    slow = StreamDecoder(cobs_module=_cobs_py).feed(stream)
    assert [type(x) for x in fast] == [type(x) for x in slow]
    assert fast[0] == slow[0] and fast[2] == slow[2]
    assert cobs_backend(_cobs_py) == "pure-python"


@pytest.mark.skipif(
    not (sys.platform == "linux" and platform.machine() in ("x86_64", "aarch64")),
    reason="cobs ships C-extension wheels for Linux x86_64/aarch64; elsewhere the fallback may run",
)
def test_cobs_c_extension_is_in_use() -> None:
    # docs/protocol.md's figures assume it; the pure-Python fallback decodes ~15x slower
    assert cobs_backend() == "c-extension"


def test_custom_parse_and_reset() -> None:
    dec = StreamDecoder(parse=lambda raw: raw)
    assert dec.feed(encode_wire(ST)) == [encode_frame(ST)]
    dec.feed(b"\x01\x02")
    assert dec.buffered_bytes == 2
    dec.reset(stats=True)
    assert dec.buffered_bytes == 0 and dec.stats.bytes_in == 0
