"""The three frame types as small frozen dataclasses.

Construction validates every field (``ValueError`` on a bad argument) and rounds floats to
their wire precision (float32), so a frame object always holds exactly what goes on the
wire and ``decode(encode(f)) == f``.  Arrays are read-only.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .spec import (
    DERIVED_FLAGS,
    MAX_CHANNELS,
    MAX_FRAME_BYTES,
    MAX_KEYPHASOR_EDGES,
    PHASE_STEPS,
    Health,
    accel_block_size,
)

__all__ = ["AccelBlock", "Summary1X", "Status", "Frame"]

_U16 = 0xFFFF
_U32 = 0xFFFF_FFFF
_U64 = 0xFFFF_FFFF_FFFF_FFFF
_PHASE_STEP_RAD = 2.0 * math.pi / PHASE_STEPS
_F32_MAX = float(np.finfo(np.float32).max)


def _uint(name: str, value: Any, limit: int) -> int:
    try:
        v = operator.index(value)
    except TypeError as err:
        raise ValueError(f"{name} must be an integer, got {type(value).__name__}") from err
    if not 0 <= v <= limit:
        raise ValueError(f"{name}={v} is outside 0..{limit}")
    return v


def _f32(name: str, value: Any, *, positive: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a number") from err
    # check before the cast: float32(1e39) would be inf, with a numpy overflow warning
    if not math.isfinite(v) or abs(v) > _F32_MAX or (positive and v <= 0.0):
        raise ValueError(f"{name}={value!r} must be a finite float32" + (" > 0" if positive else ""))
    v = float(np.float32(v))
    if positive and v == 0.0:  # a positive value below float32's smallest subnormal
        raise ValueError(f"{name}={value!r} rounds to 0 in float32")
    return v


def _readonly(a: np.ndarray, dtype: np.dtype | type, name: str, ndim: int) -> np.ndarray:
    """``a`` as a read-only C-contiguous array of ``dtype``; no copy when it already is one."""
    arr = np.asarray(a)
    if arr.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    if arr.dtype != dtype or not arr.flags.c_contiguous or arr.flags.writeable:
        if arr.size and (arr.dtype.kind not in "iuf" or (np.dtype(dtype).kind != "f" and arr.dtype.kind == "f")):
            raise ValueError(f"{name} must be {np.dtype(dtype).name}, got {arr.dtype}")
        if np.dtype(dtype).kind in "iu" and arr.size:
            info = np.iinfo(dtype)
            if arr.min() < info.min or arr.max() > info.max:
                raise ValueError(f"{name} has values outside {np.dtype(dtype).name}")
        elif arr.size and np.any(np.abs(arr) > np.finfo(dtype).max):  # would overflow to inf
            raise ValueError(f"{name} has values outside {np.dtype(dtype).name}")
        arr = np.array(arr, dtype=dtype, order="C")  # a private copy the caller cannot change
        arr.flags.writeable = False
    return arr


def _frame_flags(flags: Any) -> int:
    v = _uint("flags", flags, _U16)
    if v & DERIVED_FLAGS:
        raise ValueError("SPEED_VALID/KEYPHASOR are set from speed_rad_s/keyphasor; do not pass them in flags")
    return v


class _FrameEq:
    """Field-wise equality that understands numpy arrays (dataclass eq does not)."""

    __hash__ = None  # type: ignore[assignment]  # mutable-looking contents; frames are not dict keys

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for f in fields(self):  # type: ignore[arg-type]
            if not f.compare:
                continue
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if a is None or b is None or a.shape != b.shape or not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True


@dataclass(frozen=True, eq=False)
class AccelBlock(_FrameEq):
    """A block of raw accelerometer samples (frame type 1)."""

    seq: int
    """u32 counter of blocks sent by this sensor; +1 per block, wraps at 2**32."""
    timestamp_us: int
    """u64 sensor clock at the first sample, microseconds."""
    sample_rate_hz: float
    """Samples per second per channel, Hz (float32 on the wire)."""
    scale: np.ndarray
    """(channels,) float32, m/s^2 per count: acceleration = samples * scale."""
    samples: np.ndarray
    """(samples_per_channel, channels) int16 counts (interleaved on the wire)."""
    speed_rad_s: float | None = None
    """Rotor speed averaged over the block, rad/s; None when the sensor has no speed."""
    keyphasor_ns: np.ndarray | None = None
    """(edges,) uint32, keyphasor (once-per-revolution) edge times in nanoseconds after
    timestamp_us, strictly increasing; None when no keyphasor is fitted, empty when fitted
    but no edge fell inside the block."""
    flags: int = 0
    """Other Flag bits (CLIPPED, TIME_SYNCED, unknown ones); SPEED_VALID/KEYPHASOR are implied."""

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "seq", _uint("seq", self.seq, _U32))
        set_(self, "timestamp_us", _uint("timestamp_us", self.timestamp_us, _U64))
        set_(self, "sample_rate_hz", _f32("sample_rate_hz", self.sample_rate_hz, positive=True))
        samples = _readonly(self.samples, np.int16, "samples", 2)
        n, channels = samples.shape
        if not 1 <= channels <= MAX_CHANNELS or n < 1:
            raise ValueError(f"samples shape {samples.shape}: need >= 1 sample and 1..{MAX_CHANNELS} channels")
        set_(self, "samples", samples)
        scale = _readonly(self.scale, np.float32, "scale", 1)
        if scale.shape != (channels,) or not np.all(np.isfinite(scale)) or not np.all(scale > 0):
            raise ValueError(f"scale must be ({channels},) finite and > 0, got {scale!r}")
        set_(self, "scale", scale)
        if self.speed_rad_s is not None:
            set_(self, "speed_rad_s", _f32("speed_rad_s", self.speed_rad_s))
        edges = self.keyphasor_ns
        if edges is not None:
            edges = _readonly(edges, np.uint32, "keyphasor_ns", 1)
            if edges.size > MAX_KEYPHASOR_EDGES:
                raise ValueError(f"{edges.size} keyphasor edges > {MAX_KEYPHASOR_EDGES}")
            if edges.size > 1 and not np.all(edges[1:] > edges[:-1]):
                raise ValueError("keyphasor_ns must be strictly increasing")
            set_(self, "keyphasor_ns", edges)
        set_(self, "flags", _frame_flags(self.flags))
        size = accel_block_size(channels, n, 0 if edges is None else edges.size)
        if size > MAX_FRAME_BYTES:
            raise ValueError(f"block of {size} bytes exceeds MAX_FRAME_BYTES={MAX_FRAME_BYTES}")

    @property
    def channels(self) -> int:
        return int(self.samples.shape[1])

    @property
    def samples_per_channel(self) -> int:
        return int(self.samples.shape[0])

    @property
    def duration_s(self) -> float:
        """Block length, seconds."""
        return self.samples_per_channel / self.sample_rate_hz

    def acceleration(self) -> np.ndarray:
        """(samples_per_channel, channels) float32 acceleration, m/s^2."""
        return self.samples.astype(np.float32) * self.scale


@dataclass(frozen=True, eq=False)
class Summary1X(_FrameEq):
    """Per-channel 1X (synchronous) amplitude and phase plus speed (frame type 2)."""

    seq: int
    """u32 counter of summaries sent by this sensor; wraps at 2**32."""
    timestamp_us: int
    """u64 sensor clock at the start of the analysed window, microseconds."""
    amplitude: np.ndarray
    """(channels,) float32, peak amplitude of the 1X component, m/s^2 (>= 0)."""
    phase_rad: np.ndarray | None = None
    """(channels,) float64, phase of the 1X component relative to the keyphasor edge,
    radians in [0, 2 pi), quantised to 2 pi / 65536; None without a keyphasor."""
    speed_rad_s: float | None = None
    """Rotor speed over the window, rad/s; None when unknown."""
    flags: int = 0
    """Other Flag bits; SPEED_VALID/KEYPHASOR are implied."""
    _phase_steps: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "seq", _uint("seq", self.seq, _U32))
        set_(self, "timestamp_us", _uint("timestamp_us", self.timestamp_us, _U64))
        amp = _readonly(self.amplitude, np.float32, "amplitude", 1)
        if not 1 <= amp.size <= MAX_CHANNELS or not np.all(np.isfinite(amp)) or np.any(amp < 0):
            raise ValueError(f"amplitude must have 1..{MAX_CHANNELS} finite values >= 0, got {amp!r}")
        set_(self, "amplitude", amp)
        if self.phase_rad is not None:
            phase = np.asarray(self.phase_rad, dtype=np.float64)
            if phase.shape != amp.shape or not np.all(np.isfinite(phase)):
                raise ValueError(f"phase_rad must be {amp.shape} finite radians")
            steps = np.rint(np.mod(phase, 2.0 * math.pi) / _PHASE_STEP_RAD).astype(np.int64) % PHASE_STEPS
            steps = steps.astype(np.uint16)
            steps.flags.writeable = False
            quantised = steps * _PHASE_STEP_RAD
            quantised.flags.writeable = False
            set_(self, "_phase_steps", steps)
            set_(self, "phase_rad", quantised)
        if self.speed_rad_s is not None:
            set_(self, "speed_rad_s", _f32("speed_rad_s", self.speed_rad_s))
        set_(self, "flags", _frame_flags(self.flags))

    @classmethod
    def from_phase_steps(
        cls,
        seq: int,
        timestamp_us: int,
        amplitude: np.ndarray,
        phase_steps: np.ndarray | None,
        speed_rad_s: float | None = None,
        flags: int = 0,
    ) -> Summary1X:
        """Build from the wire's u16 phase steps (2 pi / 65536 rad each)."""
        phase = None
        if phase_steps is not None:
            steps = np.asarray(phase_steps)
            if steps.size and (steps.dtype.kind not in "iu" or steps.min() < 0 or steps.max() >= PHASE_STEPS):
                raise ValueError(f"phase_steps must be integers in 0..{PHASE_STEPS - 1}")
            phase = steps.astype(np.float64) * _PHASE_STEP_RAD
        return cls(seq, timestamp_us, amplitude, phase, speed_rad_s, flags)

    @property
    def channels(self) -> int:
        return int(self.amplitude.size)

    @property
    def phase_steps(self) -> np.ndarray | None:
        """(channels,) uint16 phase in wire units (2 pi / 65536 rad), or None."""
        return self._phase_steps


@dataclass(frozen=True, eq=False)
class Status(_FrameEq):
    """Heartbeat: sensor health, dropped-sample counter, firmware version (frame type 3)."""

    seq: int
    """u32 counter of status frames sent by this sensor; wraps at 2**32."""
    timestamp_us: int
    """u64 sensor clock when the status was taken, microseconds."""
    health: Health
    """Overall health."""
    error_bits: int = 0
    """u16 StatusError bits (unknown bits kept)."""
    dropped_samples: int = 0
    """u32 samples lost since boot (ADC overrun, buffer full), cumulative, wraps at 2**32."""
    firmware_version: tuple[int, int, int] = (0, 0, 0)
    """(major u8, minor u8, patch u16)."""
    flags: int = 0
    """All u16 Flag bits as sent (TIME_SYNCED is the one that matters here)."""

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "seq", _uint("seq", self.seq, _U32))
        set_(self, "timestamp_us", _uint("timestamp_us", self.timestamp_us, _U64))
        try:
            set_(self, "health", Health(self.health))
        except ValueError as err:
            raise ValueError(f"health={self.health!r} is not a Health value") from err
        set_(self, "error_bits", _uint("error_bits", self.error_bits, _U16))
        set_(self, "dropped_samples", _uint("dropped_samples", self.dropped_samples, _U32))
        try:
            major, minor, patch = self.firmware_version
        except (TypeError, ValueError) as err:
            raise ValueError("firmware_version must be (major, minor, patch)") from err
        set_(
            self,
            "firmware_version",
            (_uint("fw major", major, 0xFF), _uint("fw minor", minor, 0xFF), _uint("fw patch", patch, _U16)),
        )
        set_(self, "flags", _uint("flags", self.flags, _U16))


Frame = AccelBlock | Summary1X | Status
