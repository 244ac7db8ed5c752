"""Smoke test of the fuzz benchmark (the 1M-frame run is a manual command; see docs/protocol.md)."""

from __future__ import annotations

import json

import firmware_protocol.fuzz as fuzz
from firmware_protocol.codec import decode_frame


def test_fuzz_smoke_finds_no_crash_hang_or_false_accept() -> None:
    r = fuzz.run(3000, seed=3, progress=False)
    assert r["frames"] == 3000
    assert r["crashes"] == r["hangs"] == r["accepted_corrupt"] == 0
    assert r["resync_failures"] == 0 and r["reencode_mismatch"] == 0
    assert r["probes"] == 750 and r["max_buffered_bytes"] <= r["buffer_limit_bytes"]
    assert set(r["mutations"]) >= set(fuzz.Mutator.CHANNEL) | {"recrc"}
    assert all(v > 0 for k, v in r["decoder_errors"].items() if k != "oversize")
    assert r["decode_mb_per_s"] > 0
    assert r["frames_by_version"]["1"] > 0 and r["frames_by_version"]["2"] > 0  # both versions are fuzzed
    assert sum(r["frames_by_version"].values()) == 3000


def test_accepted_corrupt_is_a_real_count(monkeypatch) -> None:
    """A decoder that skips the CRC check must be caught accepting corrupt frames."""
    import struct
    import zlib

    def no_crc(raw: bytes):
        if len(raw) >= 8:  # re-stamp the CRC, i.e. decode as if it were never checked
            raw = raw[:-4] + struct.pack("<I", zlib.crc32(raw[:-4]))
        return raw, decode_frame(raw)

    monkeypatch.setattr(fuzz, "_parse_raw", no_crc)
    r = fuzz.run(1500, seed=4, progress=False)
    assert r["accepted_corrupt"] > 0


def test_cli_last_line_is_json(capsys) -> None:
    assert fuzz.main(["--frames", "200", "--quiet"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    result = json.loads(last)
    for key in ("frames", "crashes", "hangs", "accepted_corrupt", "decode_mb_per_s", "cobs_backend"):
        assert key in result


def test_a_decoder_that_never_returns_counts_as_hang(monkeypatch) -> None:
    def forever(raw: bytes):
        while True:
            pass

    monkeypatch.setattr(fuzz, "_parse_raw", forever)
    r = fuzz.run(8, seed=5, hang_limit_s=0.05, progress=False)
    assert r["hangs"] >= 2 and r["crashes"] == 0  # at least the two probes; the watchdog broke the loops
