"""Fuzz benchmark of the serial stream decoder.

    python -m firmware_protocol.fuzz --frames 1000000      # the benchmark (~2 min, 1 core)
    python -m firmware_protocol.fuzz --frames 2000         # CI smoke test (~1 s)

A pool of valid frames (default-size blocks, small blocks, summaries, statuses) is encoded
once.  Each of ``--frames`` iterations takes one at random, mutates its serial bytes the way
a link breaks them, and feeds the result to one long-lived ``StreamDecoder``; every fourth
iteration a clean probe frame follows at once and must come out intact: a version-2 probe
as it is (its own leading delimiter ends whatever noise came before), a version-1 probe
after an extra delimiter (a version-1 sender that reset).  The pool holds frames of both
versions, every frame type of each.  Per mutated frame:

* ``crashes``: ``feed`` raised anything (typed errors are returned, never raised);
* ``hangs``: one ``feed`` took longer than ``--hang-limit-s`` (a SIGALRM watchdog at twice
  the limit interrupts a decoder that never returns);
* ``accepted_corrupt``: a frame came out as good whose bytes are not exactly those of an
  original frame that was sent.  Every good frame is compared byte for byte.

"Channel" mutations damage the serial bytes: bit flips, byte bursts, truncations (with and
without a delimiter after them), insertions, deletions, extra delimiters, splices of two
frames, flips in the frame before COBS, and (0.2 %) floods longer than any frame.
"recrc" mutations (10 %) alter header fields and then recompute the CRC, as a buggy sender
would: no CRC can catch those, so they are not counted in ``accepted_corrupt``; they exist
to drive the field checks behind the CRC and are reported as ``recrc_frames``/``recrc_accepted``.

``decode_mb_per_s`` = bytes of framed stream passed to ``feed`` / seconds spent inside
``feed`` (mutation and checking excluded).  The last stdout line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import signal
import struct
import sys
import threading
import time
import zlib
from dataclasses import dataclass
from types import FrameType as _PyFrame

from cobs.cobs import _cobs_py

from ._fuzz_pool import build_pool
from .codec import AnyFrame, decode_frame, encode_frame
from .errors import DecodeError
from .framing import StreamDecoder, cobs_backend, frame_to_wire
from .spec import MAX_ENCODED_BYTES

__all__ = ["build_pool", "Mutator", "run", "clean_throughput", "main"]


def _parse_raw(raw: bytes) -> tuple[bytes, AnyFrame]:
    """Decoder item that keeps the exact bytes, so good frames can be compared byte for byte."""
    return raw, decode_frame(raw)


@dataclass
class Mutation:
    kind: str
    wire: bytes
    recrc_raw: bytes | None = None  # the re-CRC'd frame a "recrc" mutation produced
    other: int | None = None  # pool index of the second frame a splice took bytes from


class Mutator:
    """Damages serial bytes the ways a UART/RS-485 link does."""

    CHANNEL = ("bitflip", "burst", "truncate", "insert", "delete", "delimiters", "splice", "preflip")

    def __init__(self, rng: random.Random, raws: list[bytes], wires: list[bytes]) -> None:
        self.rng, self.raws, self.wires = rng, raws, wires

    def mutate(self, i: int) -> Mutation:
        rng, w = self.rng, self.wires[i]
        r = rng.random()
        if r < 0.1:
            return self._recrc(self.raws[i])
        if r < 0.102:  # a run longer than any frame without a delimiter (babbling sender)
            flood = rng.randbytes(MAX_ENCODED_BYTES + rng.randint(1, 4096)).replace(b"\x00", b"\x01")
            return Mutation("flood", flood + (b"\x00" if rng.random() < 0.5 else b"") + w)
        kind = self.CHANNEL[rng.randrange(len(self.CHANNEL))]
        n = len(w)
        b = bytearray(w)
        if kind == "bitflip":
            for _ in range(1 + int(rng.expovariate(0.7))):
                b[rng.randrange(n)] ^= 1 << rng.randrange(8)
        elif kind == "burst":
            p, k = rng.randrange(n), rng.randint(1, 64)
            b[p : p + k] = rng.randbytes(len(b[p : p + k]))
        elif kind == "truncate":
            b = b[: rng.randrange(n - 1)]
            if rng.random() < 0.5:
                b += b"\x00"  # the sender reset and started a new frame; else the bytes merge with the next
        elif kind == "insert":
            p = rng.randrange(n)
            b[p:p] = rng.randbytes(rng.randint(1, 16))
        elif kind == "delete":
            p = rng.randrange(n - 1)
            del b[p : p + rng.randint(1, 16)]
        elif kind == "delimiters":
            for _ in range(rng.randint(1, 3)):
                b.insert(rng.randrange(n + 1), 0)
        elif kind == "splice":
            j = rng.randrange(len(self.wires))
            other = self.wires[j]
            b = b[: rng.randrange(n - 1)] + other[rng.randrange(len(other) - 1) :]
            return Mutation(kind, bytes(b), other=j)
        else:  # "preflip": damage the frame before COBS (valid COBS, bad CRC or length)
            raw = bytearray(self.raws[i])
            span = 40 if rng.random() < 0.5 else len(raw)  # half of them in the header
            for _ in range(rng.randint(1, 4)):
                raw[rng.randrange(min(span, len(raw)))] ^= 1 << rng.randrange(8)
            return Mutation(kind, frame_to_wire(bytes(raw), leading_delimiter=raw[0] >= 2))
        return Mutation(kind, bytes(b))

    def _recrc(self, raw0: bytes) -> Mutation:
        rng = self.rng
        raw = bytearray(raw0)
        choice = rng.randrange(5)
        if choice == 4:  # another frame type's (or version's) parser on these bytes
            raw[rng.randrange(2)] = rng.choice([0, 1, 2, 3, 4, 5, 0x81, 0x82, 0x83])
        elif choice == 0:  # random header bytes (counts, rates, flags, reserved, channel records)
            for _ in range(rng.randint(1, 3)):
                raw[rng.randrange(min(72, len(raw) - 4))] = rng.randrange(256)
        elif choice == 1:  # length field off by a little or a lot
            struct.pack_into(
                "<I", raw, 4, rng.choice([0, 1, len(raw) - 1, len(raw) + 1, 2**32 - 1, rng.randrange(2**32)])
            )
        elif choice == 2:  # grow or shrink the frame behind the length field's back
            raw = (
                raw[: -4 - rng.randint(1, 8)] + bytes(4)
                if rng.random() < 0.5
                else raw[:-4] + rng.randbytes(rng.randint(1, 8)) + bytes(4)
            )
        else:  # non-finite, zero, negative or implausible floats where the versions keep floats
            off = rng.choice([o for o in (24, 28, 32, 36, 40, 44, 48, 52, 56) if o + 8 <= len(raw)])
            bad = [float("nan"), float("inf"), 0.0, -1.0, 1e-45, 3.4e38, 1e30, 2.0]
            struct.pack_into("<f", raw, off, rng.choice(bad))
        if len(raw) >= 8:
            struct.pack_into("<I", raw, len(raw) - 4, zlib.crc32(raw[:-4]))
        return Mutation("recrc", frame_to_wire(bytes(raw)), bytes(raw))


class _Hang(Exception):
    """Raised by the watchdog signal inside a decoder that does not return."""


def _alarm(_signum: int, _frame: _PyFrame | None) -> None:
    raise _Hang


def clean_throughput(raw: bytes, count: int, chunk: int = 4096, cobs_module: object | None = None) -> float:
    """MB/s of an undamaged stream of ``count`` copies of ``raw``, fed in ``chunk``-byte reads."""
    stream = frame_to_wire(raw) * count
    dec: StreamDecoder = StreamDecoder() if cobs_module is None else StreamDecoder(cobs_module=cobs_module)  # type: ignore[arg-type]
    t0 = time.perf_counter()
    good = 0
    for off in range(0, len(stream), chunk):
        good += len(dec.feed(stream[off : off + chunk]))
    dt = time.perf_counter() - t0
    if good != count or dec.stats.total_errors:
        raise RuntimeError("clean stream did not decode cleanly")
    return len(stream) / dt / 1e6


def run(frames: int, seed: int = 1, hang_limit_s: float = 1.0, progress: bool = True) -> dict:
    """Run the fuzz loop; returns the result dictionary (see module docstring)."""
    rng = random.Random(seed)
    raws = build_pool(seed)
    # each version's serial rule: version 2 sends a delimiter before the frame too, version 1 only after
    wires = [frame_to_wire(r, leading_delimiter=r[0] >= 2) for r in raws]
    sent: set[bytes] = set()  # originals that have actually been in the stream so far
    mut = Mutator(rng, raws, wires)
    dec: StreamDecoder[tuple[bytes, AnyFrame]] = StreamDecoder(_parse_raw, max_errors_per_feed=1 << 30)
    # the watchdog needs SIGALRM, which only the main thread of a POSIX process receives
    use_alarm = hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
    if use_alarm:
        old = signal.signal(signal.SIGALRM, _alarm)
    counts = dict(
        crashes=0,
        hangs=0,
        accepted_corrupt=0,
        recrc_frames=0,
        recrc_accepted=0,
        good_unmodified=0,
        probes=0,
        resync_failures=0,
        reencode_mismatch=0,
        split_feeds=0,
    )
    kinds: dict[str, int] = {}
    by_version: dict[str, int] = {"1": 0, "2": 0}  # mutated frames by the version of the original
    crash_examples: list[str] = []
    bytes_fed = 0
    decode_s = 0.0
    max_feed = 0.0
    max_buffered = 0
    perf = time.perf_counter
    t_start = perf()

    def feed(data: bytes) -> list | None:
        nonlocal bytes_fed, decode_s, max_feed, max_buffered, dec
        t0 = perf()
        items = None
        try:
            if use_alarm:
                signal.setitimer(signal.ITIMER_REAL, 2 * hang_limit_s)
            t0 = perf()
            items = dec.feed(data)
            dt = perf() - t0
            if use_alarm:  # disarmed inside the try: an alarm that fires first is still caught
                signal.setitimer(signal.ITIMER_REAL, 0)
        except _Hang:
            dt = perf() - t0
            counts["hangs"] += 1
            dec = StreamDecoder(_parse_raw, max_errors_per_feed=1 << 30)
        except Exception as err:  # noqa: BLE001  # counting these is the point of the benchmark
            dt = perf() - t0
            if use_alarm:
                signal.setitimer(signal.ITIMER_REAL, 0)
            counts["crashes"] += 1
            if len(crash_examples) < 5:
                crash_examples.append(f"{type(err).__name__}: {err} on {data[:64].hex()}")
            dec = StreamDecoder(_parse_raw, max_errors_per_feed=1 << 30)
        if dt > hang_limit_s and items is not None:
            counts["hangs"] += 1  # returned, but too slowly
        decode_s += dt
        bytes_fed += len(data)
        max_feed = max(max_feed, dt)
        max_buffered = max(max_buffered, dec.buffered_bytes)
        return items

    def classify(items: list, m: Mutation) -> None:
        """Compare every good frame byte for byte with the originals sent so far."""
        for item in items:
            if isinstance(item, DecodeError):
                continue
            raw, frame = item
            if encode_frame(frame) != raw:
                counts["reencode_mismatch"] += 1
            if raw in sent:
                counts["good_unmodified"] += 1
            elif m.recrc_raw is not None and raw == m.recrc_raw:
                counts["recrc_accepted"] += 1
            else:
                counts["accepted_corrupt"] += 1

    try:
        for it in range(frames):
            i = rng.randrange(len(raws))
            m = mut.mutate(i)
            sent.add(raws[i])
            if m.other is not None:
                sent.add(raws[m.other])
            kinds[m.kind] = kinds.get(m.kind, 0) + 1
            by_version[str(raws[i][0])] += 1
            counts["recrc_frames"] += m.kind == "recrc"
            if rng.random() < 0.1 and len(m.wire) > 2:  # the bytes arrive in several reads
                counts["split_feeds"] += 1
                cut = sorted(rng.randrange(1, len(m.wire)) for _ in range(2))
                pieces = [m.wire[: cut[0]], m.wire[cut[0] : cut[1]], m.wire[cut[1] :]]
            else:
                pieces = [m.wire]
            items: list = []
            for piece in pieces:
                got = feed(piece)
                items += got or []
            classify(items, m)
            if it % 4 == 3:  # probe: a clean frame right after the mutated bytes must come out intact
                counts["probes"] += 1
                j = rng.randrange(len(raws))
                sent.add(raws[j])
                # a version-2 frame brings its own leading delimiter; a version-1 sender must have reset
                got = feed(wires[j] if raws[j][0] >= 2 else b"\x00" + wires[j]) or []
                if got and isinstance(got[-1], tuple) and got[-1][0] == raws[j]:
                    got.pop()  # the probe itself; anything before it came from the mutated bytes
                else:
                    counts["resync_failures"] += 1
                classify(got, m)
            if progress and it and it % 100_000 == 0:
                print(f"  {it} frames, {perf() - t_start:.0f} s", file=sys.stderr, flush=True)
    finally:
        if use_alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
    wall = perf() - t_start
    for ex in crash_examples:
        print("crash:", ex, file=sys.stderr)
    return {
        "frames": frames,
        **counts,
        "decode_mb_per_s": round(bytes_fed / decode_s / 1e6, 2) if decode_s else 0.0,
        "bytes_fed": bytes_fed,
        "decode_s": round(decode_s, 3),
        "wall_s": round(wall, 2),
        "max_feed_ms": round(max_feed * 1e3, 3),
        "hang_limit_s": hang_limit_s,
        "max_buffered_bytes": max_buffered,
        "buffer_limit_bytes": dec.max_encoded_bytes,
        "decoder_errors": {k.value: v for k, v in dec.stats.errors.items()},
        "mutations": dict(sorted(kinds.items())),
        "frames_by_version": by_version,
        "pool_frames_by_version": {v: sum(r[0] == int(v) for r in raws) for v in ("1", "2")},
        "seed": seed,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m firmware_protocol.fuzz", description="Fuzz benchmark of the stream decoder."
    )
    ap.add_argument("--frames", type=int, default=1_000_000, help="mutated frames to feed (default 1,000,000)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--hang-limit-s", type=float, default=1.0, help="a feed slower than this counts as a hang")
    ap.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = ap.parse_args(argv)
    if args.frames < 1 or args.hang_limit_s <= 0:
        ap.error("--frames must be >= 1 and --hang-limit-s > 0")
    print(f"firmware_protocol fuzz: {args.frames} mutated frames, seed {args.seed}, cobs {cobs_backend()}")
    result = run(args.frames, args.seed, args.hang_limit_s, progress=not args.quiet)
    default_block = build_pool(args.seed)[0]
    result["clean_decode_mb_per_s"] = round(clean_throughput(default_block, 2000), 2)
    result["clean_decode_mb_per_s_pure_python_cobs"] = round(
        clean_throughput(default_block, 50, cobs_module=_cobs_py), 2
    )
    result["cobs_backend"] = cobs_backend()
    result["python"] = platform.python_version()
    result["machine"] = f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.system()}"
    print(json.dumps(result))
    return 0 if result["crashes"] == result["hangs"] == result["accepted_corrupt"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
