"""Argument checks shared by the frame dataclasses: integers, float32 values, read-only arrays.

Every check raises ``ValueError`` with a sentence that names the field; the decoder turns it
into ``MalformedFrame``.  Floats are rounded to float32 (their wire precision) here, so a
frame object holds exactly what goes on the wire.
"""

from __future__ import annotations

import functools
import math
import operator
from typing import Any

import numpy as np

__all__ = [
    "U16",
    "U32",
    "U64",
    "F32_MAX",
    "uint",
    "f32",
    "f32_in",
    "readonly",
    "channel_array",
    "text_field",
]

U16 = 0xFFFF
U32 = 0xFFFF_FFFF
U64 = 0xFFFF_FFFF_FFFF_FFFF
F32_MAX = float(np.finfo(np.float32).max)


def uint(name: str, value: Any, limit: int) -> int:
    """``value`` as an int in 0..limit."""
    try:
        v = operator.index(value)
    except TypeError as err:
        raise ValueError(f"{name} must be an integer, got {type(value).__name__}") from err
    if not 0 <= v <= limit:
        raise ValueError(f"{name}={v} is outside 0..{limit}")
    return v


def f32(name: str, value: Any, *, positive: bool = False) -> float:
    """``value`` rounded to float32; finite (and > 0 with ``positive``)."""
    try:
        v = float(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a number") from err
    # check before the cast: float32(1e39) would be inf, with a numpy overflow warning
    if not math.isfinite(v) or abs(v) > F32_MAX or (positive and v <= 0.0):
        raise ValueError(f"{name}={value!r} must be a finite float32" + (" > 0" if positive else ""))
    v = float(np.float32(v))
    if positive and v == 0.0:  # a positive value below float32's smallest subnormal
        raise ValueError(f"{name}={value!r} rounds to 0 in float32")
    return v


def f32_in(name: str, value: Any, lo: float, hi: float, unit: str) -> float:
    """``value`` rounded to float32 and inside the plausible range [lo, hi] (PROTOCOL.md 1.1)."""
    v = f32(name, value)
    if not lo <= v <= hi:
        raise ValueError(f"{name}={v!r} {unit} is outside the plausible range {lo:g}..{hi:g} {unit}")
    return v


def readonly(a: Any, dtype: np.dtype | type, name: str, ndim: int) -> np.ndarray:
    """``a`` as a read-only C-contiguous array of ``dtype``; no copy when it already is one."""
    arr = np.asarray(a)
    if arr.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    if arr.dtype != dtype or not arr.flags.c_contiguous or arr.flags.writeable:
        target = np.dtype(dtype)
        if arr.dtype == target:  # a view (e.g. a field of the decoded bytes) or a writeable array: copy only
            arr = np.array(arr, order="C")
            arr.flags.writeable = False
            return arr
        if arr.size and (arr.dtype.kind not in "iufb" or (target.kind != "f" and arr.dtype.kind == "f")):
            raise ValueError(f"{name} must be {target.name}, got {arr.dtype}")
        if target.kind in "iu" and arr.size:
            info = np.iinfo(target)
            if arr.min() < info.min or arr.max() > info.max:
                raise ValueError(f"{name} has values outside {target.name}")
        elif target.kind == "f" and arr.size and np.any(np.abs(arr) > np.finfo(target).max):  # would be inf
            raise ValueError(f"{name} has values outside {target.name}")
        arr = np.array(arr, dtype=target, order="C")  # a private copy the caller cannot change
        arr.flags.writeable = False
    return arr


@functools.lru_cache(maxsize=256)
def _constant(dtype: str, channels: int, value: Any) -> np.ndarray:
    """A shared read-only (channels,) array of ``value``: defaults cost no allocation per frame."""
    arr = np.full(channels, value, dtype=dtype)
    arr.flags.writeable = False
    return arr


def channel_array(a: Any, dtype: np.dtype | type, name: str, channels: int, default: Any) -> np.ndarray:
    """A read-only (channels,) array; ``None`` gives ``default`` on every channel."""
    if a is None:
        return _constant(np.dtype(dtype).str, channels, default)
    if np.ndim(a) == 0:  # one value for every channel; readonly() checks it fits the dtype
        a = np.full(channels, a)
    arr = readonly(a, dtype, name, 1)
    if arr.shape != (channels,):
        raise ValueError(f"{name} must have one value per channel ({channels}), got shape {arr.shape}")
    return arr


def text_field(name: str, value: Any, size: int) -> str:
    """A printable-ASCII string of at most ``size`` bytes (NUL-padded on the wire)."""
    if not isinstance(value, str):
        raise ValueError(f"{name} must be a str, got {type(value).__name__}")
    if len(value) > size or not all(0x20 <= ord(ch) <= 0x7E for ch in value):
        raise ValueError(f"{name}={value!r} must be at most {size} printable ASCII characters")
    return value
