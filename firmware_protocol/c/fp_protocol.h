/*
 * fp_protocol.h - sensor frame format, protocol version 2 (and version 1): header-only C99.
 *
 * The specification is firmware_protocol/PROTOCOL.md; the shared test vectors in
 * firmware_protocol/vectors/ are the reference bytes (tests compile this header at -O0, -O1
 * with sanitizers, -O2 and -Os with -Wall -Wextra -Werror and compare).
 *
 * - No dynamic allocation, no global state, no libc beyond <stdint.h>/<stddef.h>/<string.h>.
 * - Byte order is written explicitly (works on big- and little-endian MCUs).
 * - float must be IEEE-754 binary32 (checked at compile time by size); double must be able
 *   to hold N * 1e9 exactly enough for the keyphasor check (IEEE binary64; on MCUs where
 *   double is 32 bits, define FP_NO_DOUBLE_CHECKS and check edges yourself); size_t must be
 *   at least 32 bits for blocks (every 32-bit MCU).
 * - CRC-32 is the zlib/IEEE 802.3 one (reflected poly 0xEDB88320, init and xorout
 *   0xFFFFFFFF).  The built-in version uses a 16-entry table (64 bytes of flash).  To use a
 *   hardware CRC unit, define FP_CRC32_UPDATE(state, data, len) before including this file;
 *   it must return the updated *register* (no final xor) of that same reflected CRC.
 *
 * Encoders return the number of bytes written, or 0 when an argument is invalid or the
 * output buffer is too small (nothing useful is written then): always check the result.
 * Version 2 is written by the unsuffixed functions; *_v1 write version 1 (the same
 * structures; their version-2 fields are ignored).
 *
 * Typical serial use (block streamed from DMA halves, no frame-sized buffer):
 *     fp_cobs_stream_t cs; fp_accel_stream_t as; size_t k;
 *     uint8_t hdr[FP_ACCEL_FIXED_SIZE + FP_ACCEL_CHANNEL_SIZE * 8 + 4 * MAX_EDGES], tmp[512];
 *     if ((k = fp_accel_begin(&as, &block, hdr, sizeof hdr)) == 0) return ERROR;  // bad block
 *     fp_cobs_begin(&cs, uart_write, NULL);               (sends the leading 0x00 delimiter)
 *     fp_cobs_put(&cs, hdr, k);
 *     for each DMA half h:
 *         if ((k = fp_accel_put_samples(&as, h, n, tmp, sizeof tmp)) == 0) return ERROR;
 *         fp_cobs_put(&cs, tmp, k);
 *     if ((k = fp_accel_end(&as, tmp, sizeof tmp)) == 0) return ERROR;  // samples missing
 *     fp_cobs_put(&cs, tmp, k);
 *     fp_cobs_end(&cs);                                   (appends the trailing 0x00)
 * On ERROR after fp_cobs_begin, call fp_cobs_end anyway: the receiver drops the cut frame
 * (bad CRC or length) and the next frame's leading delimiter resynchronises it.
 */
#ifndef FP_PROTOCOL_H
#define FP_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>

#ifdef __cplusplus
extern "C" {
#endif

/* ---- constants (mirrors firmware_protocol/spec.py; a test checks they agree) ---------- */
#define FP_PROTOCOL_VERSION 2u

#define FP_TYPE_ACCEL_BLOCK 1u
#define FP_TYPE_SUMMARY_1X 2u
#define FP_TYPE_STATUS 3u
#define FP_TYPE_DEVICE_INFO 4u
#define FP_TYPE_REQUEST_DEVICE_INFO 0x81u /* host -> node */
#define FP_TYPE_SET_CONFIG 0x82u          /* host -> node */
#define FP_TYPE_TIME_SYNC 0x83u           /* host -> node */
#define FP_TYPE_POLL 0x84u                /* host -> node, revision 2.1: your turn on a half-duplex line */
/* Least POLL budget: the closing status (48-byte frame) as COBS between two delimiters. */
#define FP_POLL_MIN_WIRE_BYTES 51u

#define FP_FLAG_SPEED_VALID 0x0001u      /* speed field holds a measurement, rad/s */
#define FP_FLAG_KEYPHASOR 0x0002u        /* keyphasor fitted: edges (block) / phase (summary) valid */
#define FP_FLAG_CLIPPED 0x0004u          /* a channel clipped; v2: set by the encoder from the channels */
#define FP_FLAG_TIME_SYNCED 0x0008u      /* sensor clock follows the host's (PROTOCOL.md 5.4) */
#define FP_FLAG_PHASE_LEAD 0x0010u       /* v2: phases are leads, not lags */
#define FP_FLAG_KP_FALLING_EDGE 0x0020u  /* v2: keyphasor times are falling edges */
#define FP_FLAG_REVERSE_ROTATION 0x0040u /* v2: rotor turns against the reference direction */
#define FP_FLAG_POLLED 0x0080u           /* rev. 2.1: polled mode, talks only when polled (PROTOCOL.md 5.1.1) */

#define FP_HEALTH_OK 0u
#define FP_HEALTH_DEGRADED 1u
#define FP_HEALTH_FAULT 2u

#define FP_ERR_ADC_OVERRUN 0x0001u
#define FP_ERR_CLOCK_UNSYNCED 0x0002u
#define FP_ERR_KEYPHASOR_LOST 0x0004u
#define FP_ERR_OVER_TEMPERATURE 0x0008u
#define FP_ERR_SUPPLY_LOW 0x0010u
#define FP_ERR_CONFIG_ERROR 0x0020u
#define FP_ERR_SELF_TEST_FAILED 0x0040u
#define FP_ERR_TX_OVERFLOW 0x0080u
#define FP_ERR_SENSOR_FAULT 0x0100u

#define FP_QUANTITY_ACCELERATION 1u /* m/s^2 */
#define FP_QUANTITY_VELOCITY 2u     /* m/s */
#define FP_QUANTITY_DISPLACEMENT 3u /* m */
#define FP_CH_CLIPPED 0x01u
#define FP_CH_DELAY_COMPENSATED 0x02u
#define FP_FAULT_NONE 0u
#define FP_FAULT_OPEN 1u
#define FP_FAULT_SHORT 2u
#define FP_FAULT_OTHER 3u
#define FP_FAULT_MAX 15u
#define FP_SENSOR_UNKNOWN 0u
#define FP_SENSOR_IEPE_ACCELEROMETER 1u
#define FP_SENSOR_MEMS_ACCELEROMETER 2u
#define FP_SENSOR_VELOCITY_SENSOR 3u
#define FP_SENSOR_PROXIMITY_PROBE 4u
#define FP_AXIS_UNKNOWN 0u
#define FP_AXIS_RADIAL 1u
#define FP_AXIS_AXIAL 2u

#define FP_COMMON_HEADER_SIZE 20u    /* version 1 */
#define FP_COMMON_HEADER_V2_SIZE 28u /* version 2 */
#define FP_CRC_SIZE 4u
#define FP_ACCEL_FIXED_SIZE 48u      /* v2: header + block fields, before the channel records */
#define FP_ACCEL_CHANNEL_SIZE 12u
#define FP_SUMMARY_FIXED_SIZE 40u
#define FP_SUMMARY_CHANNEL_SIZE 16u
#define FP_STATUS_SIZE 48u
#define FP_DEVICE_INFO_FIXED_SIZE 64u
#define FP_DEVICE_INFO_CHANNEL_SIZE 44u
#define FP_TEXT_SIZE 16u
#define FP_ACCEL_FIXED_SIZE_V1 36u
#define FP_SUMMARY_FIXED_SIZE_V1 28u
#define FP_SUMMARY_CHANNEL_SIZE_V1 8u
#define FP_STATUS_SIZE_V1 36u
#define FP_MAX_FRAME_BYTES 131072u
#define FP_MAX_CHANNELS 8u
#define FP_MAX_KEYPHASOR_EDGES 4096u
#define FP_PHASE_STEPS 65536u /* one turn; phase unit is 2*pi/65536 rad */
#define FP_MAX_NODE_ADDRESS 254u
#define FP_BROADCAST_NODE 255u

/* Plausible ranges (PROTOCOL.md 1.1); compared in double precision. */
#define FP_SAMPLE_RATE_MIN_HZ 1.0
#define FP_SAMPLE_RATE_MAX_HZ 1000000.0
#define FP_MAX_SPEED_RAD_S 50000.0
#define FP_SCALE_MIN 1e-12
#define FP_SCALE_MAX 1e3
#define FP_MAX_AMPLITUDE 1e7
#define FP_MAX_GROUP_DELAY_S 1.0
#define FP_WINDOW_MIN_S 1e-3
#define FP_WINDOW_MAX_S 3600.0
#define FP_SENSITIVITY_MIN 1e-9
#define FP_SENSITIVITY_MAX 1e9
#define FP_MAX_EDGE_SPAN_NS 4294967295.0
#define FP_MAX_QUALITY_PCT 100u
#define FP_MAX_SAMPLES_PER_CHANNEL_CONFIG 65536u
#define FP_TWO_PI 6.283185307179586

/* Frame sizes in bytes, CRC included. */
#define FP_ACCEL_BLOCK_SIZE(channels, samples_per_channel, n_edges)                                  \
    (FP_ACCEL_FIXED_SIZE + FP_ACCEL_CHANNEL_SIZE * (size_t)(channels) + 4u * (size_t)(n_edges) +       \
     2u * (size_t)(channels) * (size_t)(samples_per_channel) + FP_CRC_SIZE)
#define FP_ACCEL_BLOCK_SIZE_V1(channels, samples_per_channel, n_edges)                               \
    (FP_ACCEL_FIXED_SIZE_V1 + 4u * (size_t)(channels) + 4u * (size_t)(n_edges) +                      \
     2u * (size_t)(channels) * (size_t)(samples_per_channel) + FP_CRC_SIZE)
#define FP_SUMMARY_SIZE(channels) (FP_SUMMARY_FIXED_SIZE + FP_SUMMARY_CHANNEL_SIZE * (size_t)(channels) + FP_CRC_SIZE)
#define FP_SUMMARY_SIZE_V1(channels)                                                                 \
    (FP_SUMMARY_FIXED_SIZE_V1 + FP_SUMMARY_CHANNEL_SIZE_V1 * (size_t)(channels) + FP_CRC_SIZE)
#define FP_DEVICE_INFO_SIZE(channels)                                                                \
    (FP_DEVICE_INFO_FIXED_SIZE + FP_DEVICE_INFO_CHANNEL_SIZE * (size_t)(channels) + FP_CRC_SIZE)
#define FP_HOST_MSG_MAX_SIZE 40u
/* Worst-case COBS output of n bytes (without delimiters). */
#define FP_COBS_MAX(n) ((size_t)(n) + ((size_t)(n) + 253u) / 254u + ((n) == 0u ? 1u : 0u))
/* Worst-case serial bytes of a frame of n bytes: version 2 sends 0x00 + COBS + 0x00, version 1 COBS + 0x00. */
#define FP_WIRE_MAX(n) (FP_COBS_MAX(n) + 2u)
#define FP_WIRE_MAX_V1(n) (FP_COBS_MAX(n) + 1u)

/* Classic CAN, version 2 (PROTOCOL.md 5.3): trains on base + node, ISO-TP on base + 0x20 / + 0x40. */
#define FP_CAN_BASE_DEFAULT 0x680u
#define FP_CAN_MAX_NODE_ID 31u
#define FP_CAN_ISOTP_NODE_TX_OFFSET 0x20u
#define FP_CAN_ISOTP_HOST_TX_OFFSET 0x40u
#define FP_CAN_SUMMARY_MSGS(channels) (5u + 2u * (size_t)(channels))
#define FP_CAN_STATUS_MSGS 5u
#define FP_MUX_SUMMARY_HEAD 0x00u
#define FP_MUX_SUMMARY_TIME 0x01u
#define FP_MUX_SUMMARY_BOOT 0x02u
#define FP_MUX_SUMMARY_SPEED 0x03u
#define FP_MUX_SUMMARY_WINDOW 0x04u
#define FP_MUX_SUMMARY_CHANNEL 0x10u
#define FP_MUX_SUMMARY_CHANNEL_INFO 0x20u
#define FP_MUX_STATUS_HEAD 0x30u
#define FP_MUX_STATUS_TIME 0x31u
#define FP_MUX_STATUS_BOOT 0x32u
#define FP_MUX_STATUS_INFO 0x33u
#define FP_MUX_STATUS_DROPPED 0x34u
/* Classic CAN, version 1 (11-bit, add the node id 0..15; these collide with CANopen's). */
#define FP_CAN_V1_MAX_NODE_ID 15u
#define FP_CAN_V1_SUMMARY_HEAD 0x100u
#define FP_CAN_V1_SUMMARY_TIME 0x110u
#define FP_CAN_V1_SUMMARY_CHANNEL 0x120u
#define FP_CAN_V1_STATUS_HEAD 0x300u
#define FP_CAN_V1_STATUS_TIME 0x310u
#define FP_CAN_V1_STATUS_INFO 0x320u
#define FP_CAN_V1_ISOTP_SENSOR_TX 0x400u
#define FP_CAN_V1_ISOTP_HOST_TX 0x440u

typedef char fp_float_must_be_32_bits[(sizeof(float) == 4u) ? 1 : -1];

/* ---- frame descriptions (what the firmware fills in) ---------------------------------- */

/* Version-2 per-channel fields of blocks and summaries. */
typedef struct {
    float group_delay_s;   /* s the channel's samples lag the signal; 0 with FP_CH_DELAY_COMPENSATED */
    uint8_t quantity;      /* FP_QUANTITY_* */
    uint8_t channel_flags; /* FP_CH_CLIPPED | FP_CH_DELAY_COMPENSATED */
    uint8_t sensor_fault;  /* FP_FAULT_*, 0..15 */
    uint8_t quality_pct;   /* summaries: 0..100 (PROTOCOL.md 3.2); ignored in blocks */
} fp_channel_t;

/* Sample block.  flags is the whole word: set FP_FLAG_SPEED_VALID to send speed_rad_s (else 0
 * is sent), FP_FLAG_KEYPHASOR to send edges_ns (n_edges must be 0 without it).  FP_FLAG_CLIPPED
 * is derived from the channels in version 2.  samples may be NULL for fp_accel_begin. */
typedef struct {
    uint32_t seq;                 /* +1 per block since boot, wraps */
    uint64_t timestamp_us;        /* sensor clock at the first sample, us */
    uint16_t flags;               /* FP_FLAG_* */
    uint8_t channels;             /* 1..FP_MAX_CHANNELS */
    uint32_t samples_per_channel; /* >= 1 */
    float sample_rate_hz;         /* Hz, 1..1e6 */
    float speed_rad_s;            /* rad/s, 0..50000, sent only with FP_FLAG_SPEED_VALID */
    const float *scale;           /* [channels], SI unit of the quantity per count, 1e-12..1e3 */
    uint16_t n_edges;             /* 0..FP_MAX_KEYPHASOR_EDGES */
    const uint32_t *edges_ns;     /* [n_edges], ns after timestamp_us, strictly increasing, inside the block */
    const int16_t *samples;       /* [samples_per_channel * channels], interleaved, counts */
    /* version 2 */
    uint32_t boot_id;        /* random non-zero at boot */
    uint8_t node;            /* node address 0..254 */
    uint32_t samples_lost;   /* sample instants inside the block without ADC data (sent as 0) */
    const fp_channel_t *ch;  /* [channels], or NULL: acceleration, no delay, no flags, no fault */
} fp_accel_block_t;

/* 1X summary.  phase_steps (2*pi/65536 rad) is sent only with FP_FLAG_KEYPHASOR. */
typedef struct {
    uint32_t seq;
    uint64_t timestamp_us;       /* start of the analysed window, us */
    uint16_t flags;              /* FP_FLAG_* */
    uint8_t channels;            /* 1..FP_MAX_CHANNELS */
    float speed_rad_s;           /* rad/s, sent only with FP_FLAG_SPEED_VALID */
    const float *amplitude;      /* [channels], 1X peak amplitude, SI unit of the quantity, >= 0 */
    const uint16_t *phase_steps; /* [channels] or NULL without FP_FLAG_KEYPHASOR */
    /* version 2 */
    uint32_t boot_id;
    uint8_t node;
    uint16_t revolutions;    /* whole revolutions in the window */
    float window_s;          /* analysed window, s, 1e-3..3600 */
    const fp_channel_t *ch;  /* [channels] or NULL (acceleration, quality 0) */
} fp_summary_t;

/* Status / heartbeat. */
typedef struct {
    uint32_t seq;
    uint64_t timestamp_us;
    uint16_t flags;
    uint8_t health;           /* FP_HEALTH_* */
    uint16_t error_bits;      /* FP_ERR_* */
    uint32_t dropped_samples; /* cumulative since boot, wraps */
    uint8_t fw_major;
    uint8_t fw_minor;
    uint16_t fw_patch;
    /* version 2 */
    uint32_t boot_id;
    uint8_t node;
    uint8_t channel_faults; /* bit c: channel c's sensor is faulted */
} fp_status_t;

/* Device info (version 2).  Text fields: printable ASCII, up to 16 characters; a shorter
 * text ends with a NUL (the rest of the array is not read). */
typedef struct {
    uint8_t sensor_type; /* FP_SENSOR_* */
    uint8_t quantity;    /* FP_QUANTITY_* */
    uint8_t axis;        /* FP_AXIS_* */
    float sensitivity_v_per_unit;
    float angle_rad;     /* [0, 2 pi) from vertical up, in the reference direction of rotation */
    char sensor_serial[FP_TEXT_SIZE];
    char location[FP_TEXT_SIZE];
} fp_sensor_info_t;

typedef struct {
    uint32_t seq;
    uint64_t timestamp_us;
    uint16_t flags;
    uint32_t boot_id;
    uint8_t node;
    char node_serial[FP_TEXT_SIZE];
    uint8_t fw_major;
    uint8_t fw_minor;
    uint16_t fw_patch;
    float sample_rate_hz;         /* current configuration */
    uint32_t samples_per_channel; /* current configuration, 1..65536 */
    uint16_t info_period_s;       /* 0 = only at boot and on request */
    uint8_t channels;             /* 1..8 */
    const fp_sensor_info_t *sensors; /* [channels] */
} fp_device_info_t;

/* A host -> node message as decoded by fp_decode_host. */
typedef struct {
    uint8_t type; /* FP_TYPE_REQUEST_DEVICE_INFO, FP_TYPE_SET_CONFIG, FP_TYPE_TIME_SYNC or FP_TYPE_POLL */
    uint16_t flags;
    uint32_t seq;
    uint64_t timestamp_us; /* host clock, us (TIME_SYNC: the instant of the leading delimiter) */
    uint32_t boot_id;      /* the host's per-start value */
    uint8_t node;          /* addressed node, 255 = every node */
    float sample_rate_hz;         /* SET_CONFIG */
    uint32_t samples_per_channel; /* SET_CONFIG */
    uint32_t sync_period_ms;      /* TIME_SYNC */
    uint32_t max_wire_bytes;      /* POLL: the whole reply on the line, closing status included (>= 51) */
    uint16_t max_frames;          /* POLL: frames before the closing status (0: only the status) */
} fp_host_msg_t;

/* One polled turn on a half-duplex line (PROTOCOL.md 5.1.1): what the node may still send. */
typedef struct {
    uint32_t wire_left;   /* bytes, the closing status's FP_POLL_MIN_WIRE_BYTES already set aside */
    uint16_t frames_left; /* frames before the closing status */
} fp_poll_turn_t;

/* One classic-CAN message. */
typedef struct {
    uint16_t id;
    uint8_t dlc;
    uint8_t data[8];
} fp_can_msg_t;

/* ---- byte helpers ----------------------------------------------------------------------- */
static inline void fp_put_u16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static inline void fp_put_u32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}
static inline void fp_put_u64(uint8_t *p, uint64_t v) {
    fp_put_u32(p, (uint32_t)v);
    fp_put_u32(p + 4, (uint32_t)(v >> 32));
}
static inline uint16_t fp_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static inline uint32_t fp_get_u32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
static inline uint64_t fp_get_u64(const uint8_t *p) { return fp_get_u32(p) | ((uint64_t)fp_get_u32(p + 4) << 32); }
static inline uint32_t fp_f32_bits(float f) {
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    return u;
}
static inline float fp_bits_f32(uint32_t u) {
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}
static inline void fp_put_f32(uint8_t *p, float f) { fp_put_u32(p, fp_f32_bits(f)); }
/* finite, without <math.h>: exponent field not all ones */
static inline int fp_f32_finite(float f) { return (fp_f32_bits(f) & 0x7F800000u) != 0x7F800000u; }
/* finite and lo <= f <= hi, compared in double (PROTOCOL.md 1.1) */
static inline int fp_f32_in(float f, double lo, double hi) {
    return fp_f32_finite(f) && (double)f >= lo && (double)f <= hi;
}
/* a text field: printable ASCII up to the first NUL (or all 16 bytes) */
static inline int fp_text_valid(const char *t) {
    size_t i;
    for (i = 0; i < FP_TEXT_SIZE && t[i] != '\0'; i++)
        if ((unsigned char)t[i] < 0x20u || (unsigned char)t[i] > 0x7Eu) return 0;
    return 1;
}
static inline void fp_put_text(uint8_t *p, const char *t) {
    size_t i;
    int ended = 0;
    for (i = 0; i < FP_TEXT_SIZE; i++) {
        if (t[i] == '\0') ended = 1;
        p[i] = ended ? 0u : (uint8_t)t[i];
    }
}

/* ---- CRC-32 ----------------------------------------------------------------------------- */
static inline uint32_t fp_crc32_sw_update(uint32_t state, const uint8_t *p, size_t n) {
    static const uint32_t nibble[16] = {
        0x00000000u, 0x1DB71064u, 0x3B6E20C8u, 0x26D930ACu, 0x76DC4190u, 0x6B6B51F4u,
        0x4DB26158u, 0x5005713Cu, 0xEDB88320u, 0xF00F9344u, 0xD6D6A3E8u, 0xCB61B38Cu,
        0x9B64C2B0u, 0x86D3D2D4u, 0xA00AE278u, 0xBDBDF21Cu};
    while (n--) {
        state ^= *p++;
        state = (state >> 4) ^ nibble[state & 15u];
        state = (state >> 4) ^ nibble[state & 15u];
    }
    return state;
}
#ifndef FP_CRC32_UPDATE
#define FP_CRC32_UPDATE(state, data, len) fp_crc32_sw_update((state), (data), (len))
#endif
#define FP_CRC32_INIT 0xFFFFFFFFu
static inline uint32_t fp_crc32_final(uint32_t state) { return state ^ 0xFFFFFFFFu; }
/* CRC-32 of a whole buffer; equals Python's zlib.crc32(data). */
static inline uint32_t fp_crc32(const uint8_t *p, size_t n) {
    return fp_crc32_final(FP_CRC32_UPDATE(FP_CRC32_INIT, p, n));
}
static inline void fp_put_crc(uint8_t *frame, size_t n) {
    fp_put_u32(frame + n - FP_CRC_SIZE, fp_crc32(frame, n - FP_CRC_SIZE));
}

/* ---- common headers --------------------------------------------------------------------- */
static inline void fp_put_common_v1(uint8_t *p, uint8_t type, uint16_t flags, uint32_t length, uint32_t seq,
                                    uint64_t timestamp_us) {
    p[0] = 1u;
    p[1] = type;
    fp_put_u16(p + 2, flags);
    fp_put_u32(p + 4, length);
    fp_put_u32(p + 8, seq);
    fp_put_u64(p + 12, timestamp_us);
}
static inline void fp_put_common(uint8_t *p, uint8_t type, uint16_t flags, uint32_t length, uint32_t seq,
                                 uint64_t timestamp_us, uint32_t boot_id, uint8_t node) {
    fp_put_common_v1(p, type, flags, length, seq, timestamp_us);
    p[0] = (uint8_t)FP_PROTOCOL_VERSION;
    fp_put_u32(p + 20, boot_id);
    p[24] = node;
    p[25] = 0u;
    fp_put_u16(p + 26, 0u);
}

/* ---- per-channel checks (version 2) ----------------------------------------------------- */
static inline int fp_channel_valid(const fp_channel_t *c) {
    if (c->quantity < FP_QUANTITY_ACCELERATION || c->quantity > FP_QUANTITY_DISPLACEMENT) return 0;
    if (c->channel_flags & (uint8_t)~(FP_CH_CLIPPED | FP_CH_DELAY_COMPENSATED)) return 0;
    if (c->sensor_fault > FP_FAULT_MAX) return 0;
    if (!fp_f32_in(c->group_delay_s, 0.0, FP_MAX_GROUP_DELAY_S)) return 0;
    if ((c->channel_flags & FP_CH_DELAY_COMPENSATED) && c->group_delay_s != 0.0f) return 0;
    return 1;
}
static inline const fp_channel_t *fp_channel(const fp_channel_t *ch, uint32_t i) {
    static const fp_channel_t acceleration = {0.0f, FP_QUANTITY_ACCELERATION, 0u, 0u, 0u};
    return ch ? &ch[i] : &acceleration;
}
/* FP_FLAG_CLIPPED derived from the channels (version 2) */
static inline uint16_t fp_clipped_flags(uint16_t flags, const fp_channel_t *ch, uint8_t channels) {
    uint32_t i;
    flags = (uint16_t)(flags & ~FP_FLAG_CLIPPED);
    for (i = 0; ch && i < channels; i++)
        if (ch[i].channel_flags & FP_CH_CLIPPED) flags = (uint16_t)(flags | FP_FLAG_CLIPPED);
    return flags;
}

/* ---- sample block: streaming (header, then samples in pieces, then CRC) ----------------- */
typedef struct {
    uint32_t crc;          /* running CRC register */
    uint32_t samples_left; /* int16 values still expected */
    size_t frame_size;     /* total bytes of the frame */
    uint8_t open;          /* 1 between a successful fp_accel_begin and fp_accel_end */
} fp_accel_stream_t;

/* Bytes written by fp_accel_begin: everything before the first sample. */
static inline size_t fp_accel_header_size(const fp_accel_block_t *b) {
    return FP_ACCEL_FIXED_SIZE + FP_ACCEL_CHANNEL_SIZE * (size_t)b->channels + 4u * (size_t)b->n_edges;
}
static inline size_t fp_accel_header_size_v1(const fp_accel_block_t *b) {
    return FP_ACCEL_FIXED_SIZE_V1 + 4u * (size_t)b->channels + 4u * (size_t)b->n_edges;
}

/* Checks common to both versions; version 2 also checks the channels and speed >= 0. */
static inline int fp_accel_valid_common(const fp_accel_block_t *b, int v2) {
    uint32_t i;
    if (b->channels < 1u || b->channels > FP_MAX_CHANNELS || b->samples_per_channel < 1u) return 0;
    if (b->n_edges > FP_MAX_KEYPHASOR_EDGES) return 0;
    if (b->samples_per_channel > FP_MAX_FRAME_BYTES) return 0; /* keeps the size arithmetic small */
    if (!fp_f32_in(b->sample_rate_hz, FP_SAMPLE_RATE_MIN_HZ, FP_SAMPLE_RATE_MAX_HZ)) return 0;
    if ((b->flags & FP_FLAG_SPEED_VALID) &&
        !fp_f32_in(b->speed_rad_s, v2 ? 0.0 : -FP_MAX_SPEED_RAD_S, FP_MAX_SPEED_RAD_S))
        return 0;
    if (!(b->flags & FP_FLAG_KEYPHASOR) && b->n_edges) return 0;
    if (b->scale == NULL || (b->n_edges && b->edges_ns == NULL)) return 0;
    for (i = 0; i < b->channels; i++)
        if (!fp_f32_in(b->scale[i], FP_SCALE_MIN, FP_SCALE_MAX)) return 0;
    for (i = 1; i < b->n_edges; i++)
        if (b->edges_ns[i] <= b->edges_ns[i - 1]) return 0;
#ifndef FP_NO_DOUBLE_CHECKS
    if (b->flags & FP_FLAG_KEYPHASOR) { /* edges inside the block, the block within u32 ns */
        double span_ns = (double)b->samples_per_channel * 1e9 / (double)b->sample_rate_hz;
        if (span_ns > FP_MAX_EDGE_SPAN_NS) return 0;
        if (b->n_edges && !((double)b->edges_ns[b->n_edges - 1] < span_ns)) return 0;
    }
#endif
    if (v2) {
        if (b->node > FP_MAX_NODE_ADDRESS || b->samples_lost > b->samples_per_channel) return 0;
        for (i = 0; b->ch && i < b->channels; i++)
            if (!fp_channel_valid(&b->ch[i])) return 0;
    }
    return 1;
}
static inline int fp_accel_valid(const fp_accel_block_t *b) {
    return fp_accel_valid_common(b, 1) &&
           FP_ACCEL_BLOCK_SIZE(b->channels, b->samples_per_channel, b->n_edges) <= FP_MAX_FRAME_BYTES;
}
static inline int fp_accel_valid_v1(const fp_accel_block_t *b) {
    return fp_accel_valid_common(b, 0) &&
           FP_ACCEL_BLOCK_SIZE_V1(b->channels, b->samples_per_channel, b->n_edges) <= FP_MAX_FRAME_BYTES;
}

static inline size_t fp_accel_begin_common(fp_accel_stream_t *s, const fp_accel_block_t *b, uint8_t *out,
                                           size_t cap, int v2) {
    size_t n = v2 ? fp_accel_header_size(b) : fp_accel_header_size_v1(b), off;
    uint32_t i;
    s->open = 0u; /* a failed begin leaves a stream that put_samples and end refuse */
    s->crc = FP_CRC32_INIT;
    s->samples_left = 0u;
    s->frame_size = 0u;
    if (!(v2 ? fp_accel_valid(b) : fp_accel_valid_v1(b)) || cap < n) return 0;
    s->frame_size = v2 ? FP_ACCEL_BLOCK_SIZE(b->channels, b->samples_per_channel, b->n_edges)
                       : FP_ACCEL_BLOCK_SIZE_V1(b->channels, b->samples_per_channel, b->n_edges);
    s->samples_left = b->samples_per_channel * b->channels;
    if (v2) {
        const uint16_t flags = fp_clipped_flags(b->flags, b->ch, b->channels);
        fp_put_common(out, (uint8_t)FP_TYPE_ACCEL_BLOCK, flags, (uint32_t)s->frame_size, b->seq, b->timestamp_us,
                      b->boot_id, b->node);
        out[28] = b->channels;
        out[29] = 0u;
        fp_put_u16(out + 30, b->n_edges);
        fp_put_u32(out + 32, b->samples_per_channel);
        fp_put_f32(out + 36, b->sample_rate_hz);
        fp_put_u32(out + 40, (b->flags & FP_FLAG_SPEED_VALID) ? fp_f32_bits(b->speed_rad_s) : 0u);
        fp_put_u32(out + 44, b->samples_lost);
        off = FP_ACCEL_FIXED_SIZE;
        for (i = 0; i < b->channels; i++, off += FP_ACCEL_CHANNEL_SIZE) {
            const fp_channel_t *c = fp_channel(b->ch, i);
            fp_put_f32(out + off, b->scale[i]);
            fp_put_f32(out + off + 4u, c->group_delay_s);
            out[off + 8u] = c->quantity;
            out[off + 9u] = c->channel_flags;
            out[off + 10u] = c->sensor_fault;
            out[off + 11u] = 0u;
        }
    } else {
        fp_put_common_v1(out, (uint8_t)FP_TYPE_ACCEL_BLOCK, b->flags, (uint32_t)s->frame_size, b->seq,
                         b->timestamp_us);
        out[20] = b->channels;
        out[21] = 0u;
        fp_put_u16(out + 22, b->n_edges);
        fp_put_u32(out + 24, b->samples_per_channel);
        fp_put_f32(out + 28, b->sample_rate_hz);
        fp_put_u32(out + 32, (b->flags & FP_FLAG_SPEED_VALID) ? fp_f32_bits(b->speed_rad_s) : 0u);
        off = FP_ACCEL_FIXED_SIZE_V1;
        for (i = 0; i < b->channels; i++, off += 4u) fp_put_f32(out + off, b->scale[i]);
    }
    for (i = 0; i < b->n_edges; i++, off += 4u) fp_put_u32(out + off, b->edges_ns[i]);
    s->crc = FP_CRC32_UPDATE(FP_CRC32_INIT, out, n);
    s->open = 1u;
    return n;
}

/* Write the header, channel records and edges (fp_accel_header_size(b) bytes); 0 if b is invalid. */
static inline size_t fp_accel_begin(fp_accel_stream_t *s, const fp_accel_block_t *b, uint8_t *out, size_t cap) {
    return fp_accel_begin_common(s, b, out, cap, 1);
}
static inline size_t fp_accel_begin_v1(fp_accel_stream_t *s, const fp_accel_block_t *b, uint8_t *out, size_t cap) {
    return fp_accel_begin_common(s, b, out, cap, 0);
}

/* Append `count` (>= 1) interleaved int16 samples as little-endian bytes (2*count bytes). */
static inline size_t fp_accel_put_samples(fp_accel_stream_t *s, const int16_t *samples, size_t count,
                                          uint8_t *out, size_t cap) {
    size_t i;
    if (!s->open || count == 0u || count > s->samples_left || cap / 2u < count) return 0;
    for (i = 0; i < count; i++) fp_put_u16(out + 2u * i, (uint16_t)samples[i]);
    s->crc = FP_CRC32_UPDATE(s->crc, out, 2u * count);
    s->samples_left -= (uint32_t)count;
    return 2u * count;
}

/* Write the CRC-32 trailer (4 bytes) once every sample has been put; closes the stream. */
static inline size_t fp_accel_end(fp_accel_stream_t *s, uint8_t *out, size_t cap) {
    if (!s->open || s->samples_left != 0u || cap < FP_CRC_SIZE) return 0;
    fp_put_u32(out, fp_crc32_final(s->crc));
    s->open = 0u;
    return FP_CRC_SIZE;
}

static inline size_t fp_encode_accel_common(const fp_accel_block_t *b, uint8_t *out, size_t cap, int v2) {
    fp_accel_stream_t s;
    size_t h, n, k;
    if (b->samples == NULL) return 0;
    h = fp_accel_begin_common(&s, b, out, cap, v2); /* validates b; 0 leaves s closed */
    if (h == 0u || cap < s.frame_size) return 0;
    n = (size_t)b->samples_per_channel * b->channels;
    k = fp_accel_put_samples(&s, b->samples, n, out + h, cap - h);
    if (k == 0u) return 0;
    h += k;
    k = fp_accel_end(&s, out + h, cap - h);
    return k == 0u ? 0u : h + k;
}
/* Whole block in one buffer of at least FP_ACCEL_BLOCK_SIZE(...) bytes. */
static inline size_t fp_encode_accel_block(const fp_accel_block_t *b, uint8_t *out, size_t cap) {
    return fp_encode_accel_common(b, out, cap, 1);
}
static inline size_t fp_encode_accel_block_v1(const fp_accel_block_t *b, uint8_t *out, size_t cap) {
    return fp_encode_accel_common(b, out, cap, 0);
}

/* ---- 1X summary, status, device info ---------------------------------------------------- */
static inline int fp_summary_valid_common(const fp_summary_t *m, int v2) {
    uint32_t i;
    if (m->channels < 1u || m->channels > FP_MAX_CHANNELS || m->amplitude == NULL) return 0;
    if ((m->flags & FP_FLAG_KEYPHASOR) && m->phase_steps == NULL) return 0;
    if ((m->flags & FP_FLAG_SPEED_VALID) &&
        !fp_f32_in(m->speed_rad_s, v2 ? 0.0 : -FP_MAX_SPEED_RAD_S, FP_MAX_SPEED_RAD_S))
        return 0;
    for (i = 0; i < m->channels; i++)
        if (!fp_f32_in(m->amplitude[i], 0.0, FP_MAX_AMPLITUDE)) return 0;
    if (v2) {
        if (m->node > FP_MAX_NODE_ADDRESS || !fp_f32_in(m->window_s, FP_WINDOW_MIN_S, FP_WINDOW_MAX_S)) return 0;
        for (i = 0; m->ch && i < m->channels; i++)
            if (!fp_channel_valid(&m->ch[i]) || m->ch[i].quality_pct > FP_MAX_QUALITY_PCT) return 0;
    }
    return 1;
}
static inline int fp_summary_valid(const fp_summary_t *m) { return fp_summary_valid_common(m, 1); }

static inline size_t fp_encode_summary(const fp_summary_t *m, uint8_t *out, size_t cap) {
    size_t n = FP_SUMMARY_SIZE(m->channels), off = FP_SUMMARY_FIXED_SIZE;
    uint32_t i;
    if (!fp_summary_valid(m) || cap < n) return 0;
    fp_put_common(out, (uint8_t)FP_TYPE_SUMMARY_1X, fp_clipped_flags(m->flags, m->ch, m->channels), (uint32_t)n,
                  m->seq, m->timestamp_us, m->boot_id, m->node);
    out[28] = m->channels;
    out[29] = 0u;
    fp_put_u16(out + 30, m->revolutions);
    fp_put_u32(out + 32, (m->flags & FP_FLAG_SPEED_VALID) ? fp_f32_bits(m->speed_rad_s) : 0u);
    fp_put_f32(out + 36, m->window_s);
    for (i = 0; i < m->channels; i++, off += FP_SUMMARY_CHANNEL_SIZE) {
        const fp_channel_t *c = fp_channel(m->ch, i);
        fp_put_f32(out + off, m->amplitude[i]);
        fp_put_f32(out + off + 4u, c->group_delay_s);
        fp_put_u16(out + off + 8u, (m->flags & FP_FLAG_KEYPHASOR) ? m->phase_steps[i] : (uint16_t)0u);
        out[off + 10u] = c->quantity;
        out[off + 11u] = c->channel_flags;
        out[off + 12u] = c->sensor_fault;
        out[off + 13u] = c->quality_pct;
        fp_put_u16(out + off + 14u, 0u);
    }
    fp_put_crc(out, n);
    return n;
}

static inline size_t fp_encode_summary_v1(const fp_summary_t *m, uint8_t *out, size_t cap) {
    size_t n = FP_SUMMARY_SIZE_V1(m->channels), off = FP_SUMMARY_FIXED_SIZE_V1;
    uint32_t i;
    if (!fp_summary_valid_common(m, 0) || cap < n) return 0;
    fp_put_common_v1(out, (uint8_t)FP_TYPE_SUMMARY_1X, m->flags, (uint32_t)n, m->seq, m->timestamp_us);
    out[20] = m->channels;
    out[21] = 0u;
    fp_put_u16(out + 22, 0u);
    fp_put_u32(out + 24, (m->flags & FP_FLAG_SPEED_VALID) ? fp_f32_bits(m->speed_rad_s) : 0u);
    for (i = 0; i < m->channels; i++, off += FP_SUMMARY_CHANNEL_SIZE_V1) {
        fp_put_f32(out + off, m->amplitude[i]);
        fp_put_u16(out + off + 4u, (m->flags & FP_FLAG_KEYPHASOR) ? m->phase_steps[i] : (uint16_t)0u);
        fp_put_u16(out + off + 6u, 0u);
    }
    fp_put_crc(out, n);
    return n;
}

static inline size_t fp_encode_status(const fp_status_t *st, uint8_t *out, size_t cap) {
    if (cap < FP_STATUS_SIZE || st->health > FP_HEALTH_FAULT || st->node > FP_MAX_NODE_ADDRESS) return 0;
    fp_put_common(out, (uint8_t)FP_TYPE_STATUS, st->flags, FP_STATUS_SIZE, st->seq, st->timestamp_us, st->boot_id,
                  st->node);
    out[28] = st->health;
    out[29] = 0u;
    fp_put_u16(out + 30, st->error_bits);
    fp_put_u32(out + 32, st->dropped_samples);
    out[36] = st->fw_major;
    out[37] = st->fw_minor;
    fp_put_u16(out + 38, st->fw_patch);
    out[40] = st->channel_faults;
    out[41] = 0u;
    fp_put_u16(out + 42, 0u);
    fp_put_crc(out, FP_STATUS_SIZE);
    return FP_STATUS_SIZE;
}

static inline size_t fp_encode_status_v1(const fp_status_t *st, uint8_t *out, size_t cap) {
    if (cap < FP_STATUS_SIZE_V1 || st->health > FP_HEALTH_FAULT) return 0;
    fp_put_common_v1(out, (uint8_t)FP_TYPE_STATUS, st->flags, FP_STATUS_SIZE_V1, st->seq, st->timestamp_us);
    out[20] = st->health;
    out[21] = 0u;
    fp_put_u16(out + 22, st->error_bits);
    fp_put_u32(out + 24, st->dropped_samples);
    out[28] = st->fw_major;
    out[29] = st->fw_minor;
    fp_put_u16(out + 30, st->fw_patch);
    fp_put_crc(out, FP_STATUS_SIZE_V1);
    return FP_STATUS_SIZE_V1;
}

static inline int fp_device_info_valid(const fp_device_info_t *d) {
    uint32_t i;
    if (d->channels < 1u || d->channels > FP_MAX_CHANNELS || d->sensors == NULL) return 0;
    if (d->node > FP_MAX_NODE_ADDRESS || !fp_text_valid(d->node_serial)) return 0;
    if (!fp_f32_in(d->sample_rate_hz, FP_SAMPLE_RATE_MIN_HZ, FP_SAMPLE_RATE_MAX_HZ)) return 0;
    if (d->samples_per_channel < 1u || d->samples_per_channel > FP_MAX_SAMPLES_PER_CHANNEL_CONFIG) return 0;
    for (i = 0; i < d->channels; i++) {
        const fp_sensor_info_t *s = &d->sensors[i];
        if (s->sensor_type > FP_SENSOR_PROXIMITY_PROBE || s->axis > FP_AXIS_AXIAL) return 0;
        if (s->quantity < FP_QUANTITY_ACCELERATION || s->quantity > FP_QUANTITY_DISPLACEMENT) return 0;
        if (!fp_f32_in(s->sensitivity_v_per_unit, FP_SENSITIVITY_MIN, FP_SENSITIVITY_MAX)) return 0;
        if (!fp_f32_in(s->angle_rad, 0.0, FP_TWO_PI) || !((double)s->angle_rad < FP_TWO_PI)) return 0;
        if (!fp_text_valid(s->sensor_serial) || !fp_text_valid(s->location)) return 0;
    }
    return 1;
}

static inline size_t fp_encode_device_info(const fp_device_info_t *d, uint8_t *out, size_t cap) {
    size_t n = FP_DEVICE_INFO_SIZE(d->channels), off = FP_DEVICE_INFO_FIXED_SIZE;
    uint32_t i;
    if (!fp_device_info_valid(d) || cap < n) return 0;
    fp_put_common(out, (uint8_t)FP_TYPE_DEVICE_INFO, d->flags, (uint32_t)n, d->seq, d->timestamp_us, d->boot_id,
                  d->node);
    out[28] = d->channels;
    out[29] = 0u;
    fp_put_u16(out + 30, 0u);
    fp_put_text(out + 32, d->node_serial);
    out[48] = d->fw_major;
    out[49] = d->fw_minor;
    fp_put_u16(out + 50, d->fw_patch);
    fp_put_f32(out + 52, d->sample_rate_hz);
    fp_put_u32(out + 56, d->samples_per_channel);
    fp_put_u16(out + 60, d->info_period_s);
    fp_put_u16(out + 62, 0u);
    for (i = 0; i < d->channels; i++, off += FP_DEVICE_INFO_CHANNEL_SIZE) {
        const fp_sensor_info_t *s = &d->sensors[i];
        out[off] = s->sensor_type;
        out[off + 1u] = s->quantity;
        out[off + 2u] = s->axis;
        out[off + 3u] = 0u;
        fp_put_f32(out + off + 4u, s->sensitivity_v_per_unit);
        fp_put_f32(out + off + 8u, s->angle_rad);
        fp_put_text(out + off + 12u, s->sensor_serial);
        fp_put_text(out + off + 28u, s->location);
    }
    fp_put_crc(out, n);
    return n;
}

/* ---- host -> node messages (the node decodes these) -------------------------------------- */

/* Decode one host message (COBS already removed).  Returns 1 and fills *m when `frame` is a
 * valid version-2 host message (CRC, length, reserved fields, ranges), else 0.  Whether it is
 * addressed to this node is the caller's test: m->node == my address || m->node == 255. */
static inline int fp_decode_host(const uint8_t *frame, size_t n, fp_host_msg_t *m) {
    size_t want;
    if (n < FP_COMMON_HEADER_V2_SIZE + FP_CRC_SIZE || n > FP_HOST_MSG_MAX_SIZE) return 0;
    if (fp_get_u32(frame + 4) != n || fp_crc32(frame, n - FP_CRC_SIZE) != fp_get_u32(frame + n - FP_CRC_SIZE)) return 0;
    if (frame[0] != FP_PROTOCOL_VERSION || frame[25] != 0u || fp_get_u16(frame + 26) != 0u) return 0;
    memset(m, 0, sizeof *m);
    m->type = frame[1];
    want = m->type == FP_TYPE_REQUEST_DEVICE_INFO ? 32u
           : (m->type == FP_TYPE_SET_CONFIG || m->type == FP_TYPE_TIME_SYNC || m->type == FP_TYPE_POLL) ? 40u
                                                                                                       : 0u;
    if (want == 0u || n != want) return 0;
    m->flags = fp_get_u16(frame + 2);
    m->seq = fp_get_u32(frame + 8);
    m->timestamp_us = fp_get_u64(frame + 12);
    m->boot_id = fp_get_u32(frame + 20);
    m->node = frame[24];
    if (m->type == FP_TYPE_SET_CONFIG) {
        m->sample_rate_hz = fp_bits_f32(fp_get_u32(frame + 28));
        m->samples_per_channel = fp_get_u32(frame + 32);
        if (!fp_f32_in(m->sample_rate_hz, FP_SAMPLE_RATE_MIN_HZ, FP_SAMPLE_RATE_MAX_HZ)) return 0;
        if (m->samples_per_channel < 1u || m->samples_per_channel > FP_MAX_SAMPLES_PER_CHANNEL_CONFIG) return 0;
    } else if (m->type == FP_TYPE_TIME_SYNC) {
        m->sync_period_ms = fp_get_u32(frame + 28);
        if (m->sync_period_ms < 1u || fp_get_u32(frame + 32) != 0u) return 0;
    } else if (m->type == FP_TYPE_POLL) {
        m->max_wire_bytes = fp_get_u32(frame + 28);
        m->max_frames = fp_get_u16(frame + 32);
        /* one node per poll (255 would make every node talk at once), room for the status */
        if (m->node == FP_BROADCAST_NODE || m->max_wire_bytes < FP_POLL_MIN_WIRE_BYTES || fp_get_u16(frame + 34) != 0u)
            return 0;
    }
    return 1;
}

/* Start the turn a decoded POLL for this node grants. */
static inline void fp_poll_turn_begin(fp_poll_turn_t *t, const fp_host_msg_t *poll) {
    t->wire_left = poll->max_wire_bytes - FP_POLL_MIN_WIRE_BYTES; /* decode checked >= */
    t->frames_left = poll->max_frames;
}

/* May the node send a frame of `wire_bytes` (delimiters included, as fp_wire_encode returns)
 * in this turn?  Returns 1 and books it, or 0: the frame stays queued for a later turn and the
 * node closes the turn with its status.  Frames go oldest first; a node never skips ahead. */
static inline int fp_poll_turn_take(fp_poll_turn_t *t, size_t wire_bytes) {
    if (t->frames_left == 0u || wire_bytes > t->wire_left) return 0;
    t->wire_left -= (uint32_t)wire_bytes;
    t->frames_left--;
    return 1;
}

/* ---- clock discipline (PROTOCOL.md 5.4; firmware_protocol/timesync.py is the reference) -- */
#define FP_SYNC_AGREE_US 500
#define FP_SYNC_STEP_US 1000
#define FP_SYNC_AGREE_COUNT 3u
#define FP_SYNC_LOSS_PERIODS 3u
#define FP_SYNC_SLEW_DIV 4

typedef struct {
    int64_t offset_us;        /* host clock = local clock + offset_us */
    uint32_t agree;           /* consecutive syncs within FP_SYNC_AGREE_US */
    uint8_t synced;           /* TIME_SYNCED */
    uint8_t have_offset;
    uint64_t last_sync_local_us;
    uint32_t period_ms;
} fp_timesync_t;

static inline void fp_timesync_init(fp_timesync_t *t) {
    memset(t, 0, sizeof *t);
    t->period_ms = 1000u;
}

/* One valid TIME_SYNC: host_us from its header, latch_local_us the node's clock at its leading
 * delimiter, link_delay_us the known latency (serial: one byte time).  Returns the error of the
 * previous estimate in us (0 at the first sync); 1 when it stepped the clock in *stepped. */
static inline int64_t fp_timesync_update(fp_timesync_t *t, uint64_t host_us, uint64_t latch_local_us,
                                         uint32_t link_delay_us, uint32_t period_ms, int *stepped) {
    int64_t measured = (int64_t)(host_us + link_delay_us - latch_local_us), err = 0;
    int64_t mag;
    *stepped = 0;
    if (period_ms < 1u) return 0;
    if (t->have_offset) err = measured - t->offset_us;
    mag = err < 0 ? -err : err;
    if (!t->have_offset || mag > FP_SYNC_STEP_US) {
        t->offset_us = measured;
        t->agree = 1u;
        t->synced = FP_SYNC_AGREE_COUNT <= 1u;
        *stepped = 1;
    } else {
        t->agree = mag <= FP_SYNC_AGREE_US ? t->agree + 1u : 1u;
        t->offset_us += err / FP_SYNC_SLEW_DIV; /* C division truncates toward zero */
        if (t->agree >= FP_SYNC_AGREE_COUNT) t->synced = 1u;
    }
    t->have_offset = 1u;
    t->last_sync_local_us = latch_local_us;
    t->period_ms = period_ms;
    return err;
}

/* Call periodically: clears TIME_SYNCED after FP_SYNC_LOSS_PERIODS periods without a sync. */
static inline void fp_timesync_check(fp_timesync_t *t, uint64_t local_now_us) {
    if (t->have_offset && local_now_us > t->last_sync_local_us &&
        local_now_us - t->last_sync_local_us > (uint64_t)FP_SYNC_LOSS_PERIODS * t->period_ms * 1000u) {
        t->synced = 0u;
        t->agree = 0u;
    }
}

/* Host-clock timestamp of a local instant. */
static inline uint64_t fp_timesync_host_us(const fp_timesync_t *t, uint64_t local_us) {
    return (uint64_t)((int64_t)local_us + t->offset_us);
}

/* ---- COBS (0x00 delimiters), byte-identical to Python's `cobs` package ------------------ */

/* One shot: COBS(in) followed by one 0x00 (the version-1 wire).  out must not overlap in;
 * cap >= FP_WIRE_MAX_V1(n) always suffices. */
static inline size_t fp_cobs_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap) {
    size_t code_at = 0, o = 1, i; /* out[code_at] receives the code byte of the open block */
    uint8_t code = 1;
    int full = 0; /* the last block closed was a full one (254 data bytes, code 0xFF) */
    for (i = 0; i < n; i++) {
        full = 0;
        if (in[i] != 0u) {
            if (o >= cap) return 0;
            out[o++] = in[i];
            if (++code != 0xFFu) continue;
            full = 1;
        }
        /* close the block: at a zero byte, or after 254 data bytes */
        if (code_at >= cap) return 0;
        out[code_at] = code;
        code_at = o++;
        code = 1;
    }
    if (full) {
        o--; /* like the Python package: no empty block after a final full one */
    } else {
        if (code_at >= cap) return 0;
        out[code_at] = code;
    }
    if (o >= cap) return 0;
    out[o++] = 0u;
    return o;
}

/* One shot, version 2's serial rule: 0x00, COBS(in), 0x00.  cap >= FP_WIRE_MAX(n) suffices. */
static inline size_t fp_wire_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap) {
    size_t k;
    if (cap < 2u) return 0;
    out[0] = 0u;
    k = fp_cobs_encode(in, n, out + 1, cap - 1u);
    return k == 0u ? 0u : k + 1u;
}

/* Decode one COBS segment (the bytes between two delimiters, none of them 0x00) into out.
 * Returns 1 and sets *out_len, or 0 if the segment is not valid COBS or out is too small. */
static inline int fp_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap, size_t *out_len) {
    size_t i = 0, o = 0;
    while (i < n) {
        uint8_t code = in[i++], k;
        if (code == 0u || (size_t)(code - 1u) > n - i) return 0;
        for (k = 1u; k < code; k++) {
            if (in[i] == 0u || o >= cap) return 0;
            out[o++] = in[i++];
        }
        if (code != 0xFFu && i < n) { /* a zero byte between blocks, not after the last one */
            if (o >= cap) return 0;
            out[o++] = 0u;
        }
    }
    *out_len = o;
    return 1;
}

/* Streaming COBS for frames larger than RAM allows twice: bytes go out through `emit` in
 * pieces of at most 255 bytes.  sizeof(fp_cobs_stream_t) is 257 bytes plus two pointers,
 * padded: 280 bytes on x86-64 / 64-bit ARM, 268 on i386 / 32-bit ARM (a test checks the
 * host's).  No allocation. */
typedef void (*fp_emit_fn)(void *ctx, const uint8_t *data, size_t n);
typedef struct {
    uint8_t block[255]; /* block[0] = code, block[1..] = data */
    uint8_t code;
    uint8_t full;
    fp_emit_fn emit;
    void *ctx;
} fp_cobs_stream_t;

/* Start a frame without sending anything (the version-1 wire). */
static inline void fp_cobs_begin_v1(fp_cobs_stream_t *c, fp_emit_fn emit, void *ctx) {
    c->code = 1u;
    c->full = 0u;
    c->emit = emit;
    c->ctx = ctx;
}

/* Start a frame: sends the leading 0x00 delimiter (version 2's serial rule). */
static inline void fp_cobs_begin(fp_cobs_stream_t *c, fp_emit_fn emit, void *ctx) {
    static const uint8_t delimiter = 0u;
    fp_cobs_begin_v1(c, emit, ctx);
    emit(ctx, &delimiter, 1u);
}

static inline void fp_cobs_put(fp_cobs_stream_t *c, const uint8_t *p, size_t n) {
    while (n--) {
        uint8_t b = *p++;
        c->full = 0u;
        if (b == 0u) {
            c->block[0] = c->code;
            c->emit(c->ctx, c->block, c->code);
            c->code = 1u;
        } else {
            c->block[c->code++] = b;
            if (c->code == 0xFFu) {
                c->block[0] = 0xFFu;
                c->emit(c->ctx, c->block, 255u);
                c->code = 1u;
                c->full = 1u;
            }
        }
    }
}

/* Flush the last block and send the trailing 0x00 delimiter; ready for the next frame. */
static inline void fp_cobs_end(fp_cobs_stream_t *c) {
    static const uint8_t delimiter = 0u;
    if (!c->full) {
        c->block[0] = c->code;
        c->emit(c->ctx, c->block, c->code);
    }
    c->emit(c->ctx, &delimiter, 1u);
    c->code = 1u;
    c->full = 0u;
}

/* ---- classic CAN, version 2 (8-byte multiplexed messages on base + node) ----------------- */
static inline int fp_can_base_valid(uint16_t base) { return base % 0x20u == 0u && base <= 0x7A0u; }

static inline void fp_can_mux(fp_can_msg_t *m, uint16_t id, uint8_t mux, uint32_t seq) {
    m->id = id;
    m->dlc = 8u;
    memset(m->data, 0, sizeof m->data);
    m->data[0] = mux;
    m->data[1] = (uint8_t)seq;
}
static inline void fp_can_u32_u16(fp_can_msg_t *m, uint16_t id, uint8_t mux, uint32_t seq, uint32_t a, uint16_t b) {
    fp_can_mux(m, id, mux, seq);
    fp_put_u32(m->data + 2, a);
    fp_put_u16(m->data + 6, b);
}
static inline void fp_can_ts(fp_can_msg_t *m, uint16_t id, uint8_t mux, uint32_t seq, uint64_t ts) {
    fp_can_mux(m, id, mux, seq);
    fp_put_u16(m->data + 2, (uint16_t)ts);
    fp_put_u32(m->data + 4, (uint32_t)(ts >> 16));
}

/* FP_CAN_SUMMARY_MSGS(channels) messages in sending order, from node m->node (0..31) on
 * base + node (FP_CAN_BASE_DEFAULT); 0 if invalid (timestamp >= 2^48, node > 31, ...). */
static inline size_t fp_can_summary(const fp_summary_t *m, uint16_t base, fp_can_msg_t *out, size_t cap) {
    size_t i, k;
    uint16_t id, flags;
    if (!fp_summary_valid(m) || !fp_can_base_valid(base) || m->node > FP_CAN_MAX_NODE_ID) return 0;
    if (cap < FP_CAN_SUMMARY_MSGS(m->channels) || (m->timestamp_us >> 48) != 0u) return 0;
    id = (uint16_t)(base + m->node);
    flags = fp_clipped_flags(m->flags, m->ch, m->channels);
    fp_can_u32_u16(&out[0], id, FP_MUX_SUMMARY_HEAD, m->seq, m->seq, flags);
    fp_can_ts(&out[1], id, FP_MUX_SUMMARY_TIME, m->seq, m->timestamp_us);
    fp_can_u32_u16(&out[2], id, FP_MUX_SUMMARY_BOOT, m->seq, m->boot_id, m->revolutions);
    fp_can_mux(&out[3], id, FP_MUX_SUMMARY_SPEED, m->seq);
    fp_put_u32(out[3].data + 2, (m->flags & FP_FLAG_SPEED_VALID) ? fp_f32_bits(m->speed_rad_s) : 0u);
    out[3].data[6] = m->channels;
    fp_can_mux(&out[4], id, FP_MUX_SUMMARY_WINDOW, m->seq);
    fp_put_f32(out[4].data + 2, m->window_s);
    for (i = 0, k = 5u; i < m->channels; i++) {
        const fp_channel_t *c = fp_channel(m->ch, (uint32_t)i);
        fp_can_mux(&out[k], id, (uint8_t)(FP_MUX_SUMMARY_CHANNEL + i), m->seq);
        fp_put_u16(out[k].data + 2, (m->flags & FP_FLAG_KEYPHASOR) ? m->phase_steps[i] : (uint16_t)0u);
        fp_put_f32(out[k++].data + 4, m->amplitude[i]);
        fp_can_mux(&out[k], id, (uint8_t)(FP_MUX_SUMMARY_CHANNEL_INFO + i), m->seq);
        fp_put_f32(out[k].data + 2, c->group_delay_s);
        out[k].data[6] = (uint8_t)((c->quantity & 3u) | ((c->channel_flags & FP_CH_CLIPPED) ? 4u : 0u) |
                                   ((c->channel_flags & FP_CH_DELAY_COMPENSATED) ? 8u : 0u) |
                                   (uint8_t)(c->sensor_fault << 4));
        out[k++].data[7] = c->quality_pct;
    }
    return k;
}

/* FP_CAN_STATUS_MSGS messages in sending order; 0 if invalid. */
static inline size_t fp_can_status(const fp_status_t *st, uint16_t base, fp_can_msg_t *out, size_t cap) {
    uint16_t id;
    if (!fp_can_base_valid(base) || st->node > FP_CAN_MAX_NODE_ID || cap < FP_CAN_STATUS_MSGS) return 0;
    if ((st->timestamp_us >> 48) != 0u || st->health > FP_HEALTH_FAULT) return 0;
    id = (uint16_t)(base + st->node);
    fp_can_u32_u16(&out[0], id, FP_MUX_STATUS_HEAD, st->seq, st->seq, st->error_bits);
    fp_can_ts(&out[1], id, FP_MUX_STATUS_TIME, st->seq, st->timestamp_us);
    fp_can_u32_u16(&out[2], id, FP_MUX_STATUS_BOOT, st->seq, st->boot_id, st->flags);
    fp_can_mux(&out[3], id, FP_MUX_STATUS_INFO, st->seq);
    out[3].data[2] = st->health;
    out[3].data[3] = st->channel_faults;
    out[3].data[4] = st->fw_major;
    out[3].data[5] = st->fw_minor;
    fp_put_u16(out[3].data + 6, st->fw_patch);
    fp_can_u32_u16(&out[4], id, FP_MUX_STATUS_DROPPED, st->seq, st->dropped_samples, 0u);
    return FP_CAN_STATUS_MSGS;
}

/* ---- classic CAN, version 1 ------------------------------------------------------------- */
static inline void fp_can_time_v1(fp_can_msg_t *m, uint16_t id, uint32_t seq, uint16_t flags, uint64_t ts) {
    m->id = id;
    m->dlc = 8u;
    m->data[0] = (uint8_t)seq;
    m->data[1] = (uint8_t)flags;
    fp_put_u16(m->data + 2, (uint16_t)ts);
    fp_put_u32(m->data + 4, (uint32_t)(ts >> 16));
}

/* 2 + channels messages in sending order; 0 if invalid (flags >= 0x100, ts >= 2^48, ...). */
static inline size_t fp_can_summary_v1(const fp_summary_t *m, uint8_t node_id, fp_can_msg_t *out, size_t cap) {
    size_t i;
    if (!fp_summary_valid_common(m, 0) || node_id > FP_CAN_V1_MAX_NODE_ID || cap < 2u + (size_t)m->channels) return 0;
    if (m->flags > 0xFFu || (m->timestamp_us >> 48) != 0u) return 0;
    out[0].id = (uint16_t)(FP_CAN_V1_SUMMARY_HEAD + node_id);
    out[0].dlc = 8u;
    fp_put_u32(out[0].data, m->seq);
    fp_put_u32(out[0].data + 4, (m->flags & FP_FLAG_SPEED_VALID) ? fp_f32_bits(m->speed_rad_s) : 0u);
    fp_can_time_v1(&out[1], (uint16_t)(FP_CAN_V1_SUMMARY_TIME + node_id), m->seq, m->flags, m->timestamp_us);
    for (i = 0; i < m->channels; i++) {
        fp_can_msg_t *c = &out[2u + i];
        c->id = (uint16_t)(FP_CAN_V1_SUMMARY_CHANNEL + node_id);
        c->dlc = 8u;
        c->data[0] = (uint8_t)m->seq;
        c->data[1] = (uint8_t)((m->channels << 4) | i);
        fp_put_u16(c->data + 2, (m->flags & FP_FLAG_KEYPHASOR) ? m->phase_steps[i] : (uint16_t)0u);
        fp_put_f32(c->data + 4, m->amplitude[i]);
    }
    return 2u + (size_t)m->channels;
}

/* 3 messages in sending order; 0 if invalid. */
static inline size_t fp_can_status_v1(const fp_status_t *st, uint8_t node_id, fp_can_msg_t *out, size_t cap) {
    if (node_id > FP_CAN_V1_MAX_NODE_ID || cap < 3u || st->flags > 0xFFu || (st->timestamp_us >> 48) != 0u ||
        st->health > FP_HEALTH_FAULT)
        return 0;
    out[0].id = (uint16_t)(FP_CAN_V1_STATUS_HEAD + node_id);
    out[0].dlc = 8u;
    fp_put_u32(out[0].data, st->seq);
    fp_put_u32(out[0].data + 4, st->dropped_samples);
    fp_can_time_v1(&out[1], (uint16_t)(FP_CAN_V1_STATUS_TIME + node_id), st->seq, st->flags, st->timestamp_us);
    out[2].id = (uint16_t)(FP_CAN_V1_STATUS_INFO + node_id);
    out[2].dlc = 8u;
    out[2].data[0] = (uint8_t)st->seq;
    out[2].data[1] = st->health;
    fp_put_u16(out[2].data + 2, st->error_bits);
    out[2].data[4] = st->fw_major;
    out[2].data[5] = st->fw_minor;
    fp_put_u16(out[2].data + 6, st->fw_patch);
    return 3u;
}

#ifdef __cplusplus
}
#endif
#endif /* FP_PROTOCOL_H */
