"""Shared test vectors: the files in ``vectors/`` that the Python codec and the C encoder
must both reproduce byte for byte.

Per vector NAME:
  NAME.vec    inputs, whitespace-separated tokens (``key values...``), read by both sides;
              floats as C99/Python hex literals so float32 values are exact
  NAME.frame  expected frame bytes (binary)
  NAME.wire   expected serial bytes: COBS(frame) + 0x00
  NAME.can    summary/status only: expected classic-CAN messages, "ID HEXDATA" per line
Negative vectors (``type invalid``) hold bytes a decoder must reject, and the error kind.

Regenerate only when the specification changes (and then bump PROTOCOL_VERSION):
``python -m firmware_protocol.testvectors --write``.  Inputs come from integer arithmetic
only, so regeneration is bit-identical on any machine.
"""

from __future__ import annotations

import argparse
import struct
import sys
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .canbus import CanMessage, frame_to_can
from .codec import encode_frame
from .errors import ErrorKind
from .frames import AccelBlock, Frame, Status, Summary1X
from .framing import frame_to_wire
from .spec import Flag, Health, StatusError

__all__ = [
    "VECTOR_DIR",
    "Vector",
    "build_vectors",
    "format_vec",
    "parse_vec",
    "load_vectors",
    "write_vectors",
]

VECTOR_DIR = Path(__file__).with_name("vectors")
_TYPES = {AccelBlock: "accel_block", Summary1X: "summary_1x", Status: "status"}


@dataclass(frozen=True, eq=False)
class Vector:
    """One test vector as loaded from disk."""

    name: str
    frame: Frame | None  # None for a negative vector
    node_id: int | None  # classic-CAN node of the .can file, if any
    frame_bytes: bytes | None
    wire_bytes: bytes | None
    can: list[CanMessage] | None
    expect_error: ErrorKind | None


def _xorshift(seed: int) -> Iterator[int]:
    x = seed
    while True:
        x ^= (x << 13) & 0xFFFFFFFF
        x ^= x >> 17
        x ^= (x << 5) & 0xFFFFFFFF
        yield x


def _samples(n: int, channels: int, seed: int) -> np.ndarray:
    rnd = _xorshift(seed)
    rows = [
        [((i * (4093 + 97 * c)) % 4000) - 2000 + (next(rnd) & 0x1FF) - 256 for c in range(channels)] for i in range(n)
    ]
    a = np.array(rows, dtype=np.int64)
    if n >= 8:  # the extremes and the bytes COBS must escape
        a[1], a[2], a[3] = 32767, -32768, 0
        a[4, 0], a[5, 0] = 256, 255
    if n >= 600:  # a zero run longer than a COBS block (254 bytes)
        a[300:500] = 0
    return a.astype(np.int16)


def build_vectors() -> list[tuple[str, Frame | bytes, int | None, ErrorKind | None]]:
    """(name, frame or raw bytes, CAN node id, expected error kind) of every vector."""
    scale2 = np.array([0.00981, 0.0196], dtype=np.float32)  # 1 mg and 2 mg per count
    period_ns = 1_570_796  # one revolution at 4000 rad/s
    edges = np.arange(123_457, 800_000_000, period_ns, dtype=np.uint32)
    default = AccelBlock(
        41, 1_700_000_123_456, 5120.0, scale2, _samples(4096, 2, 1), 4000.0, edges, int(Flag.TIME_SYNCED)
    )
    wrap = AccelBlock(0xFFFF_FFFF, 2**64 - 1, 25600.0, [0.5], _samples(16, 1, 2))
    four = AccelBlock(
        7,
        0,
        10240.0,
        [0.01, 0.02, 0.04, 0.08],
        _samples(254, 4, 3),
        12.5,
        np.zeros(0, np.uint32),
        int(Flag.CLIPPED),
    )
    sum2 = Summary1X.from_phase_steps(1000, 5_000_000, [0.25, 1.5], [0, 65535], 314.159271, 0)
    sum1 = Summary1X(0, 2**48 - 1, [0.0])
    sum8 = Summary1X(
        0xFFFF_FFFF,
        123_456_789,
        [0.1 * (i + 1) for i in range(8)],
        [0.5 * i for i in range(8)],
        4000.0,
        int(Flag.CLIPPED | Flag.TIME_SYNCED),
    )
    st_ok = Status(1, 10_000_000, Health.OK, 0, 0, (1, 2, 3), int(Flag.TIME_SYNCED))
    st_fault = Status(
        0xFFFF_FFFE,
        2**48 - 2,
        Health.FAULT,
        int(StatusError.ADC_OVERRUN | StatusError.SELF_TEST_FAILED),
        0xFFFF_FFFF,
        (255, 255, 65535),
        0x0080,
    )
    ok = encode_frame(st_ok)

    def recrc(b: bytes | bytearray) -> bytes:
        b = bytearray(b)
        struct.pack_into("<I", b, len(b) - 4, zlib.crc32(b[:-4]))
        return bytes(b)

    bad_crc = bytearray(ok)
    bad_crc[24] ^= 0x10
    v2 = bytearray(ok)
    v2[0] = 2
    t7f = bytearray(ok)
    t7f[1] = 0x7F
    chan3 = bytearray(encode_frame(sum2))
    chan3[20] = 3
    trailing = ok[:-4] + b"\x01\x02" + bytes(4)  # two bytes more than the length field says
    return [
        ("accel_default", default, None, None),
        ("accel_wrap_1ch", wrap, None, None),
        ("accel_4ch_kp_no_edge", four, None, None),
        ("summary_2ch_kp", sum2, 5, None),
        ("summary_1ch_bare", sum1, 0, None),
        ("summary_8ch", sum8, 15, None),
        ("status_ok", st_ok, 5, None),
        ("status_fault", st_fault, 15, None),
        ("bad_crc", bytes(bad_crc), None, ErrorKind.BAD_CRC),
        ("truncated", encode_frame(wrap)[:-10], None, ErrorKind.TRUNCATED),
        ("unknown_version", recrc(v2), None, ErrorKind.UNKNOWN_VERSION),
        ("unknown_type", recrc(t7f), None, ErrorKind.UNKNOWN_TYPE),
        ("channels_vs_length", recrc(chan3), None, ErrorKind.MALFORMED),
        ("trailing_bytes", recrc(trailing), None, ErrorKind.OVERSIZE),
    ]


def _f(x: float) -> str:
    return float(x).hex()


def format_vec(name: str, item: Frame | bytes, node_id: int | None, error: ErrorKind | None) -> str:
    """The .vec text of one vector."""
    lines = [
        "# firmware_protocol test vector, protocol version 1; floats are exact hex literals.",
        "# Regenerate: python -m firmware_protocol.testvectors --write",
        f"name {name}",
    ]
    if isinstance(item, bytes):
        lines += ["type invalid", f"expect_error {error.value if error else ''}", "end", ""]
        return "\n".join(lines)
    lines += [
        f"type {_TYPES[type(item)]}",
        f"seq {item.seq}",
        f"timestamp_us {item.timestamp_us}",
        f"flags 0x{item.flags:04x}",
    ]
    if node_id is not None:
        lines.append(f"node_id {node_id}")
    if isinstance(item, AccelBlock):
        lines.append(f"sample_rate_hz {_f(item.sample_rate_hz)}")
        lines.append(f"speed_rad_s {'none' if item.speed_rad_s is None else _f(item.speed_rad_s)}")
        lines.append(f"scale {item.channels} " + " ".join(_f(v) for v in item.scale))
        e = item.keyphasor_ns
        lines.append("keyphasor_ns none" if e is None else f"keyphasor_ns {e.size}")
        if e is not None:
            lines += [" ".join(str(int(v)) for v in e[i : i + 8]) for i in range(0, e.size, 8)]
        lines.append(f"samples {item.samples_per_channel} {item.channels}")
        flat = item.samples.reshape(-1)
        lines += [" ".join(str(int(v)) for v in flat[i : i + 16]) for i in range(0, flat.size, 16)]
    elif isinstance(item, Summary1X):
        lines.append(f"speed_rad_s {'none' if item.speed_rad_s is None else _f(item.speed_rad_s)}")
        lines.append(f"amplitude {item.channels} " + " ".join(_f(v) for v in item.amplitude))
        steps = item.phase_steps
        lines.append("phase_steps none" if steps is None else f"phase_steps {steps.size} " + " ".join(map(str, steps)))
    else:
        lines += [
            f"health {int(item.health)}",
            f"error_bits 0x{item.error_bits:04x}",
            f"dropped_samples {item.dropped_samples}",
            "firmware_version " + " ".join(map(str, item.firmware_version)),
        ]
    lines += ["end", ""]
    return "\n".join(lines)


def parse_vec(text: str) -> tuple[str, Frame | None, int | None, ErrorKind | None]:
    """(name, frame, node_id, expected error) from .vec text; ValueError when malformed."""
    toks = iter([t for line in text.splitlines() if not line.lstrip().startswith("#") for t in line.split()])
    kv: dict[str, list[str]] = {}
    counts = {"scale": 1, "amplitude": 1, "phase_steps": 1, "keyphasor_ns": 1, "firmware_version": 3}
    try:
        for key in toks:
            if key == "end":
                break
            if key == "samples":
                n, c = int(next(toks)), int(next(toks))
                kv[key] = [str(n), str(c)] + [next(toks) for _ in range(n * c)]
            elif key in counts and key != "firmware_version":
                first = next(toks)
                kv[key] = [first] + ([] if first == "none" else [next(toks) for _ in range(int(first))])
            elif key == "firmware_version":
                kv[key] = [next(toks) for _ in range(3)]
            else:
                kv[key] = [next(toks)]
    except StopIteration as err:
        raise ValueError("vector text ends early") from err
    name, kind = kv["name"][0], kv["type"][0]
    if kind == "invalid":
        return name, None, None, ErrorKind(kv["expect_error"][0])

    def i(k: str) -> int:
        return int(kv[k][0], 0)

    def opt_f(k: str) -> float | None:
        return None if kv[k][0] == "none" else float.fromhex(kv[k][0])

    def arr(k: str) -> list[str]:
        return kv[k][1:]

    node = int(kv["node_id"][0]) if "node_id" in kv else None
    if kind == "accel_block":
        n, c = int(kv["samples"][0]), int(kv["samples"][1])
        samples = np.array([int(v) for v in kv["samples"][2:]], dtype=np.int16).reshape(n, c)
        kp = None if kv["keyphasor_ns"][0] == "none" else np.array([int(v) for v in arr("keyphasor_ns")], np.uint32)
        frame: Frame = AccelBlock(
            i("seq"),
            i("timestamp_us"),
            float.fromhex(kv["sample_rate_hz"][0]),
            [float.fromhex(v) for v in arr("scale")],
            samples,
            opt_f("speed_rad_s"),
            kp,
            i("flags"),
        )
    elif kind == "summary_1x":
        steps = None if kv["phase_steps"][0] == "none" else [int(v) for v in arr("phase_steps")]
        frame = Summary1X.from_phase_steps(
            i("seq"),
            i("timestamp_us"),
            [float.fromhex(v) for v in arr("amplitude")],
            steps,
            opt_f("speed_rad_s"),
            i("flags"),
        )
    elif kind == "status":
        fw = tuple(int(v) for v in kv["firmware_version"])
        frame = Status(
            i("seq"),
            i("timestamp_us"),
            Health(i("health")),
            i("error_bits"),
            i("dropped_samples"),
            (fw[0], fw[1], fw[2]),
            i("flags"),
        )
    else:
        raise ValueError(f"unknown vector type {kind!r}")
    return name, frame, node, None


def _format_can(msgs: list[CanMessage]) -> str:
    return "".join(f"0x{m.arbitration_id:03x} {m.data.hex()}\n" for m in msgs)


def _parse_can(text: str) -> list[CanMessage]:
    return [CanMessage(int(a, 16), bytes.fromhex(d)) for a, d in (line.split() for line in text.splitlines() if line)]


def write_vectors(directory: Path = VECTOR_DIR) -> list[Path]:
    """(Re)write every vector file into ``directory``; returns the paths written."""
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, item, node, error in build_vectors():
        files: dict[str, str | bytes] = {".vec": format_vec(name, item, node, error)}
        raw = item if isinstance(item, bytes) else encode_frame(item)
        files[".frame"] = raw
        if not isinstance(item, bytes):
            files[".wire"] = frame_to_wire(raw)
            if node is not None:
                files[".can"] = _format_can(frame_to_can(item, node))
        for ext, content in files.items():
            path = directory / f"{name}{ext}"
            if isinstance(content, bytes):
                path.write_bytes(content)
            else:
                path.write_text(content)
            written.append(path)
    return written


def load_vectors(directory: Path = VECTOR_DIR) -> list[Vector]:
    """Every vector in ``directory``, sorted by name."""
    out = []
    for vec in sorted(directory.glob("*.vec")):
        name, frame, node, error = parse_vec(vec.read_text())

        def read(ext: str, vec: Path = vec) -> bytes | None:
            p = vec.with_suffix(ext)
            return p.read_bytes() if p.exists() else None

        can_text = read(".can")
        out.append(
            Vector(
                name,
                frame,
                node,
                read(".frame"),
                read(".wire"),
                None if can_text is None else _parse_can(can_text.decode()),
                error,
            )
        )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="regenerate the vector files")
    ap.add_argument("--dir", type=Path, default=VECTOR_DIR)
    args = ap.parse_args(argv)
    if args.write:
        for p in write_vectors(args.dir):
            print(p)
    else:
        for v in load_vectors(args.dir):
            print(v.name, "invalid" if v.frame is None else type(v.frame).__name__, len(v.frame_bytes or b""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
