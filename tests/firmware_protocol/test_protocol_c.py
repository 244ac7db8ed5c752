"""The C99 encoder (firmware_protocol/c/fp_protocol.h) against the shared vectors.

Compiles tests/firmware_protocol/fp_vector_check.c with the system C compiler (strict
warnings as errors, sanitizers where available) and checks that the bytes it produces equal
the committed vectors and the Python encoder's, and that the Python decoder reads them back.
"""

from __future__ import annotations

import os
import random
import shutil
import subprocess
from pathlib import Path

import pytest
from cobs import cobs

import firmware_protocol.canbus as canbus
import firmware_protocol.spec as spec
from firmware_protocol import ClassicCanAssembler, StreamDecoder, decode_frame, encode_frame
from firmware_protocol.testvectors import VECTOR_DIR, load_vectors

HERE = Path(__file__).parent
HEADER_DIR = VECTOR_DIR.parent / "c"
VECTORS = [v for v in load_vectors() if not v.name.startswith("v2_")]  # the C encoder speaks version 1 so far
WARNINGS = [
    "-std=c99",
    "-Wall",
    "-Wextra",
    "-Wpedantic",
    "-Wconversion",
    "-Wshadow",
    "-Wcast-qual",
    "-Wstrict-prototypes",
    "-Werror",
]


def _compiler() -> str | None:
    for cc in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


@pytest.fixture(scope="module")
def harness(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cc = _compiler()
    if cc is None:
        pytest.skip("no C compiler (cc/gcc/clang or $CC) on this machine: the C encoder is not checked")
    exe = tmp_path_factory.mktemp("fp_c") / "fp_vector_check"
    base = [cc, *WARNINGS, "-I", str(HEADER_DIR), str(HERE / "fp_vector_check.c"), "-o", str(exe)]
    # sanitizers catch out-of-bounds writes in the encoder; fall back where they are not installed
    for extra in (["-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"], ["-O2"]):
        proc = subprocess.run(base[:1] + extra + base[1:], capture_output=True, text=True, timeout=120)
        if proc.returncode == 0 and subprocess.run([str(exe), "--constants"], capture_output=True).returncode == 0:
            return exe
    pytest.fail(f"fp_vector_check.c does not compile cleanly:\n{proc.stderr}")


def _run(exe: Path, *args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(exe), *args], input=stdin, capture_output=True, text=True, timeout=60)


def test_c_constants_match_the_python_spec(harness: Path) -> None:
    got = dict(line.split() for line in _run(harness, "--constants").stdout.splitlines())
    want = {
        "FP_PROTOCOL_VERSION": 1,  # the C encoder writes version 1 until its version-2 commit
        "FP_COMMON_HEADER_SIZE": spec.COMMON_HEADER_SIZE,
        "FP_CRC_SIZE": spec.CRC_SIZE,
        "FP_ACCEL_FIXED_SIZE": spec.ACCEL_FIXED_SIZE,
        "FP_SUMMARY_FIXED_SIZE": spec.SUMMARY_FIXED_SIZE,
        "FP_SUMMARY_CHANNEL_SIZE": spec.SUMMARY_CHANNEL_SIZE,
        "FP_STATUS_SIZE": spec.STATUS_SIZE,
        "FP_MAX_FRAME_BYTES": spec.MAX_FRAME_BYTES,
        "FP_MAX_CHANNELS": spec.MAX_CHANNELS,
        "FP_MAX_KEYPHASOR_EDGES": spec.MAX_KEYPHASOR_EDGES,
        "FP_PHASE_STEPS": spec.PHASE_STEPS,
        "FP_CAN_MAX_NODE_ID": canbus.V1_MAX_NODE_ID,
        "FP_WIRE_MAX(FP_MAX_FRAME_BYTES)": spec.wire_size_max(spec.MAX_FRAME_BYTES, version=1),
    }
    want |= {f"FP_TYPE_{t.name}": t.value for t in spec.FrameType}
    want |= {f"FP_FLAG_{f.name}": f.value for f in spec.Flag}
    want |= {f"FP_HEALTH_{h.name}": h.value for h in spec.Health}
    want |= {f"FP_ERR_{e.name}": e.value for e in spec.StatusError}
    want |= {f"FP_CAN_{k.name}": k.value for k in canbus.CanIdV1}
    want = {k: v for k, v in want.items() if k in got}  # version-2 names: next commit
    assert {k: int(got[k]) for k in want} == want
    assert set(got) == set(want)  # nothing in the header that Python does not know


@pytest.mark.parametrize("vec", [v for v in VECTORS if v.frame is not None], ids=lambda v: v.name)
def test_c_encoder_matches_vector(harness: Path, vec) -> None:
    proc = _run(harness, str(VECTOR_DIR), vec.name)
    lines = proc.stdout.splitlines()
    checks = [line for line in lines if line.startswith("CHECK ")]
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert checks and all(line.endswith(" OK") for line in checks), checks
    out = {line.split(" ", 1)[0]: line.split(" ", 1)[1] for line in lines if line.startswith(("FRAME ", "WIRE "))}
    c_frame, c_wire = bytes.fromhex(out["FRAME"]), bytes.fromhex(out["WIRE"])
    assert c_frame == vec.frame_bytes == encode_frame(vec.frame)
    assert decode_frame(c_frame) == vec.frame  # the Python decoder reads the C bytes back exactly
    assert StreamDecoder().feed(c_wire) == [vec.frame]
    can_lines = [line.split() for line in lines if line.startswith("CAN ")]
    if vec.can is not None:
        asm = ClassicCanAssembler()
        got = [x for _, ident, dlc, data in can_lines for x in asm.feed(int(ident, 16), bytes.fromhex(data))]
        assert all(dlc == "8" for _, _, dlc, _ in can_lines)
        assert [(x.node_id, x.frame) for x in got] == [(vec.node_id, vec.frame)]
    else:
        assert not can_lines


def test_c_skips_negative_vectors(harness: Path) -> None:
    bad = next(v for v in VECTORS if v.frame is None)
    proc = _run(harness, str(VECTOR_DIR), bad.name)
    assert proc.returncode == 3 and proc.stdout.startswith("SKIP")


def test_c_cobs_is_byte_identical_to_the_cobs_package(harness: Path) -> None:
    rnd = random.Random(7)
    inputs = [
        b"",
        b"\x00",
        b"\x00\x00",
        b"\x01" * 253,
        b"\x01" * 254,
        b"\x01" * 255,
        b"\x01" * 254 + b"\x00",
        b"\x00" + b"\x01" * 254,
        b"\x01" * 508,
        b"\x01" * 509,
        bytes(300),
    ]
    inputs += [rnd.randbytes(rnd.randint(1, 1500)) for _ in range(20)]
    inputs += [bytes(rnd.choice((0, 1, 2)) for _ in range(rnd.randint(1, 600))) for _ in range(10)]
    proc = _run(harness, "--cobs", stdin="".join(x.hex() + "\n" for x in inputs))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 2 * len(inputs)
    for i, x in enumerate(inputs):
        want = cobs.encode(x).hex() + "00"
        assert lines[2 * i] == "ONESHOT " + want, (i, len(x))
        assert lines[2 * i + 1] == "STREAM " + want, (i, len(x))
