"""The committed test vectors: the Python side reproduces every byte, and they are current."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from firmware_protocol import (
    ClassicCanAssembler,
    DecodeError,
    ErrorKind,
    StreamDecoder,
    UnknownFrameType,
    UnknownVersion,
    decode_frame,
    encode_frame,
    frame_to_can,
    frame_to_wire,
)
from firmware_protocol.testvectors import VECTOR_DIR, load_vectors, write_vectors

VECTORS = load_vectors()
#: sha256 over the version-1 .frame/.wire/.can files as released (git show 078bb6b:firmware_protocol/vectors/...)
V1_DIGEST = "343aabb536324b3cba4f63713be927fa825cb8ccc46c9c6415defdad41c2317a"
GOOD = [v for v in VECTORS if v.frame is not None]
BAD = [v for v in VECTORS if v.frame is None]


def test_vector_set_is_complete() -> None:
    kinds = {(type(v.frame).__name__, v.frame.version) for v in GOOD}
    assert kinds == {(k, 1) for k in ("AccelBlock", "Summary1X", "Status")} | {
        (k, 2)
        for k in (
            "AccelBlock", "Summary1X", "Status", "DeviceInfo", "RequestDeviceInfo", "SetConfig", "TimeSync", "Poll",
        )  # fmt: skip
    }
    assert {v.expect_error for v in BAD} >= {
        ErrorKind.BAD_CRC,
        ErrorKind.TRUNCATED,
        ErrorKind.UNKNOWN_VERSION,
        ErrorKind.UNKNOWN_TYPE,
        ErrorKind.MALFORMED,
        ErrorKind.OVERSIZE,
    }
    default = next(v for v in GOOD if v.name == "accel_default")
    assert default.frame.channels == 2 and default.frame.samples_per_channel == 4096
    assert default.frame.sample_rate_hz >= 5000


@pytest.mark.parametrize("vec", GOOD, ids=lambda v: v.name)
def test_python_reproduces_vector(vec) -> None:
    assert encode_frame(vec.frame) == vec.frame_bytes
    assert decode_frame(vec.frame_bytes) == vec.frame
    assert frame_to_wire(vec.frame_bytes, leading_delimiter=vec.frame.version >= 2) == vec.wire_bytes
    assert StreamDecoder().feed(vec.wire_bytes) == [vec.frame]
    if vec.can is not None:
        assert frame_to_can(vec.frame, vec.node_id) == vec.can
        asm = ClassicCanAssembler()
        out = [x for m in vec.can for x in asm.feed(m.arbitration_id, m.data)]
        assert [(x.node_id, x.frame) for x in out] == [(vec.node_id, vec.frame)]


@pytest.mark.parametrize("vec", BAD, ids=lambda v: v.name)
def test_negative_vector_is_rejected_with_its_kind(vec) -> None:
    with pytest.raises(DecodeError) as info:
        decode_frame(vec.frame_bytes)
    assert info.value.kind is vec.expect_error
    dec = StreamDecoder()
    out = dec.feed(frame_to_wire(vec.frame_bytes) + GOOD[0].wire_bytes)
    assert [type(x) for x in out] == [type(info.value), type(GOOD[0].frame)]  # counted, skipped, next is fine
    assert dec.stats.errors[vec.expect_error] == 1


def test_unknown_version_and_type_carry_the_value() -> None:
    by = {v.name: v for v in BAD}
    with pytest.raises(UnknownVersion) as v:
        decode_frame(by["v2_unknown_version"].frame_bytes)
    assert v.value.version == 9
    for name in ("unknown_type", "v2_unknown_type"):
        with pytest.raises(UnknownFrameType) as t:
            decode_frame(by[name].frame_bytes)
        assert t.value.frame_type == 0x7F


def test_version_1_vectors_are_frozen() -> None:
    """What deployed version-1 nodes send: bytes fixed when version 1 was released."""
    digest = hashlib.sha256()
    for p in sorted(VECTOR_DIR.iterdir()):
        if not p.name.startswith("v2_") and p.suffix in (".frame", ".wire", ".can"):
            digest.update(p.name.encode() + p.read_bytes())
    assert digest.hexdigest() == V1_DIGEST


def test_committed_vectors_match_the_generator(tmp_path: Path) -> None:
    written = write_vectors(tmp_path)
    committed = sorted(p.name for p in VECTOR_DIR.iterdir())
    assert sorted(p.name for p in written) == committed
    for p in written:
        assert p.read_bytes() == (VECTOR_DIR / p.name).read_bytes(), p.name
