"""The C99 encoder (firmware_protocol/c/fp_protocol.h) against the shared vectors.

Compiles tests/firmware_protocol/fp_vector_check.c with the system C compiler, strict
warnings as errors, at -O1 with AddressSanitizer/UBSan and at -O0, -O2 and -Os (gcc's
-Wmaybe-uninitialized shows only when optimising, and sanitizers hide it), and checks that
the bytes it produces equal the committed vectors of both versions and the Python
encoder's, and that the Python decoder reads them back.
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
import firmware_protocol.timesync as timesync
from firmware_protocol import (
    POLL_MIN_WIRE_BYTES,
    ClassicCanAssembler,
    Poll,
    RequestDeviceInfo,
    SetConfig,
    Status,
    StreamDecoder,
    Summary1X,
    TimeSync,
    decode_frame,
    encode_frame,
)
from firmware_protocol.polling import PollTurn
from firmware_protocol.spec import accel_block_size, wire_size_max
from firmware_protocol.testvectors import VECTOR_DIR, load_vectors

HERE = Path(__file__).parent
HEADER_DIR = VECTOR_DIR.parent / "c"
VECTORS = load_vectors()
#: the default block with its most keyphasor edges on the serial line, worst case (PROTOCOL.md 5.1)
DEFAULT_BLOCK_WIRE = wire_size_max(accel_block_size(spec.DEFAULT_CHANNELS, spec.DEFAULT_SAMPLES_PER_CHANNEL, 510))
assert DEFAULT_BLOCK_WIRE == 18575  # the figure fp_vector_check.c books
HOST_TYPES = (RequestDeviceInfo, SetConfig, TimeSync, Poll)
BUILDS = {
    "asan-O1": ["-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"],
    "O0": ["-O0"],
    "O2": ["-O2"],
    "Os": ["-Os"],
}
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


@pytest.fixture(scope="module", params=list(BUILDS))
def harness(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    cc = _compiler()
    if cc is None:
        pytest.skip("no C compiler (cc/gcc/clang or $CC) on this machine: the C encoder is not checked")
    exe = tmp_path_factory.mktemp("fp_c") / f"fp_vector_check_{request.param}"
    src = HERE / "fp_vector_check.c"
    cmd = [cc, *BUILDS[request.param], *WARNINGS, "-I", str(HEADER_DIR), str(src), "-o", str(exe)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    if proc.returncode != 0 and request.param.startswith("asan") and "sanitize" in proc.stderr:
        pytest.skip(f"sanitizer runtime not installed: {proc.stderr.strip().splitlines()[-1]}")
    assert proc.returncode == 0, f"fp_vector_check.c does not compile cleanly at {request.param}:\n{proc.stderr}"
    return exe


def _run(exe: Path, *args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(exe), *args], input=stdin, capture_output=True, text=True, timeout=60)


def test_c_constants_match_the_python_spec(harness: Path) -> None:
    got = dict(line.rsplit(" ", 1) for line in _run(harness, "--constants").stdout.splitlines())
    want: dict[str, float] = {
        "FP_PROTOCOL_VERSION": spec.PROTOCOL_VERSION,
        "FP_COMMON_HEADER_SIZE": spec.COMMON_HEADER_SIZE,
        "FP_COMMON_HEADER_V2_SIZE": spec.COMMON_HEADER_V2_SIZE,
        "FP_CRC_SIZE": spec.CRC_SIZE,
        "FP_ACCEL_FIXED_SIZE": spec.ACCEL_FIXED_SIZE_V2,
        "FP_ACCEL_CHANNEL_SIZE": spec.ACCEL_CHANNEL_V2_SIZE,
        "FP_SUMMARY_FIXED_SIZE": spec.SUMMARY_FIXED_SIZE_V2,
        "FP_SUMMARY_CHANNEL_SIZE": spec.SUMMARY_CHANNEL_V2_SIZE,
        "FP_STATUS_SIZE": spec.STATUS_SIZE_V2,
        "FP_DEVICE_INFO_FIXED_SIZE": spec.DEVICE_INFO_FIXED_SIZE,
        "FP_DEVICE_INFO_CHANNEL_SIZE": spec.DEVICE_INFO_CHANNEL_SIZE,
        "FP_TEXT_SIZE": spec.TEXT_FIELD_BYTES,
        "FP_ACCEL_FIXED_SIZE_V1": spec.ACCEL_FIXED_SIZE,
        "FP_SUMMARY_FIXED_SIZE_V1": spec.SUMMARY_FIXED_SIZE,
        "FP_SUMMARY_CHANNEL_SIZE_V1": spec.SUMMARY_CHANNEL_SIZE,
        "FP_STATUS_SIZE_V1": spec.STATUS_SIZE,
        "FP_MAX_FRAME_BYTES": spec.MAX_FRAME_BYTES,
        "FP_MAX_CHANNELS": spec.MAX_CHANNELS,
        "FP_MAX_KEYPHASOR_EDGES": spec.MAX_KEYPHASOR_EDGES,
        "FP_PHASE_STEPS": spec.PHASE_STEPS,
        "FP_MAX_NODE_ADDRESS": spec.MAX_NODE_ADDRESS,
        "FP_BROADCAST_NODE": spec.BROADCAST_NODE,
        "FP_MAX_QUALITY_PCT": spec.MAX_QUALITY_PCT,
        "FP_SAMPLE_RATE_MIN_HZ": spec.SAMPLE_RATE_RANGE_HZ[0],
        "FP_SAMPLE_RATE_MAX_HZ": spec.SAMPLE_RATE_RANGE_HZ[1],
        "FP_MAX_SPEED_RAD_S": spec.MAX_SPEED_RAD_S,
        "FP_SCALE_MIN": spec.SCALE_RANGE[0],
        "FP_SCALE_MAX": spec.SCALE_RANGE[1],
        "FP_MAX_AMPLITUDE": spec.MAX_AMPLITUDE,
        "FP_MAX_GROUP_DELAY_S": spec.MAX_GROUP_DELAY_S,
        "FP_WINDOW_MIN_S": spec.WINDOW_RANGE_S[0],
        "FP_WINDOW_MAX_S": spec.WINDOW_RANGE_S[1],
        "FP_SENSITIVITY_MIN": spec.SENSITIVITY_RANGE[0],
        "FP_SENSITIVITY_MAX": spec.SENSITIVITY_RANGE[1],
        "FP_MAX_EDGE_SPAN_NS": spec.MAX_EDGE_SPAN_NS,
        "FP_CAN_BASE_DEFAULT": canbus.DEFAULT_BASE,
        "FP_CAN_MAX_NODE_ID": canbus.MAX_NODE_ID,
        "FP_CAN_ISOTP_NODE_TX_OFFSET": 0x20,
        "FP_CAN_ISOTP_HOST_TX_OFFSET": 0x40,
        "FP_CAN_V1_MAX_NODE_ID": canbus.V1_MAX_NODE_ID,
        "FP_WIRE_MAX(FP_MAX_FRAME_BYTES)": spec.wire_size_max(spec.MAX_FRAME_BYTES),
        "FP_WIRE_MAX_V1(FP_MAX_FRAME_BYTES)": spec.wire_size_max(spec.MAX_FRAME_BYTES, version=1),
        "FP_SYNC_AGREE_US": timesync.AGREE_US,
        "FP_SYNC_STEP_US": timesync.STEP_US,
        "FP_SYNC_AGREE_COUNT": timesync.AGREE_COUNT,
        "FP_SYNC_LOSS_PERIODS": timesync.LOSS_PERIODS,
        "FP_SYNC_SLEW_DIV": timesync.SLEW_DIV,
        "FP_POLL_MIN_WIRE_BYTES": POLL_MIN_WIRE_BYTES,
    }
    want |= {f"FP_TYPE_{t.name}": t.value for t in spec.FrameType}
    want |= {f"FP_FLAG_{f.name}": f.value for f in spec.Flag}
    want |= {f"FP_HEALTH_{h.name}": h.value for h in spec.Health}
    want |= {f"FP_ERR_{e.name}": e.value for e in spec.StatusError}
    want |= {f"FP_QUANTITY_{q.name}": q.value for q in spec.Quantity}
    want |= {f"FP_CH_{c.name}": c.value for c in spec.ChannelFlag}
    want |= {f"FP_FAULT_{c.name}": c.value for c in spec.SensorFault}
    want |= {f"FP_SENSOR_{c.name}": c.value for c in spec.SensorType}
    want |= {f"FP_AXIS_{c.name}": c.value for c in spec.Axis}
    want |= {f"FP_MUX_{k}": v for k, v in vars(canbus.Mux).items() if k.isupper()}
    want |= {f"FP_CAN_V1_{k.name}": k.value for k in canbus.CanIdV1}
    assert {k: float(got[k]) for k in want} == {k: float(v) for k, v in want.items()}
    sizes = {"sizeof(fp_cobs_stream_t)", "sizeof(void*)"}
    assert set(got) == set(want) | sizes  # nothing in the header that Python does not know
    # the header's comment states the COBS stream state's size: 280 bytes with 8-byte pointers, 268 with 4
    assert int(got["sizeof(fp_cobs_stream_t)"]) == {8: 280, 4: 268}[int(got["sizeof(void*)"])]


def _sync_script(seed: int) -> list[tuple]:
    """A node clock 80 ppm fast and 12.3 s off, synced every second over a jittery link, then
    a 5 ms jump of the host clock, then silence: the events and checks both sides replay."""
    rnd = random.Random(seed)
    events: list[tuple] = []
    for k in range(40):
        true_us = 10_000_000 + k * 1_000_000
        if k == 25:
            true_us += 5_000  # the host clock jumps: a step
        latch = int(true_us * 1.00008) + 12_300_000 + rnd.randint(-150, 150)  # local clock at the latch
        events.append(("S", true_us + (5_000 if k >= 25 else 0), latch, 11, 1000))
        events.append(("C", latch + 500_000))
        events.append(("H", latch))
    last = events[-1][1]
    events += [("C", last + 2_900_000), ("C", last + 3_100_000)]  # silence: 3 periods clear TIME_SYNCED
    return events


def test_c_clock_discipline_matches_the_python_reference(harness: Path) -> None:
    events = _sync_script(3)
    text = "".join(" ".join(str(x) for x in e) + "\n" for e in events)
    proc = _run(harness, "--timesync", stdin=text)
    assert proc.returncode == 0, proc.stderr
    state = timesync.ClockSync()
    want = []
    for e in events:
        if e[0] == "S":
            state, info = timesync.sync_step(state, e[1], e[2], e[3], e[4])
            want.append(f"S {info.error_us} {int(info.stepped)} {state.offset_us} {state.agree} {int(state.synced)}")
        elif e[0] == "C":
            state = timesync.sync_check(state, e[1])
            want.append(f"C {state.offset_us} {state.agree} {int(state.synced)}")
        else:
            want.append(f"H {timesync.host_time_us(state, e[1])}")
    assert proc.stdout.splitlines() == want


def test_c_refuses_misuse_and_implausible_values(harness: Path) -> None:
    proc = _run(harness, "--misuse")
    checks = [line for line in proc.stdout.splitlines() if line.startswith("CHECK ")]
    assert proc.returncode == 0 and len(checks) == 15 and all(c.endswith(" OK") for c in checks), proc.stdout


@pytest.mark.parametrize("opt", ["-O0", "-O1", "-O2", "-O3", "-Os"])
def test_a_three_line_caller_builds_warning_free(opt: str, tmp_path: Path) -> None:
    """The defect of version 1: -Wmaybe-uninitialized in fp_encode_accel_block from -O1 on."""
    cc = _compiler()
    if cc is None:
        pytest.skip("no C compiler")
    src = tmp_path / "caller.c"
    src.write_text(
        '#include "fp_protocol.h"\n'
        "size_t f(const fp_accel_block_t *b, uint8_t *o, size_t n);\n"
        "size_t f(const fp_accel_block_t *b, uint8_t *o, size_t n) { return fp_encode_accel_block(b, o, n); }\n"
    )
    cmd = [cc, opt, *WARNINGS, "-I", str(HEADER_DIR), "-c", str(src), "-o", str(tmp_path / "caller.o")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("vec", [v for v in VECTORS if v.frame is not None], ids=lambda v: v.name)
def test_c_matches_vector(harness: Path, vec) -> None:
    proc = _run(harness, str(VECTOR_DIR), vec.name)
    lines = proc.stdout.splitlines()
    checks = [line for line in lines if line.startswith("CHECK ")]
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert checks and all(line.endswith(" OK") for line in checks), checks
    if isinstance(vec.frame, HOST_TYPES):  # the node decodes what the host sent
        f = vec.frame
        host = next(line for line in lines if line.startswith("HOST ")).split()[1:]
        rate = getattr(f, "sample_rate_hz", 0.0)
        ftype = {RequestDeviceInfo: 0x81, SetConfig: 0x82, TimeSync: 0x83, Poll: 0x84}[type(f)]
        assert host[:6] == [str(v) for v in (ftype, f.seq, f.timestamp_us, f.boot_id, f.node, f.flags)]
        assert float(host[6]) == pytest.approx(rate, rel=1e-8)
        assert int(host[7]) == getattr(f, "samples_per_channel", 0) and int(host[8]) == getattr(f, "sync_period_ms", 0)
        assert int(host[9]) == getattr(f, "max_wire_bytes", 0) and int(host[10]) == getattr(f, "max_frames", 0)
        if isinstance(f, Poll):  # C books as many default blocks as the Python turn accountant
            turn = next(line for line in lines if line.startswith("TURN ")).split()[1]
            assert int(turn) == PollTurn(f).blocks_that_fit(DEFAULT_BLOCK_WIRE)
        return
    out = {line.split(" ", 1)[0]: line.split(" ", 1)[1] for line in lines if line.startswith(("FRAME ", "WIRE "))}
    c_frame, c_wire = bytes.fromhex(out["FRAME"]), bytes.fromhex(out["WIRE"])
    assert c_frame == vec.frame_bytes == encode_frame(vec.frame)
    assert decode_frame(c_frame) == vec.frame  # the Python decoder reads the C bytes back exactly
    assert c_wire == vec.wire_bytes and StreamDecoder().feed(c_wire) == [vec.frame]
    can_lines = [line.split() for line in lines if line.startswith("CAN ")]
    if vec.can is not None:
        asm = ClassicCanAssembler()
        got = [x for _, ident, dlc, data in can_lines for x in asm.feed(int(ident, 16), bytes.fromhex(data))]
        assert all(dlc == "8" for _, _, dlc, _ in can_lines)
        assert [(x.node_id, x.frame) for x in got] == [(vec.node_id, vec.frame)]
    else:
        assert not can_lines


def test_c_matches_python_on_the_fuzz_pool_frames(harness: Path, tmp_path: Path) -> None:
    """Beyond the fixed vectors: random frames of both versions and every type (random per-channel
    quantities, delays, flags, faults, text fields) written as vectors, encoded by C, compared."""
    from firmware_protocol.fuzz import build_pool
    from firmware_protocol.testvectors import write_vectors

    vecs = []
    for i, raw in enumerate(build_pool(1)):
        f = decode_frame(raw)
        can_node = None
        if isinstance(f, Summary1X | Status):
            can_node = 5 if f.version == 1 else (f.node if f.node <= 31 else None)
        vecs.append((f"pool_{i:02d}", f, can_node, None))
    write_vectors(tmp_path, vecs)
    assert sum(v[2] is not None for v in vecs) >= 10  # classic CAN is exercised too
    assert len(vecs) == 72 and sum(isinstance(v[1], Poll) for v in vecs) == 2  # the node decodes POLLs too
    for name, _, _, _ in vecs:
        proc = _run(harness, str(tmp_path), name)
        checks = [line for line in proc.stdout.splitlines() if line.startswith("CHECK ")]
        assert proc.returncode == 0 and checks and all(c.endswith(" OK") for c in checks), (name, proc.stdout[-2000:])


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
    assert len(lines) == 3 * len(inputs)
    for i, x in enumerate(inputs):
        want = cobs.encode(x).hex() + "00"
        assert lines[3 * i] == "ONESHOT " + want, (i, len(x))
        assert lines[3 * i + 1] == "STREAM " + want, (i, len(x))
        assert lines[3 * i + 2] == "DECODE " + x.hex(), (i, len(x))  # the node's decoder undoes it


def test_c_cobs_decoder_refuses_what_the_cobs_package_refuses(tmp_path: Path) -> None:
    """fp_cobs_decode (the node's receive side) against cobs.decode on damaged segments."""
    cc = _compiler()
    if cc is None:
        pytest.skip("no C compiler")
    src = tmp_path / "dec.c"
    src.write_text(
        '#include "fp_protocol.h"\n#include <stdio.h>\n'
        "static uint8_t in[4096], out[4096];\n"
        "int main(void) {\n"
        "    char line[8300];\n"
        "    while (fgets(line, sizeof line, stdin)) {\n"
        "        size_t n = 0, k, got = 0;\n"
        "        unsigned v;\n"
        '        for (k = 0; sscanf(line + 2 * k, "%2x", &v) == 1; k++) in[n++] = (uint8_t)v;\n'
        "        if (!fp_cobs_decode(in, n, out, sizeof out, &got)) { puts(\"BAD\"); continue; }\n"
        '        for (k = 0; k < got; k++) printf("%02x", out[k]);\n'
        '        puts("");\n'
        "    }\n"
        "    return 0;\n"
        "}\n"
    )
    exe = tmp_path / "dec"
    cmd = [cc, "-O2", *WARNINGS, "-I", str(HEADER_DIR), str(src), "-o", str(exe)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    rnd = random.Random(11)
    segs = []
    for _ in range(300):
        seg = bytearray(cobs.encode(rnd.randbytes(rnd.randint(0, 700))))
        for _ in range(rnd.randint(0, 2)):  # damage: a changed code or data byte (never 0x00: a delimiter)
            if seg:
                seg[rnd.randrange(len(seg))] = rnd.randint(1, 255)
        if rnd.random() < 0.2 and len(seg) > 1:
            del seg[rnd.randrange(len(seg)) :]
        segs.append(bytes(seg))
    proc = subprocess.run([str(exe)], input="".join(s.hex() + "\n" for s in segs), capture_output=True, text=True)
    for seg, line in zip(segs, proc.stdout.splitlines(), strict=True):
        try:
            want = cobs.decode(seg).hex()
        except cobs.DecodeError:
            want = "BAD"
        assert line == want, seg.hex()
