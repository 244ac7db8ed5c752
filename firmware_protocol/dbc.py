"""The DBC description of the version-2 classic-CAN trains (PROTOCOL.md 5.3), for CAN tools.

    python -m firmware_protocol.dbc --write      # regenerate can/fp_classic_v2.dbc

One message per node (base + node, nodes 0..31) with the multiplexor ``mux`` in byte 0;
summary signals start with ``S_``, status signals with ``T_``.  Floats are IEEE-754 single
(``SIG_VALTYPE_ ... : 1``); phases are scaled to radians.  Pure text generation: the DBC
loads in cantools, Vector CANdb++, SavvyCAN and the like (a test loads it with cantools).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ._can_v2 import DEFAULT_BASE, MAX_NODE_ID, Mux, check_base
from .spec import MAX_CHANNELS, PHASE_STEPS

__all__ = ["DBC_PATH", "dbc_text", "main"]

DBC_PATH = Path(__file__).with_name("can") / "fp_classic_v2.dbc"

# (name, mux, start bit, length, signed/float, factor, unit); little-endian (Intel) everywhere
_FIXED: list[tuple[str, int, int, int, str, float, str]] = [
    ("S_seq", Mux.SUMMARY_HEAD, 16, 32, "u", 1, ""),
    ("S_flags", Mux.SUMMARY_HEAD, 48, 16, "u", 1, ""),
    ("S_timestamp_us", Mux.SUMMARY_TIME, 16, 48, "u", 1, "us"),
    ("S_boot_id", Mux.SUMMARY_BOOT, 16, 32, "u", 1, ""),
    ("S_revolutions", Mux.SUMMARY_BOOT, 48, 16, "u", 1, "rev"),
    ("S_speed_rad_s", Mux.SUMMARY_SPEED, 16, 32, "f", 1, "rad/s"),
    ("S_channels", Mux.SUMMARY_SPEED, 48, 8, "u", 1, ""),
    ("S_window_s", Mux.SUMMARY_WINDOW, 16, 32, "f", 1, "s"),
    ("T_seq", Mux.STATUS_HEAD, 16, 32, "u", 1, ""),
    ("T_error_bits", Mux.STATUS_HEAD, 48, 16, "u", 1, ""),
    ("T_timestamp_us", Mux.STATUS_TIME, 16, 48, "u", 1, "us"),
    ("T_boot_id", Mux.STATUS_BOOT, 16, 32, "u", 1, ""),
    ("T_flags", Mux.STATUS_BOOT, 48, 16, "u", 1, ""),
    ("T_health", Mux.STATUS_INFO, 16, 8, "u", 1, ""),
    ("T_channel_faults", Mux.STATUS_INFO, 24, 8, "u", 1, ""),
    ("T_fw_major", Mux.STATUS_INFO, 32, 8, "u", 1, ""),
    ("T_fw_minor", Mux.STATUS_INFO, 40, 8, "u", 1, ""),
    ("T_fw_patch", Mux.STATUS_INFO, 48, 16, "u", 1, ""),
    ("T_dropped_samples", Mux.STATUS_DROPPED, 16, 32, "u", 1, "samples"),
]


def _channel_signals(c: int) -> list[tuple[str, int, int, int, str, float, str]]:
    ch, info = Mux.SUMMARY_CHANNEL + c, Mux.SUMMARY_CHANNEL_INFO + c
    return [
        (f"S_phase_{c}", ch, 16, 16, "u", 2 * math.pi / PHASE_STEPS, "rad"),
        (f"S_amplitude_{c}", ch, 32, 32, "f", 1, "SI"),
        (f"S_group_delay_s_{c}", info, 16, 32, "f", 1, "s"),
        (f"S_quantity_{c}", info, 48, 2, "u", 1, ""),
        (f"S_clipped_{c}", info, 50, 1, "u", 1, ""),
        (f"S_delay_compensated_{c}", info, 51, 1, "u", 1, ""),
        (f"S_sensor_fault_{c}", info, 52, 4, "u", 1, ""),
        (f"S_quality_pct_{c}", info, 56, 8, "u", 1, "%"),
    ]


def _signals() -> list[tuple[str, int, int, int, str, float, str]]:
    out = list(_FIXED)
    for c in range(MAX_CHANNELS):
        out += _channel_signals(c)
    return sorted(out, key=lambda s: (s[1], s[2]))


def dbc_text(base: int = DEFAULT_BASE) -> str:
    """The DBC file for trains on ``base`` + node, nodes 0..31."""
    check_base(base)
    nodes = [f"FP_NODE_{n}" for n in range(MAX_NODE_ID + 1)]
    lines = ['VERSION "firmware_protocol 2"', "", "NS_ :", "", "BS_:", "", "BU_: HOST " + " ".join(nodes), ""]
    valtypes, comments = [], []
    sigs = _signals()
    for n in range(MAX_NODE_ID + 1):
        arb = base + n
        lines.append(f"BO_ {arb} FP_TRAIN_{n}: 8 FP_NODE_{n}")
        lines.append(' SG_ mux M : 0|8@1+ (1,0) [0|255] "" HOST')
        lines.append(' SG_ seq8 : 8|8@1+ (1,0) [0|255] "" HOST')
        for name, mux, start, length, kind, factor, unit in sigs:
            sign = "-" if kind == "f" else "+"
            hi = 0 if kind == "f" else (2**length - 1) * factor
            lines.append(f' SG_ {name} m{mux} : {start}|{length}@1{sign} ({factor!r},0) [0|{hi!r}] "{unit}" HOST')
            if kind == "f":
                valtypes.append(f"SIG_VALTYPE_ {arb} {name} : 1;")
        lines.append("")
        comments.append(f'CM_ BO_ {arb} "firmware_protocol v2 summary/status trains of node {n} (PROTOCOL.md 5.3)";')
    lines += comments + [""] + valtypes + [""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m firmware_protocol.dbc", description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help=f"write {DBC_PATH.name} beside the package")
    ap.add_argument("--base", type=lambda s: int(s, 0), default=DEFAULT_BASE, help="train ID of node 0 (0x680)")
    args = ap.parse_args(argv)
    text = dbc_text(args.base)
    if args.write:
        if args.base != DEFAULT_BASE:
            ap.error("--write writes the committed default file; print another base to stdout instead")
        DBC_PATH.parent.mkdir(exist_ok=True)
        DBC_PATH.write_text(text)
        print(DBC_PATH)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
