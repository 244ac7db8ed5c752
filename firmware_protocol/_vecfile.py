"""The .vec text format of the test vectors: one frame's inputs as whitespace-separated tokens.

``key values...`` lines, read by both the Python generator and the C harness
(tests/firmware_protocol/fp_vector_check.c); floats as C99/Python hex literals so float32
values are exact; text fields as hex of their ASCII ("-" when empty).  A version-1 vector
has no ``version`` line (its files are frozen).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .codec import AnyFrame
from .device import ChannelInfo, DeviceInfo, Poll, RequestDeviceInfo, SetConfig, TimeSync
from .errors import ErrorKind
from .frames import AccelBlock, Status, Summary1X
from .spec import Health

__all__ = ["TYPES", "format_vec", "parse_vec"]

TYPES = {
    AccelBlock: "accel_block",
    Summary1X: "summary_1x",
    Status: "status",
    DeviceInfo: "device_info",
    RequestDeviceInfo: "request_device_info",
    SetConfig: "set_config",
    TimeSync: "time_sync",
    Poll: "poll",
}


def _f(x: float) -> str:
    return float(x).hex()


def _hex_text(t: str) -> str:
    return t.encode("ascii").hex() if t else "-"


def _arr(key: str, values: Any, fmt: Any = str) -> str:
    vals = list(values)
    return f"{key} {len(vals)} " + " ".join(fmt(v) for v in vals)


def _frame_lines(item: Any) -> list[str]:
    """The .vec lines of a frame's fields (after type, seq, timestamp, flags, node_id)."""
    lines: list[str] = []
    v2 = item.version >= 2
    if v2:
        lines += [f"boot_id {item.boot_id}", f"node {item.node}"]
    if isinstance(item, AccelBlock | Summary1X):
        if isinstance(item, AccelBlock):
            lines.append(f"sample_rate_hz {_f(item.sample_rate_hz)}")
        lines.append(f"speed_rad_s {'none' if item.speed_rad_s is None else _f(item.speed_rad_s)}")
        if isinstance(item, AccelBlock):
            lines.append(_arr("scale", item.scale, _f))
            e = item.keyphasor_ns
            lines.append("keyphasor_ns none" if e is None else f"keyphasor_ns {e.size}")
            if e is not None:
                lines += [" ".join(str(int(v)) for v in e[i : i + 8]) for i in range(0, e.size, 8)]
        else:
            lines.append(_arr("amplitude", item.amplitude, _f))
            steps = item.phase_steps
            lines.append("phase_steps none" if steps is None else _arr("phase_steps", steps))
        if v2:
            lines += [
                _arr("quantity", item.quantity),
                _arr("group_delay_s", item.group_delay_s, _f),
                _arr("delay_compensated", item.delay_compensated.astype(int)),
                _arr("clipped", item.clipped.astype(int)),
                _arr("sensor_fault", item.sensor_fault),
            ]
        if isinstance(item, AccelBlock):
            if v2:
                lines.append(f"samples_lost {item.samples_lost}")
            lines.append(f"samples {item.samples_per_channel} {item.channels}")
            flat = item.samples.reshape(-1)
            lines += [" ".join(str(int(v)) for v in flat[i : i + 16]) for i in range(0, flat.size, 16)]
        elif v2:
            lines += [f"window_s {_f(item.window_s)}", f"revolutions {item.revolutions}"]
            lines.append(_arr("quality_pct", item.quality_pct))
    elif isinstance(item, Status):
        lines += [
            f"health {int(item.health)}",
            f"error_bits 0x{item.error_bits:04x}",
            f"dropped_samples {item.dropped_samples}",
            "firmware_version " + " ".join(map(str, item.firmware_version)),
        ]
        if v2:
            lines.append(f"channel_faults {item.channel_faults}")
    elif isinstance(item, DeviceInfo):
        lines += [
            f"node_serial {_hex_text(item.node_serial)}",
            "firmware_version " + " ".join(map(str, item.firmware_version)),
            f"sample_rate_hz {_f(item.sample_rate_hz)}",
            f"samples_per_channel {item.samples_per_channel}",
            f"info_period_s {item.info_period_s}",
            f"channel_info {len(item.channels)}",
        ]
        for ch in item.channels:
            lines.append(
                f"{int(ch.sensor_type)} {int(ch.quantity)} {int(ch.axis)} {_f(ch.sensitivity_v_per_unit)} "
                f"{_f(ch.angle_rad)} {_hex_text(ch.sensor_serial)} {_hex_text(ch.location)}"
            )
    elif isinstance(item, SetConfig):
        lines += [f"sample_rate_hz {_f(item.sample_rate_hz)}", f"samples_per_channel {item.samples_per_channel}"]
    elif isinstance(item, TimeSync):
        lines.append(f"sync_period_ms {item.sync_period_ms}")
    elif isinstance(item, Poll):
        lines += [f"max_wire_bytes {item.max_wire_bytes}", f"max_frames {item.max_frames}"]
    return lines


def format_vec(name: str, item: AnyFrame | bytes, node_id: int | None, error: ErrorKind | None) -> str:
    """The .vec text of one vector (a version-1 vector has no ``version`` line)."""
    version = 2 if name.startswith("v2_") else getattr(item, "version", 1)
    lines = [
        f"# firmware_protocol test vector, protocol version {version}; floats are exact hex literals.",
        "# Regenerate: python -m firmware_protocol.testvectors --write",
        f"name {name}",
    ]
    if isinstance(item, bytes):
        lines += ["type invalid", f"expect_error {error.value if error else ''}", "end", ""]
        return "\n".join(lines)
    lines.append(f"type {TYPES[type(item)]}")
    if version >= 2:
        lines.append(f"version {version}")
    lines += [f"seq {item.seq}", f"timestamp_us {item.timestamp_us}", f"flags 0x{item.flags:04x}"]
    if node_id is not None:
        lines.append(f"node_id {node_id}")
    lines += _frame_lines(item)
    lines += ["end", ""]
    return "\n".join(lines)


_COUNTED = {
    "scale", "amplitude", "phase_steps", "keyphasor_ns", "quantity", "group_delay_s", "delay_compensated",
    "clipped", "sensor_fault", "quality_pct",
}  # fmt: skip


def _tokens(text: str) -> dict[str, list[str]]:
    toks = iter([t for line in text.splitlines() if not line.lstrip().startswith("#") for t in line.split()])
    kv: dict[str, list[str]] = {}
    try:
        for key in toks:
            if key == "end":
                break
            if key == "samples":
                n, c = int(next(toks)), int(next(toks))
                kv[key] = [str(n), str(c)] + [next(toks) for _ in range(n * c)]
            elif key in _COUNTED:
                first = next(toks)
                kv[key] = [first] + ([] if first == "none" else [next(toks) for _ in range(int(first))])
            elif key == "firmware_version":
                kv[key] = [next(toks) for _ in range(3)]
            elif key == "channel_info":
                first = next(toks)
                kv[key] = [first] + [next(toks) for _ in range(7 * int(first))]
            else:
                kv[key] = [next(toks)]
    except StopIteration as err:
        raise ValueError("vector text ends early") from err
    return kv


def _unhex_text(t: str) -> str:
    return "" if t == "-" else bytes.fromhex(t).decode("ascii")


def parse_vec(text: str) -> tuple[str, AnyFrame | None, int | None, ErrorKind | None]:
    """(name, frame, node_id, expected error) from .vec text; ValueError when malformed."""
    kv = _tokens(text)
    name, kind = kv["name"][0], kv["type"][0]
    if kind == "invalid":
        return name, None, None, ErrorKind(kv["expect_error"][0])

    def i(k: str) -> int:
        return int(kv[k][0], 0)

    def opt_f(k: str) -> float | None:
        return None if kv[k][0] == "none" else float.fromhex(kv[k][0])

    def arr(k: str, conv: Any = int) -> list[Any]:
        return [conv(v) for v in kv[k][1:]]

    version = i("version") if "version" in kv else 1
    node = int(kv["node_id"][0]) if "node_id" in kv else None
    head = dict(version=version)
    if version >= 2:
        head |= dict(boot_id=i("boot_id"), node=i("node"))
    chan: dict[str, Any] = {}
    if version >= 2 and "quantity" in kv:
        chan = dict(
            quantity=arr("quantity"),
            group_delay_s=arr("group_delay_s", float.fromhex),
            delay_compensated=[bool(v) for v in arr("delay_compensated")],
            clipped=[bool(v) for v in arr("clipped")],
            sensor_fault=arr("sensor_fault"),
        )
    fw = tuple(int(v) for v in kv.get("firmware_version", ["0", "0", "0"]))
    frame: AnyFrame
    if kind == "accel_block":
        n, c = int(kv["samples"][0]), int(kv["samples"][1])
        samples = np.array([int(v) for v in kv["samples"][2:]], dtype=np.int16).reshape(n, c)
        kp = None if kv["keyphasor_ns"][0] == "none" else np.array(arr("keyphasor_ns"), np.uint32)
        if version >= 2:
            chan["samples_lost"] = i("samples_lost")
        frame = AccelBlock(
            i("seq"), i("timestamp_us"), float.fromhex(kv["sample_rate_hz"][0]), arr("scale", float.fromhex),
            samples, opt_f("speed_rad_s"), kp, i("flags"), **head, **chan,
        )  # fmt: skip
    elif kind == "summary_1x":
        steps = None if kv["phase_steps"][0] == "none" else arr("phase_steps")
        if version >= 2:
            chan |= dict(
                window_s=float.fromhex(kv["window_s"][0]), revolutions=i("revolutions"), quality_pct=arr("quality_pct")
            )
        frame = Summary1X.from_phase_steps(
            i("seq"), i("timestamp_us"), arr("amplitude", float.fromhex), steps, opt_f("speed_rad_s"), i("flags"),
            **head, **chan,
        )  # fmt: skip
    elif kind == "status":
        extra = dict(channel_faults=i("channel_faults")) if version >= 2 else {}
        frame = Status(
            i("seq"), i("timestamp_us"), Health(i("health")), i("error_bits"), i("dropped_samples"),
            (fw[0], fw[1], fw[2]), i("flags"), **head, **extra,
        )  # fmt: skip
    elif kind == "device_info":
        raw = kv["channel_info"][1:]
        chans = tuple(
            ChannelInfo(
                int(raw[k]), int(raw[k + 1]), float.fromhex(raw[k + 3]), int(raw[k + 2]), float.fromhex(raw[k + 4]),
                _unhex_text(raw[k + 5]), _unhex_text(raw[k + 6]),
            )  # fmt: skip
            for k in range(0, len(raw), 7)
        )
        frame = DeviceInfo(
            i("seq"), i("timestamp_us"), _unhex_text(kv["node_serial"][0]), (fw[0], fw[1], fw[2]), chans,
            float.fromhex(kv["sample_rate_hz"][0]), i("samples_per_channel"), i("info_period_s"), i("flags"),
            boot_id=i("boot_id"), node=i("node"),
        )  # fmt: skip
    elif kind == "request_device_info":
        frame = RequestDeviceInfo(i("seq"), i("timestamp_us"), i("flags"), boot_id=i("boot_id"), node=i("node"))
    elif kind == "set_config":
        frame = SetConfig(
            i("seq"), i("timestamp_us"), float.fromhex(kv["sample_rate_hz"][0]), i("samples_per_channel"), i("flags"),
            boot_id=i("boot_id"), node=i("node"),
        )  # fmt: skip
    elif kind == "time_sync":
        frame = TimeSync(
            i("seq"), i("timestamp_us"), i("sync_period_ms"), i("flags"), boot_id=i("boot_id"), node=i("node")
        )
    elif kind == "poll":
        frame = Poll(
            i("seq"), i("timestamp_us"), i("max_wire_bytes"), i("max_frames"), i("flags"), boot_id=i("boot_id"),
            node=i("node"),
        )  # fmt: skip
    else:
        raise ValueError(f"unknown vector type {kind!r}")
    return name, frame, node, None
