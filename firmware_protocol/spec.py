"""Constants of the sensor frame format, versions 1 and 2 (see PROTOCOL.md beside this file).

Everything here is a number taken from the specification; the C header
``c/fp_protocol.h`` repeats the same numbers and a test checks that both agree.
"""

from __future__ import annotations

import enum
import math
import struct

__all__ = [
    "PROTOCOL_VERSION",
    "SUPPORTED_VERSIONS",
    "FrameType",
    "HOST_FRAME_TYPES",
    "Flag",
    "DERIVED_FLAGS",
    "V2_CONVENTION_FLAGS",
    "Health",
    "StatusError",
    "Quantity",
    "ChannelFlag",
    "SensorFault",
    "SensorType",
    "Axis",
    "COMMON_HEADER",
    "COMMON_HEADER_SIZE",
    "COMMON_HEADER_V2",
    "COMMON_HEADER_V2_SIZE",
    "BROADCAST_NODE",
    "MAX_NODE_ADDRESS",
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
    "ACCEL_HEADER_V2",
    "ACCEL_FIXED_SIZE_V2",
    "ACCEL_CHANNEL_V2_SIZE",
    "SUMMARY_HEADER_V2",
    "SUMMARY_FIXED_SIZE_V2",
    "SUMMARY_CHANNEL_V2_SIZE",
    "STATUS_BODY_V2",
    "STATUS_SIZE_V2",
    "TEXT_FIELD_BYTES",
    "DEVICE_INFO_HEADER",
    "DEVICE_INFO_FIXED_SIZE",
    "DEVICE_INFO_CHANNEL",
    "DEVICE_INFO_CHANNEL_SIZE",
    "SET_CONFIG_BODY",
    "TIME_SYNC_BODY",
    "POLL_BODY",
    "SAMPLE_RATE_RANGE_HZ",
    "MAX_SPEED_RAD_S",
    "SCALE_RANGE",
    "MAX_AMPLITUDE",
    "MAX_GROUP_DELAY_S",
    "WINDOW_RANGE_S",
    "SENSITIVITY_RANGE",
    "MAX_EDGE_SPAN_NS",
    "MAX_QUALITY_PCT",
    "DEFAULT_CHANNELS",
    "DEFAULT_SAMPLE_RATE_HZ",
    "DEFAULT_SAMPLES_PER_CHANNEL",
    "DEFAULT_MAX_SPEED_RAD_S",
    "accel_block_size",
    "summary_size",
    "device_info_size",
    "cobs_max_encoded",
    "wire_size_max",
    "required_baud",
]

#: The version this codec writes by default.  Byte 0 of every frame.
PROTOCOL_VERSION = 2
#: Versions this codec reads (and can write): a deployed version-1 node keeps working.
SUPPORTED_VERSIONS = (1, 2)


class FrameType(enum.IntEnum):
    """Byte 1 of every frame.  Types >= 0x80 travel host -> node (version 2 only)."""

    ACCEL_BLOCK = 1
    SUMMARY_1X = 2
    STATUS = 3
    DEVICE_INFO = 4  # version 2
    REQUEST_DEVICE_INFO = 0x81  # host -> node, version 2
    SET_CONFIG = 0x82  # host -> node, version 2
    TIME_SYNC = 0x83  # host -> node, version 2
    POLL = 0x84  # host -> node, version 2 revision 2.1 (half-duplex RS-485 medium access)


#: Frame types a host sends to a node.
HOST_FRAME_TYPES = frozenset({FrameType.REQUEST_DEVICE_INFO, FrameType.SET_CONFIG, FrameType.TIME_SYNC, FrameType.POLL})


class Flag(enum.IntFlag):
    """Bits of the u16 ``flags`` field (bytes 2-3).  Unknown bits are kept, never an error."""

    SPEED_VALID = 0x0001  # the speed field holds a measurement (rad/s); otherwise it is 0
    KEYPHASOR = 0x0002  # a once-per-revolution sensor is fitted: edges (block) / phase (summary) are valid
    CLIPPED = 0x0004  # at least one ADC sample in the (analysed) block was saturated
    TIME_SYNCED = 0x0008  # the sensor clock is disciplined to the host (PROTOCOL.md 5.4)
    # version 2: the phase convention (PROTOCOL.md 3.5); all clear = the canonical one
    PHASE_LEAD = 0x0010  # phase counts the lead of the 1X peak before the edge (clear: the lag after it)
    KP_FALLING_EDGE = 0x0020  # keyphasor times are falling edges (clear: rising edges)
    REVERSE_ROTATION = 0x0040  # the rotor turns against the machine's reference direction
    # revision 2.1: the node is in polled mode (half-duplex line, PROTOCOL.md 5.1.1); it talks only when polled
    POLLED = 0x0080


#: Bits that the codec sets from the frame's content (speed present, keyphasor present).
DERIVED_FLAGS = int(Flag.SPEED_VALID | Flag.KEYPHASOR)
#: Flag bits that carry the phase convention in version 2 (in version 1 they are unassigned).
V2_CONVENTION_FLAGS = int(Flag.PHASE_LEAD | Flag.KP_FALLING_EDGE | Flag.REVERSE_ROTATION)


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
    SENSOR_FAULT = 0x0100  # version 2: a channel's sensor is faulted (see channel_faults)


class Quantity(enum.IntEnum):
    """What a channel measures (version 2), and so the SI unit of its scale and amplitude."""

    ACCELERATION = 1  # m/s^2
    VELOCITY = 2  # m/s
    DISPLACEMENT = 3  # m (proximity probes)


class ChannelFlag(enum.IntFlag):
    """Bits of a channel's u8 ``channel_flags`` (version 2).  Other bits are reserved (0)."""

    CLIPPED = 0x01  # an ADC sample of this channel saturated in the (analysed) block
    DELAY_COMPENSATED = 0x02  # the node removed this channel's group delay before timestamping


class SensorFault(enum.IntEnum):
    """A channel's u8 sensor fault code (version 2); 4..15 reserved for later versions."""

    NONE = 0
    OPEN = 1  # IEPE bias high / probe cable open
    SHORT = 2  # IEPE bias low / cable shorted
    OTHER = 3  # out of range or self-test failure without a more precise code


class SensorType(enum.IntEnum):
    """Kind of sensor on a channel (device-info frame, version 2)."""

    UNKNOWN = 0
    IEPE_ACCELEROMETER = 1
    MEMS_ACCELEROMETER = 2
    VELOCITY_SENSOR = 3
    PROXIMITY_PROBE = 4  # eddy-current displacement probe


class Axis(enum.IntEnum):
    """Sensing direction of a channel (device-info frame, version 2)."""

    UNKNOWN = 0
    RADIAL = 1  # in the plane normal to the shaft, at angle_rad
    AXIAL = 2  # along the shaft


# All multi-byte fields are little-endian.  struct formats use "<" (no padding).
#: version u8, type u8, flags u16, length u32, seq u32, timestamp_us u64
COMMON_HEADER = struct.Struct("<BBHIIQ")
COMMON_HEADER_SIZE = COMMON_HEADER.size  # 20
CRC_SIZE = 4  # CRC-32 (zlib / IEEE 802.3), u32 LE, over every byte before it
MIN_FRAME_BYTES = COMMON_HEADER_SIZE + CRC_SIZE
#: version 2 adds: boot_id u32, node u8, reserved u8, reserved u16 (28 bytes in all)
COMMON_HEADER_V2 = struct.Struct("<BBHIIQIBBH")
COMMON_HEADER_V2_SIZE = COMMON_HEADER_V2.size  # 28
#: node address (serial multi-drop, version 2): 0..254; 255 addresses every node (host -> node only)
MAX_NODE_ADDRESS = 254
BROADCAST_NODE = 255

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

# ---- version 2 bodies (after the 28-byte header) -------------------------------------------
#: block: channels u8, reserved u8, n_edges u16, samples_per_channel u32, sample_rate_hz f32,
#: speed_rad_s f32, samples_lost u32; then per channel ACCEL_CHANNEL_V2, edges u32[E], samples
ACCEL_HEADER_V2 = struct.Struct("<BBHIffI")
ACCEL_FIXED_SIZE_V2 = COMMON_HEADER_V2_SIZE + ACCEL_HEADER_V2.size  # 48
ACCEL_CHANNEL_V2_SIZE = 12  # scale f32, group_delay_s f32, quantity u8, channel_flags u8, fault u8, reserved u8
#: summary: channels u8, reserved u8, revolutions u16, speed_rad_s f32, window_s f32; then SUMMARY_CHANNEL_V2
SUMMARY_HEADER_V2 = struct.Struct("<BBHff")
SUMMARY_FIXED_SIZE_V2 = COMMON_HEADER_V2_SIZE + SUMMARY_HEADER_V2.size  # 40
#: amplitude f32, group_delay_s f32, phase u16, quantity u8, channel_flags u8, fault u8, quality_pct u8, reserved u16
SUMMARY_CHANNEL_V2_SIZE = 16
#: status: health u8, reserved u8, error_bits u16, dropped_samples u32, fw_major u8, fw_minor u8,
#: fw_patch u16, channel_faults u8, reserved u8, reserved u16
STATUS_BODY_V2 = struct.Struct("<BBHIBBHBBH")
STATUS_SIZE_V2 = COMMON_HEADER_V2_SIZE + STATUS_BODY_V2.size + CRC_SIZE  # 48
#: text fields (serial numbers, labels): printable ASCII, NUL-padded to this many bytes
TEXT_FIELD_BYTES = 16
#: device info: channels u8, reserved u8, reserved u16, node_serial char[16], fw_major u8, fw_minor u8,
#: fw_patch u16, sample_rate_hz f32, samples_per_channel u32, info_period_s u16, reserved u16
DEVICE_INFO_HEADER = struct.Struct("<BBH16sBBHfIHH")
DEVICE_INFO_FIXED_SIZE = COMMON_HEADER_V2_SIZE + DEVICE_INFO_HEADER.size  # 64
#: per channel: sensor_type u8, quantity u8, axis u8, reserved u8, sensitivity_v_per_unit f32,
#: angle_rad f32, sensor_serial char[16], location char[16]
DEVICE_INFO_CHANNEL = struct.Struct("<BBBBff16s16s")
DEVICE_INFO_CHANNEL_SIZE = DEVICE_INFO_CHANNEL.size  # 44
#: set-config (host -> node): sample_rate_hz f32, samples_per_channel u32
SET_CONFIG_BODY = struct.Struct("<fI")
#: time-sync (host -> node): sync_period_ms u32, reserved u32 (the host time is the header's timestamp_us)
TIME_SYNC_BODY = struct.Struct("<II")
#: poll (host -> node, revision 2.1): max_wire_bytes u32 (the whole reply on the line, closing status
#: included), max_frames u16 (frames before the closing status), reserved u16
POLL_BODY = struct.Struct("<IHH")

# ---- plausible ranges (PROTOCOL.md 1.1): finite values outside them are refused ---------------
SAMPLE_RATE_RANGE_HZ = (1.0, 1_000_000.0)
#: |speed|, rad/s (477,000 rpm): beyond any machine this product watches
MAX_SPEED_RAD_S = 50_000.0
#: scale, SI unit of the channel's quantity per count: 32768 counts x 1000 stays finite in float32
SCALE_RANGE = (1e-12, 1e3)
#: 1X amplitude, SI unit of the quantity, peak
MAX_AMPLITUDE = 1e7
MAX_GROUP_DELAY_S = 1.0
WINDOW_RANGE_S = (1e-3, 3600.0)
#: sensor sensitivity, volts per SI unit (an IEPE 100 mV/g is 0.0102 V/(m/s^2), a probe 7.87 V/mm is 7870 V/m)
SENSITIVITY_RANGE = (1e-9, 1e9)
#: keyphasor edges are u32 ns after timestamp_us: a block with edges spans at most this long
MAX_EDGE_SPAN_NS = 2**32 - 1
MAX_QUALITY_PCT = 100

# Defaults of the sensor node.  5120 Hz = 2.56 x 2 kHz bandwidth: the 1X line reaches
# 4000 rad/s / 2 pi = 637 Hz and 2X = 1273 Hz stays below Nyquist (2560 Hz).
DEFAULT_CHANNELS = 2
DEFAULT_SAMPLE_RATE_HZ = 5120.0
DEFAULT_SAMPLES_PER_CHANNEL = 4096
DEFAULT_MAX_SPEED_RAD_S = 4000.0


def accel_block_size(channels: int, samples_per_channel: int, n_edges: int, version: int = PROTOCOL_VERSION) -> int:
    """Bytes of an accelerometer-block frame (header, channel records, edges, samples, CRC)."""
    if version == 1:
        return ACCEL_FIXED_SIZE + 4 * channels + 4 * n_edges + 2 * channels * samples_per_channel + CRC_SIZE
    return (
        ACCEL_FIXED_SIZE_V2 + ACCEL_CHANNEL_V2_SIZE * channels + 4 * n_edges + 2 * channels * samples_per_channel
    ) + CRC_SIZE


def summary_size(channels: int, version: int = PROTOCOL_VERSION) -> int:
    """Bytes of a 1X-summary frame."""
    if version == 1:
        return SUMMARY_FIXED_SIZE + SUMMARY_CHANNEL_SIZE * channels + CRC_SIZE
    return SUMMARY_FIXED_SIZE_V2 + SUMMARY_CHANNEL_V2_SIZE * channels + CRC_SIZE


def device_info_size(channels: int) -> int:
    """Bytes of a device-info frame (version 2)."""
    return DEVICE_INFO_FIXED_SIZE + DEVICE_INFO_CHANNEL_SIZE * channels + CRC_SIZE


def cobs_max_encoded(n: int) -> int:
    """Worst-case COBS output for ``n`` input bytes, without the delimiter."""
    return n + max(1, math.ceil(n / 254))


#: Longest run of non-zero bytes a stream decoder buffers before it declares "oversize".
MAX_ENCODED_BYTES = cobs_max_encoded(MAX_FRAME_BYTES)


def wire_size_max(frame_bytes: int, version: int = PROTOCOL_VERSION) -> int:
    """Worst-case bytes on the serial line for one frame: COBS output plus the delimiters
    (one after the frame; from version 2 also one before it)."""
    return cobs_max_encoded(frame_bytes) + (2 if version >= 2 else 1)


def required_baud(
    channels: int = DEFAULT_CHANNELS,
    samples_per_channel: int = DEFAULT_SAMPLES_PER_CHANNEL,
    sample_rate_hz: float = DEFAULT_SAMPLE_RATE_HZ,
    frames_per_s: float | None = None,
    max_speed_rad_s: float = DEFAULT_MAX_SPEED_RAD_S,
    bits_per_byte: int = 10,
    version: int = PROTOCOL_VERSION,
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
    frame = accel_block_size(channels, samples_per_channel, edges, version)
    return wire_size_max(frame, version) * frames_per_s * bits_per_byte
