"""Constants of the sensor frame format, version 1 (see PROTOCOL.md beside this file).

Everything here is a number taken from the specification; the C header
``c/fp_protocol.h`` repeats the same numbers and a test checks that both agree.
"""

from __future__ import annotations

import enum
import math
import struct

__all__ = [
    "PROTOCOL_VERSION",
    "FrameType",
    "Flag",
    "DERIVED_FLAGS",
    "Health",
    "StatusError",
    "COMMON_HEADER",
    "COMMON_HEADER_SIZE",
    "CRC_SIZE",
    "MIN_FRAME_BYTES",
    "MAX_FRAME_BYTES",
    "MAX_ENCODED_BYTES",
    "MAX_CHANNELS",
    "MAX_KEYPHASOR_EDGES",
    "ACCEL_HEADER",
    "ACCEL_FIXED_SIZE",
    "SUMMARY_HEADER",
    "SUMMARY_FIXED_SIZE",
    "SUMMARY_CHANNEL_SIZE",
    "STATUS_BODY",
    "STATUS_SIZE",
    "PHASE_STEPS",
    "DEFAULT_CHANNELS",
    "DEFAULT_SAMPLE_RATE_HZ",
    "DEFAULT_SAMPLES_PER_CHANNEL",
    "DEFAULT_MAX_SPEED_RAD_S",
    "accel_block_size",
    "summary_size",
    "cobs_max_encoded",
    "wire_size_max",
    "required_baud",
]

#: The only version this codec reads and writes.  Byte 0 of every frame.
PROTOCOL_VERSION = 1


class FrameType(enum.IntEnum):
    """Byte 1 of every frame."""

    ACCEL_BLOCK = 1
    SUMMARY_1X = 2
    STATUS = 3


class Flag(enum.IntFlag):
    """Bits of the u16 ``flags`` field (bytes 2-3).  Unknown bits are kept, never an error."""

    SPEED_VALID = 0x0001  # the speed field holds a measurement (rad/s); otherwise it is 0
    KEYPHASOR = 0x0002  # a once-per-revolution sensor is fitted: edges (block) / phase (summary) are valid
    CLIPPED = 0x0004  # at least one ADC sample in the (analysed) block was saturated
    TIME_SYNCED = 0x0008  # the sensor clock is disciplined to the host (PTP, sync frames, ...)


#: Bits that the codec sets from the frame's content (speed present, keyphasor present).
DERIVED_FLAGS = int(Flag.SPEED_VALID | Flag.KEYPHASOR)


class Health(enum.IntEnum):
    """Overall sensor health in a status frame."""

    OK = 0
    DEGRADED = 1  # measuring, but see error_bits (e.g. clock not synced)
    FAULT = 2  # the sensor's own data should not be trusted


class StatusError(enum.IntFlag):
    """Bits of the u16 ``error_bits`` field of a status frame.  Unknown bits are kept."""

    ADC_OVERRUN = 0x0001
    CLOCK_UNSYNCED = 0x0002
    KEYPHASOR_LOST = 0x0004
    OVER_TEMPERATURE = 0x0008
    SUPPLY_LOW = 0x0010
    CONFIG_ERROR = 0x0020
    SELF_TEST_FAILED = 0x0040
    TX_OVERFLOW = 0x0080  # the sensor dropped whole frames because its link was too slow


# All multi-byte fields are little-endian.  struct formats use "<" (no padding).
#: version u8, type u8, flags u16, length u32, seq u32, timestamp_us u64
COMMON_HEADER = struct.Struct("<BBHIIQ")
COMMON_HEADER_SIZE = COMMON_HEADER.size  # 20
CRC_SIZE = 4  # CRC-32 (zlib / IEEE 802.3), u32 LE, over every byte before it
MIN_FRAME_BYTES = COMMON_HEADER_SIZE + CRC_SIZE

#: Largest frame (before COBS) a receiver must accept; anything longer is "oversize".
MAX_FRAME_BYTES = 131072
MAX_CHANNELS = 8
MAX_KEYPHASOR_EDGES = 4096

#: accelerometer block, after the common header:
#: channels u8, reserved u8, n_edges u16, samples_per_channel u32, sample_rate_hz f32, speed_rad_s f32
ACCEL_HEADER = struct.Struct("<BBHIff")
ACCEL_FIXED_SIZE = COMMON_HEADER_SIZE + ACCEL_HEADER.size  # 36; then scale f32[C], edges u32[E], samples

#: 1X summary, after the common header: channels u8, reserved u8, reserved u16, speed_rad_s f32
SUMMARY_HEADER = struct.Struct("<BBHf")
SUMMARY_FIXED_SIZE = COMMON_HEADER_SIZE + SUMMARY_HEADER.size  # 28
SUMMARY_CHANNEL_SIZE = 8  # amplitude f32, phase u16 (2*pi/65536 rad), reserved u16
#: phase unit: one full turn is 65536 steps
PHASE_STEPS = 65536

#: status, after the common header:
#: health u8, reserved u8, error_bits u16, dropped_samples u32, fw_major u8, fw_minor u8, fw_patch u16
STATUS_BODY = struct.Struct("<BBHIBBH")
STATUS_SIZE = COMMON_HEADER_SIZE + STATUS_BODY.size + CRC_SIZE  # 36

# Defaults of the sensor node.  5120 Hz = 2.56 x 2 kHz bandwidth: the 1X line reaches
# 4000 rad/s / 2 pi = 637 Hz and 2X = 1273 Hz stays below Nyquist (2560 Hz).
DEFAULT_CHANNELS = 2
DEFAULT_SAMPLE_RATE_HZ = 5120.0
DEFAULT_SAMPLES_PER_CHANNEL = 4096
DEFAULT_MAX_SPEED_RAD_S = 4000.0


def accel_block_size(channels: int, samples_per_channel: int, n_edges: int) -> int:
    """Bytes of an accelerometer-block frame (header, scales, edges, samples, CRC)."""
    return ACCEL_FIXED_SIZE + 4 * channels + 4 * n_edges + 2 * channels * samples_per_channel + CRC_SIZE


def summary_size(channels: int) -> int:
    """Bytes of a 1X-summary frame."""
    return SUMMARY_FIXED_SIZE + SUMMARY_CHANNEL_SIZE * channels + CRC_SIZE


def cobs_max_encoded(n: int) -> int:
    """Worst-case COBS output for ``n`` input bytes, without the delimiter."""
    return n + max(1, math.ceil(n / 254))


#: Longest run of non-zero bytes a stream decoder buffers before it declares "oversize".
MAX_ENCODED_BYTES = cobs_max_encoded(MAX_FRAME_BYTES)


def wire_size_max(frame_bytes: int) -> int:
    """Worst-case bytes on the serial line for one frame: COBS output plus the 0x00 delimiter."""
    return cobs_max_encoded(frame_bytes) + 1


def required_baud(
    channels: int = DEFAULT_CHANNELS,
    samples_per_channel: int = DEFAULT_SAMPLES_PER_CHANNEL,
    sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ,
    frames_per_s: float | None = None,
    max_speed_rad_s: float = DEFAULT_MAX_SPEED_RAD_S,
    bits_per_byte: int = 10,
) -> float:
    """Serial bit rate (baud) needed to carry accelerometer blocks, worst case.

    ``frames_per_s`` defaults to continuous streaming (sample_rate / samples_per_channel).
    The keyphasor edge count is the most edges a block can hold at ``max_speed_rad_s``:
    floor(block duration / revolution period) + 1.  ``bits_per_byte`` = 10 for 8N1 (start + 8 data + stop).
    """
    if frames_per_s is None:
        frames_per_s = sample_rate_hz / samples_per_channel
    block_s = samples_per_channel / sample_rate_hz
    edges = min(MAX_KEYPHASOR_EDGES, math.floor(block_s * max_speed_rad_s / (2 * math.pi)) + 1)
    frame = accel_block_size(channels, samples_per_channel, edges)
    return wire_size_max(frame) * frames_per_s * bits_per_byte
