"""Shared test vectors: the files in ``vectors/`` that the Python codec and the C encoder
must both reproduce byte for byte.

Per vector NAME:
  NAME.vec    inputs, whitespace-separated tokens (``key values...``), read by both sides;
              floats as C99/Python hex literals so float32 values are exact
  NAME.frame  expected frame bytes (binary)
  NAME.wire   expected serial bytes: 0x00 + COBS(frame) + 0x00 (version 1: without the leading 0x00)
  NAME.can    summary/status only: expected classic-CAN messages, "ID HEXDATA" per line
Negative vectors (``type invalid``) hold bytes a decoder must reject, and the error kind.

Version-1 vectors (no prefix) are frozen: they are what deployed version-1 nodes send.
Version-2 vectors are prefixed ``v2_``.  Regenerate only when the specification changes:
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

from ._vecfile import format_vec, parse_vec
from .canbus import CanMessage, frame_to_can
from .codec import AnyFrame, encode_frame
from .device import ChannelInfo, DeviceInfo, Poll, RequestDeviceInfo, SetConfig, TimeSync
from .errors import ErrorKind
from .frames import AccelBlock, Status, Summary1X
from .framing import frame_to_wire
from .spec import BROADCAST_NODE, Axis, Flag, Health, Quantity, SensorFault, SensorType, StatusError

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


@dataclass(frozen=True, eq=False)
class Vector:
    """One test vector as loaded from disk."""

    name: str
    frame: AnyFrame | None  # None for a negative vector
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


def _v1_vectors() -> list[tuple[str, AnyFrame | bytes, int | None, ErrorKind | None]]:
    """The version-1 vectors, unchanged since version 1 was released (what deployed nodes send)."""
    scale2 = np.array([0.00981, 0.0196], dtype=np.float32)  # 1 mg and 2 mg per count
    period_ns = 1_570_796  # one revolution at 4000 rad/s
    edges = np.arange(123_457, 800_000_000, period_ns, dtype=np.uint32)
    v1 = dict(version=1)
    default = AccelBlock(
        41, 1_700_000_123_456, 5120.0, scale2, _samples(4096, 2, 1), 4000.0, edges, int(Flag.TIME_SYNCED), **v1
    )
    wrap = AccelBlock(0xFFFF_FFFF, 2**64 - 1, 25600.0, [0.5], _samples(16, 1, 2), **v1)
    four = AccelBlock(
        7, 0, 10240.0, [0.01, 0.02, 0.04, 0.08], _samples(254, 4, 3), 12.5, np.zeros(0, np.uint32),
        int(Flag.CLIPPED), **v1,
    )  # fmt: skip
    sum2 = Summary1X.from_phase_steps(1000, 5_000_000, [0.25, 1.5], [0, 65535], 314.159271, 0, **v1)
    sum1 = Summary1X(0, 2**48 - 1, [0.0], **v1)
    sum8 = Summary1X(
        0xFFFF_FFFF, 123_456_789, [0.1 * (i + 1) for i in range(8)], [0.5 * i for i in range(8)], 4000.0,
        int(Flag.CLIPPED | Flag.TIME_SYNCED), **v1,
    )  # fmt: skip
    st_ok = Status(1, 10_000_000, Health.OK, 0, 0, (1, 2, 3), int(Flag.TIME_SYNCED), **v1)
    st_fault = Status(
        0xFFFF_FFFE, 2**48 - 2, Health.FAULT, int(StatusError.ADC_OVERRUN | StatusError.SELF_TEST_FAILED),
        0xFFFF_FFFF, (255, 255, 65535), 0x0080, **v1,
    )  # fmt: skip
    ok = encode_frame(st_ok)
    bad_crc = bytearray(ok)
    bad_crc[24] ^= 0x10
    v3 = bytearray(ok)
    v3[0] = 2  # in version 1 days "an unknown version"; version 2 reads it as a status of the wrong size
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
        ("unknown_version", _recrc(v3), None, ErrorKind.MALFORMED),
        ("unknown_type", _recrc(t7f), None, ErrorKind.UNKNOWN_TYPE),
        ("channels_vs_length", _recrc(chan3), None, ErrorKind.MALFORMED),
        ("trailing_bytes", _recrc(trailing), None, ErrorKind.OVERSIZE),
    ]


def _recrc(b: bytes | bytearray) -> bytes:
    b = bytearray(b)
    struct.pack_into("<I", b, len(b) - 4, zlib.crc32(b[:-4]))
    return bytes(b)


def _v2_vectors() -> list[tuple[str, AnyFrame | bytes, int | None, ErrorKind | None]]:
    """Version-2 vectors: every frame type, every per-channel field, the edge cases of each."""
    boot = 0x5EED_B007
    period_ns = 1_570_796  # one revolution at 4000 rad/s
    edges = np.arange(654_321, 800_000_000, period_ns, dtype=np.uint32)
    default = AccelBlock(
        41, 1_700_000_123_456, 5120.0, [0.00981, 1.0 / 7874.0], _samples(4096, 2, 11), 4000.0, edges,
        int(Flag.TIME_SYNCED), boot_id=boot, node=3,
        quantity=[Quantity.ACCELERATION, Quantity.DISPLACEMENT],  # an accelerometer and a proximity probe
        group_delay_s=[38.0 / 5120.0, 0.0], delay_compensated=[False, True], clipped=[False, True],
        sensor_fault=[SensorFault.NONE, SensorFault.NONE], samples_lost=3,
    )  # fmt: skip
    wrap = AccelBlock(
        0xFFFF_FFFF, 2**64 - 1, 25600.0, [0.5], _samples(16, 1, 12), boot_id=0xFFFF_FFFF, node=254,
        quantity=Quantity.VELOCITY, sensor_fault=SensorFault.OPEN,
    )  # fmt: skip
    four = AccelBlock(
        7, 0, 10240.0, [0.01, 0.02, 0.04, 0.08], _samples(254, 4, 13), 12.5, np.zeros(0, np.uint32),
        int(Flag.PHASE_LEAD | Flag.KP_FALLING_EDGE | Flag.REVERSE_ROTATION), boot_id=1,
        group_delay_s=[1e-3, 2e-3, 0.0, 1.0], sensor_fault=[0, 1, 2, 3],
    )  # fmt: skip
    sum2 = Summary1X.from_phase_steps(
        1000, 5_000_000, [0.25, 3.5e-5], [0, 65535], 314.159271, 0, boot_id=boot, node=3,
        quantity=[Quantity.ACCELERATION, Quantity.DISPLACEMENT], group_delay_s=[38.0 / 5120.0, 0.0],
        delay_compensated=[False, True], clipped=[False, True], window_s=0.8, revolutions=40, quality_pct=[97, 100],
    )  # fmt: skip
    sum1 = Summary1X(0, 2**48 - 1, [0.0], boot_id=1, window_s=1e-3, revolutions=0, quality_pct=0)
    sum8 = Summary1X(
        0xFFFF_FFFF, 123_456_789, [0.1 * (i + 1) for i in range(8)], [0.5 * i for i in range(8)], 4000.0,
        int(Flag.TIME_SYNCED | Flag.PHASE_LEAD), boot_id=0x8000_0000, node=31,
        quantity=[1, 2, 3, 1, 2, 3, 1, 2], group_delay_s=[i * 1e-4 for i in range(8)],
        clipped=[i == 7 for i in range(8)], sensor_fault=[0] * 7 + [3], window_s=3600.0, revolutions=65535,
        quality_pct=[0, 10, 20, 30, 40, 50, 60, 100],
    )  # fmt: skip
    st_ok = Status(1, 10_000_000, Health.OK, 0, 0, (2, 0, 0), int(Flag.TIME_SYNCED), boot_id=boot, node=3)
    st_fault = Status(
        0xFFFF_FFFE, 2**48 - 2, Health.FAULT, int(StatusError.SENSOR_FAULT | StatusError.SELF_TEST_FAILED),
        0xFFFF_FFFF, (255, 255, 65535), 0x0080, boot_id=0xFFFF_FFFF, node=31, channel_faults=0x81,
    )  # fmt: skip
    info = DeviceInfo(
        0, 1_000, "RIG-A-0007", (2, 0, 1),
        (
            ChannelInfo(
                SensorType.IEPE_ACCELEROMETER, Quantity.ACCELERATION, 0.0102, Axis.RADIAL, 0.0, "AC-1234", "DE brg vert"
            ),
            ChannelInfo(
                SensorType.PROXIMITY_PROBE, Quantity.DISPLACEMENT, 7874.0, Axis.RADIAL, 0.7853982, "PX-9",
                "DE brg X 45deg",
            ),
        ),
        5120.0, 4096, 60, boot_id=boot, node=3,
    )  # fmt: skip
    info8 = DeviceInfo(
        0xFFFF_FFFF, 2**64 - 1, "", (0, 0, 0), tuple(ChannelInfo() for _ in range(8)), 1.0, 1, 0, 0xFF00, node=254
    )
    req = RequestDeviceInfo(5, 123, boot_id=0xC0FFEE, node=BROADCAST_NODE)
    cfg = SetConfig(6, 124, 10240.0, 8192, boot_id=0xC0FFEE, node=3)
    sync = TimeSync(7, 1_700_000_000_000_000, 1000, boot_id=0xC0FFEE)
    poll = Poll(8, 125, 18_700, 4, boot_id=0xC0FFEE, node=3)  # one default block + the closing status
    poll_min = Poll(0xFFFF_FFFF, 2**64 - 1, 51, 0, boot_id=0xC0FFEE, node=254)  # presence check
    poll_bcast = bytearray(encode_frame(poll))
    poll_bcast[24] = 255  # a poll for every node: refused

    ok = encode_frame(st_ok)
    bad_crc = bytearray(ok)
    bad_crc[30] ^= 0x10
    v9 = bytearray(ok)
    v9[0] = 9
    t7f = bytearray(ok)
    t7f[1] = 0x7F
    reserved = bytearray(ok)
    reserved[25] = 1  # reserved header byte
    clip = bytearray(encode_frame(sum2))
    clip[2] &= ~int(Flag.CLIPPED)  # the CLIPPED flag disagrees with channel 1's clipping bit
    rate = bytearray(encode_frame(wrap))
    struct.pack_into("<f", rate, 36, 3.4e38)  # implausible sample rate
    late = bytearray(encode_frame(default))
    struct.pack_into("<I", late, 48 + 24 + 4 * (edges.size - 1), 900_000_000)  # last edge after the block's end
    node = bytearray(ok)
    node[24] = 255  # the broadcast address is for host -> node frames only
    return [
        ("v2_accel_default", default, None, None),
        ("v2_accel_wrap_1ch", wrap, None, None),
        ("v2_accel_4ch_conventions", four, None, None),
        ("v2_summary_2ch_kp", sum2, 3, None),
        ("v2_summary_1ch_bare", sum1, 0, None),
        ("v2_summary_8ch", sum8, 31, None),
        ("v2_status_ok", st_ok, 3, None),
        ("v2_status_fault", st_fault, 31, None),
        ("v2_device_info", info, None, None),
        ("v2_device_info_8ch", info8, None, None),
        ("v2_request_device_info", req, None, None),
        ("v2_set_config", cfg, None, None),
        ("v2_time_sync", sync, None, None),
        ("v2_poll", poll, None, None),
        ("v2_poll_presence", poll_min, None, None),
        ("v2_poll_broadcast", _recrc(poll_bcast), None, ErrorKind.MALFORMED),
        ("v2_bad_crc", bytes(bad_crc), None, ErrorKind.BAD_CRC),
        ("v2_truncated", encode_frame(wrap)[:-10], None, ErrorKind.TRUNCATED),
        ("v2_unknown_version", _recrc(v9), None, ErrorKind.UNKNOWN_VERSION),
        ("v2_unknown_type", _recrc(t7f), None, ErrorKind.UNKNOWN_TYPE),
        ("v2_reserved_header", _recrc(reserved), None, ErrorKind.MALFORMED),
        ("v2_clipped_disagrees", _recrc(clip), None, ErrorKind.MALFORMED),
        ("v2_implausible_rate", _recrc(rate), None, ErrorKind.MALFORMED),
        ("v2_edge_after_block", _recrc(late), None, ErrorKind.MALFORMED),
        ("v2_broadcast_sender", _recrc(node), None, ErrorKind.MALFORMED),
    ]


def build_vectors() -> list[tuple[str, AnyFrame | bytes, int | None, ErrorKind | None]]:
    """(name, frame or raw bytes, CAN node id, expected error kind) of every vector, both versions."""
    return _v1_vectors() + _v2_vectors()


def _format_can(msgs: list[CanMessage]) -> str:
    return "".join(f"0x{m.arbitration_id:03x} {m.data.hex()}\n" for m in msgs)


def _parse_can(text: str) -> list[CanMessage]:
    return [CanMessage(int(a, 16), bytes.fromhex(d)) for a, d in (line.split() for line in text.splitlines() if line)]


def write_vectors(
    directory: Path = VECTOR_DIR,
    vectors: list[tuple[str, AnyFrame | bytes, int | None, ErrorKind | None]] | None = None,
) -> list[Path]:
    """(Re)write the vector files (default: ``build_vectors()``) into ``directory``; returns the paths."""
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, item, node, error in build_vectors() if vectors is None else vectors:
        files: dict[str, str | bytes] = {".vec": format_vec(name, item, node, error)}
        raw = item if isinstance(item, bytes) else encode_frame(item)
        files[".frame"] = raw
        if not isinstance(item, bytes):
            files[".wire"] = frame_to_wire(raw, leading_delimiter=item.version >= 2)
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
