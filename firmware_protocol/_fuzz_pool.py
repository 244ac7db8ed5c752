"""The fuzz benchmark's pool: valid frames of both versions, every type, a range of sizes.

Built from a seeded numpy generator, so a seed gives the same pool (and the same counts).
"""

from __future__ import annotations

import numpy as np

from .codec import AnyFrame, encode_frame
from .device import ChannelInfo, DeviceInfo, Poll, RequestDeviceInfo, SetConfig, TimeSync
from .frames import AccelBlock, Status, Summary1X
from .spec import DEFAULT_SAMPLE_RATE_HZ, DEFAULT_SAMPLES_PER_CHANNEL, Axis, Flag, Health, Quantity, SensorType

__all__ = ["build_pool"]


def _version_kw(rng: np.random.Generator, version: int, c: int) -> dict:
    """Random version-2 header and per-channel fields (none for version 1)."""
    if version == 1:
        return dict(version=1)
    comp = rng.random(c) < 0.3
    return dict(
        version=2,
        boot_id=int(rng.integers(1, 2**32)),
        node=int(rng.integers(0, 255)),
        quantity=rng.integers(1, 4, c),
        group_delay_s=np.where(comp, 0.0, rng.uniform(0, 0.01, c)),
        delay_compensated=comp,
        clipped=rng.random(c) < 0.2,
        sensor_fault=np.where(rng.random(c) < 0.1, rng.integers(1, 4, c), 0),
    )


def _pool_frames(rng: np.random.Generator, version: int) -> list[AnyFrame]:
    out: list[AnyFrame] = []
    n = DEFAULT_SAMPLES_PER_CHANNEL
    for i in range(6):  # the default block: 2 ch x 4096 at 5120 Hz with keyphasor edges
        speed = float(rng.uniform(50.0, 4000.0))
        period_ns = 2e9 * np.pi / speed
        edges = np.arange(rng.uniform(0, period_ns), n / DEFAULT_SAMPLE_RATE_HZ * 1e9, period_ns).astype(np.uint32)
        samples = rng.normal(0, [800, 300], (n, 2)).astype(np.int16)
        kw = _version_kw(rng, version, 2)
        if version == 2:
            kw["samples_lost"] = int(rng.integers(0, 3))
        out.append(
            AccelBlock(i, 10**9 + i * 800_000, DEFAULT_SAMPLE_RATE_HZ, [0.00981, 0.0196], samples, speed, edges, **kw)
        )
    for i in range(10):  # small and odd blocks
        c, spc = int(rng.integers(1, 9)), int(rng.integers(1, 600))
        samples = rng.integers(-32768, 32768, (spc, c)).astype(np.int16)
        if i % 3 == 0:
            samples[: spc // 2] = 0  # zero runs: many COBS code bytes
        rate = float(rng.uniform(5000, 51200))
        span_ns = spc / rate * 1e9
        edges = None if i % 2 else np.sort(rng.choice(int(span_ns), int(rng.integers(0, 20)), replace=False))
        kw = _version_kw(rng, version, c)
        if version == 1:
            kw["flags"] = int(Flag.CLIPPED) if i % 5 == 0 else 0
        out.append(
            AccelBlock(
                int(rng.integers(0, 2**32)),
                int(rng.integers(0, 2**63)),
                rate,
                rng.uniform(1e-4, 1.0, c),
                samples,
                None if i % 4 == 1 else float(rng.uniform(0, 4000)),
                None if edges is None else edges.astype(np.uint32),
                **kw,
            )
        )
    for i in range(10):
        c = int(rng.integers(1, 9))
        kw = _version_kw(rng, version, c)
        if version == 2:
            kw |= dict(window_s=float(rng.uniform(0.1, 10)), revolutions=int(rng.integers(0, 500)))
            kw |= dict(quality_pct=rng.integers(0, 101, c), flags=int(rng.integers(0, 8)) << 4)
        out.append(
            Summary1X(
                i,
                int(rng.integers(0, 2**48)),
                rng.uniform(0, 50, c),
                rng.uniform(0, 6.28, c) if i % 2 else None,
                float(rng.uniform(0, 4000)) if i % 3 else None,
                **kw,
            )
        )
    for i in range(6):
        kw = {} if version == 1 else dict(boot_id=i + 1, node=i, channel_faults=i * 17 % 256)
        out.append(
            Status(
                i,
                int(rng.integers(0, 2**48)),
                Health(i % 3),
                int(rng.integers(0, 512)),
                int(rng.integers(0, 2**32)),
                (1, i, 7),
                int(Flag.TIME_SYNCED) * (i % 2),
                version=version,
                **kw,
            )
        )
    if version == 2:
        for i in range(3):
            chans = tuple(
                ChannelInfo(SensorType(k % 5), Quantity(k % 3 + 1), 0.01 * (k + 1), Axis(k % 3), 0.5 * k, f"S{k}", "DE")
                for k in range(1 + 3 * i)
            )
            out.append(DeviceInfo(i, 10**6 * i, f"NODE-{i}", (2, 0, i), chans, 5120.0, 4096, 60, boot_id=i + 1, node=i))
        out += [RequestDeviceInfo(1, 2), SetConfig(3, 4, 10240.0, 8192, node=5), TimeSync(5, 6, 1000, node=7)]
        out += [Poll(6, 7, 18_700, 4, node=3), Poll(7, 8, 51, 0, node=254)]
    return out


def build_pool(seed: int) -> list[bytes]:
    """Valid frames (raw, before COBS) of both versions covering every type and a range of sizes."""
    rng = np.random.default_rng(seed)
    return [encode_frame(f) for version in (2, 1) for f in _pool_frames(rng, version)]
