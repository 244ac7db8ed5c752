/*
 * fp_protocol.h - sensor frame format, protocol version 1: header-only C99 encoder.
 *
 * The specification is firmware_protocol/PROTOCOL.md; the shared test vectors in
 * firmware_protocol/vectors/ are the reference bytes (tests compile this header and compare).
 *
 * - No dynamic allocation, no global state, no libc beyond <stdint.h>/<stddef.h>/<string.h>.
 * - Byte order is written explicitly (works on big- and little-endian MCUs).
 * - float must be IEEE-754 binary32 (checked at compile time by size); size_t must be at
 *   least 32 bits for blocks (every 32-bit MCU; a 16-bit target can send summary/status).
 * - CRC-32 is the zlib/IEEE 802.3 one (reflected poly 0xEDB88320, init and xorout
 *   0xFFFFFFFF).  The built-in version uses a 16-entry table (64 bytes of flash).  To use a
 *   hardware CRC unit, define FP_CRC32_UPDATE(state, data, len) before including this file;
 *   it must return the updated *register* (no final xor) of that same reflected CRC.
 *
 * Functions return the number of bytes written, or 0 when an argument is invalid or the
 * output buffer is too small (nothing useful is written then).
 *
 * Typical serial use (block streamed from DMA halves, no frame-sized buffer):
 *     fp_cobs_stream_t cs; fp_accel_stream_t as; uint8_t hdr[FP_ACCEL_FIXED_SIZE + 4*8 + 4*MAX_EDGES], tmp[512];
 *     fp_cobs_begin(&cs, uart_write, NULL);
 *     fp_cobs_put(&cs, hdr, fp_accel_begin(&as, &block, hdr, sizeof hdr));
 *     for each DMA half h:  fp_cobs_put(&cs, tmp, fp_accel_put_samples(&as, h, n, tmp, sizeof tmp));
 *     fp_cobs_put(&cs, tmp, fp_accel_end(&as, tmp, sizeof tmp));
 *     fp_cobs_end(&cs);                                   (appends the 0x00 delimiter)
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
#define FP_PROTOCOL_VERSION 1u

#define FP_TYPE_ACCEL_BLOCK 1u
#define FP_TYPE_SUMMARY_1X 2u
#define FP_TYPE_STATUS 3u

#define FP_FLAG_SPEED_VALID 0x0001u /* speed field holds a measurement, rad/s */
#define FP_FLAG_KEYPHASOR 0x0002u   /* keyphasor fitted: edges (block) / phase (summary) valid */
#define FP_FLAG_CLIPPED 0x0004u     /* an ADC sample in the block saturated */
#define FP_FLAG_TIME_SYNCED 0x0008u /* sensor clock disciplined to the host */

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

#define FP_COMMON_HEADER_SIZE 20u
#define FP_CRC_SIZE 4u
#define FP_ACCEL_FIXED_SIZE 36u
#define FP_SUMMARY_FIXED_SIZE 28u
#define FP_SUMMARY_CHANNEL_SIZE 8u
#define FP_STATUS_SIZE 36u
#define FP_MAX_FRAME_BYTES 131072u
#define FP_MAX_CHANNELS 8u
#define FP_MAX_KEYPHASOR_EDGES 4096u
#define FP_PHASE_STEPS 65536u /* one turn; phase unit is 2*pi/65536 rad */

/* Frame sizes in bytes, CRC included. */
#define FP_ACCEL_BLOCK_SIZE(channels, samples_per_channel, n_edges)                             \
    (FP_ACCEL_FIXED_SIZE + 4u * (size_t)(channels) + 4u * (size_t)(n_edges) +                    \
     2u * (size_t)(channels) * (size_t)(samples_per_channel) + FP_CRC_SIZE)
#define FP_SUMMARY_SIZE(channels) (FP_SUMMARY_FIXED_SIZE + FP_SUMMARY_CHANNEL_SIZE * (size_t)(channels) + FP_CRC_SIZE)
/* Worst-case serial bytes of a frame of n bytes: COBS output plus the 0x00 delimiter. */
#define FP_WIRE_MAX(n) ((size_t)(n) + ((size_t)(n) + 253u) / 254u + ((n) == 0u ? 1u : 0u) + 1u)

/* Classic-CAN arbitration IDs (11-bit); add the node id 0..15. */
#define FP_CAN_MAX_NODE_ID 15u
#define FP_CAN_SUMMARY_HEAD 0x100u
#define FP_CAN_SUMMARY_TIME 0x110u
#define FP_CAN_SUMMARY_CHANNEL 0x120u
#define FP_CAN_STATUS_HEAD 0x300u
#define FP_CAN_STATUS_TIME 0x310u
#define FP_CAN_STATUS_INFO 0x320u
#define FP_CAN_ISOTP_SENSOR_TX 0x400u /* CAN FD + ISO-TP, sensor -> host, any frame */
#define FP_CAN_ISOTP_HOST_TX 0x440u   /* CAN FD + ISO-TP, host -> sensor, flow control */

typedef char fp_float_must_be_32_bits[(sizeof(float) == 4u) ? 1 : -1];

/* ---- frame descriptions (what the firmware fills in) ---------------------------------- */

/* Accelerometer block.  flags is the whole word: set FP_FLAG_SPEED_VALID to send
 * speed_rad_s (else 0 is sent), FP_FLAG_KEYPHASOR to send edges_ns (n_edges must be 0
 * without it).  samples may be NULL for fp_accel_begin (streaming). */
typedef struct {
    uint32_t seq;                 /* +1 per block, wraps */
    uint64_t timestamp_us;        /* sensor clock at the first sample, us */
    uint16_t flags;               /* FP_FLAG_* */
    uint8_t channels;             /* 1..FP_MAX_CHANNELS */
    uint32_t samples_per_channel; /* >= 1 */
    float sample_rate_hz;         /* > 0, Hz */
    float speed_rad_s;            /* rad/s, sent only with FP_FLAG_SPEED_VALID */
    const float *scale;           /* [channels], m/s^2 per count, > 0 */
    uint16_t n_edges;             /* 0..FP_MAX_KEYPHASOR_EDGES */
    const uint32_t *edges_ns;     /* [n_edges], ns after timestamp_us, strictly increasing */
    const int16_t *samples;       /* [samples_per_channel * channels], interleaved, counts */
} fp_accel_block_t;

/* 1X summary.  phase_steps (2*pi/65536 rad) is sent only with FP_FLAG_KEYPHASOR. */
typedef struct {
    uint32_t seq;
    uint64_t timestamp_us;  /* start of the analysed window, us */
    uint16_t flags;         /* FP_FLAG_* */
    uint8_t channels;       /* 1..FP_MAX_CHANNELS */
    float speed_rad_s;      /* rad/s, sent only with FP_FLAG_SPEED_VALID */
    const float *amplitude; /* [channels], 1X peak amplitude, m/s^2, >= 0 */
    const uint16_t *phase_steps; /* [channels] or NULL without FP_FLAG_KEYPHASOR */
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
} fp_status_t;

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
static inline uint32_t fp_f32_bits(float f) {
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    return u;
}
static inline void fp_put_f32(uint8_t *p, float f) { fp_put_u32(p, fp_f32_bits(f)); }
/* finite, without <math.h>: exponent field not all ones */
static inline int fp_f32_finite(float f) { return (fp_f32_bits(f) & 0x7F800000u) != 0x7F800000u; }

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

/* ---- common header ---------------------------------------------------------------------- */
static inline void fp_put_common(uint8_t *p, uint8_t type, uint16_t flags, uint32_t length, uint32_t seq,
                                 uint64_t timestamp_us) {
    p[0] = (uint8_t)FP_PROTOCOL_VERSION;
    p[1] = type;
    fp_put_u16(p + 2, flags);
    fp_put_u32(p + 4, length);
    fp_put_u32(p + 8, seq);
    fp_put_u64(p + 12, timestamp_us);
}

/* ---- accelerometer block: streaming (header, then samples in pieces, then CRC) ---------- */
typedef struct {
    uint32_t crc;            /* running CRC register */
    uint32_t samples_left;   /* int16 values still expected */
    size_t frame_size;       /* total bytes of the frame */
} fp_accel_stream_t;

/* Bytes written by fp_accel_begin: everything before the first sample. */
static inline size_t fp_accel_header_size(const fp_accel_block_t *b) {
    return FP_ACCEL_FIXED_SIZE + 4u * (size_t)b->channels + 4u * (size_t)b->n_edges;
}

static inline int fp_accel_valid(const fp_accel_block_t *b) {
    uint32_t i;
    if (b->channels < 1u || b->channels > FP_MAX_CHANNELS || b->samples_per_channel < 1u) return 0;
    if (b->n_edges > FP_MAX_KEYPHASOR_EDGES) return 0;
    if (b->samples_per_channel > FP_MAX_FRAME_BYTES) return 0; /* keeps the size arithmetic small */
    if (FP_ACCEL_BLOCK_SIZE(b->channels, b->samples_per_channel, b->n_edges) > FP_MAX_FRAME_BYTES) return 0;
    if (!fp_f32_finite(b->sample_rate_hz) || !(b->sample_rate_hz > 0.0f)) return 0;
    if ((b->flags & FP_FLAG_SPEED_VALID) && !fp_f32_finite(b->speed_rad_s)) return 0;
    if (!(b->flags & FP_FLAG_KEYPHASOR) && b->n_edges) return 0;
    if (b->scale == NULL || (b->n_edges && b->edges_ns == NULL)) return 0;
    for (i = 0; i < b->channels; i++)
        if (!fp_f32_finite(b->scale[i]) || !(b->scale[i] > 0.0f)) return 0;
    for (i = 1; i < b->n_edges; i++)
        if (b->edges_ns[i] <= b->edges_ns[i - 1]) return 0;
    return 1;
}

/* Write the header, scales and edges (fp_accel_header_size(b) bytes).  b->samples unused. */
static inline size_t fp_accel_begin(fp_accel_stream_t *s, const fp_accel_block_t *b, uint8_t *out, size_t cap) {
    size_t n = fp_accel_header_size(b), off;
    uint32_t i;
    if (!fp_accel_valid(b) || cap < n) return 0;
    s->frame_size = FP_ACCEL_BLOCK_SIZE(b->channels, b->samples_per_channel, b->n_edges);
    s->samples_left = b->samples_per_channel * b->channels;
    fp_put_common(out, (uint8_t)FP_TYPE_ACCEL_BLOCK, b->flags, (uint32_t)s->frame_size, b->seq, b->timestamp_us);
    out[20] = b->channels;
    out[21] = 0u;
    fp_put_u16(out + 22, b->n_edges);
    fp_put_u32(out + 24, b->samples_per_channel);
    fp_put_f32(out + 28, b->sample_rate_hz);
    fp_put_u32(out + 32, (b->flags & FP_FLAG_SPEED_VALID) ? fp_f32_bits(b->speed_rad_s) : 0u);
    off = FP_ACCEL_FIXED_SIZE;
    for (i = 0; i < b->channels; i++, off += 4u) fp_put_f32(out + off, b->scale[i]);
    for (i = 0; i < b->n_edges; i++, off += 4u) fp_put_u32(out + off, b->edges_ns[i]);
    s->crc = FP_CRC32_UPDATE(FP_CRC32_INIT, out, n);
    return n;
}

/* Append `count` interleaved int16 samples as little-endian bytes (2*count bytes). */
static inline size_t fp_accel_put_samples(fp_accel_stream_t *s, const int16_t *samples, size_t count,
                                          uint8_t *out, size_t cap) {
    size_t i;
    if (count > s->samples_left || cap / 2u < count) return 0;
    for (i = 0; i < count; i++) fp_put_u16(out + 2u * i, (uint16_t)samples[i]);
    s->crc = FP_CRC32_UPDATE(s->crc, out, 2u * count);
    s->samples_left -= (uint32_t)count;
    return 2u * count;
}

/* Write the CRC-32 trailer (4 bytes) once every sample has been put. */
static inline size_t fp_accel_end(fp_accel_stream_t *s, uint8_t *out, size_t cap) {
    if (s->samples_left != 0u || cap < FP_CRC_SIZE) return 0;
    fp_put_u32(out, fp_crc32_final(s->crc));
    return FP_CRC_SIZE;
}

/* Whole block in one buffer of at least FP_ACCEL_BLOCK_SIZE(...) bytes. */
static inline size_t fp_encode_accel_block(const fp_accel_block_t *b, uint8_t *out, size_t cap) {
    fp_accel_stream_t s;
    size_t h, n;
    if (!fp_accel_valid(b) || b->samples == NULL) return 0;
    if (cap < FP_ACCEL_BLOCK_SIZE(b->channels, b->samples_per_channel, b->n_edges)) return 0;
    h = fp_accel_begin(&s, b, out, cap);
    n = (size_t)b->samples_per_channel * b->channels;
    h += fp_accel_put_samples(&s, b->samples, n, out + h, cap - h);
    h += fp_accel_end(&s, out + h, cap - h);
    return h;
}

/* ---- 1X summary and status -------------------------------------------------------------- */
static inline int fp_summary_valid(const fp_summary_t *m) {
    uint32_t i;
    if (m->channels < 1u || m->channels > FP_MAX_CHANNELS || m->amplitude == NULL) return 0;
    if ((m->flags & FP_FLAG_KEYPHASOR) && m->phase_steps == NULL) return 0;
    if ((m->flags & FP_FLAG_SPEED_VALID) && !fp_f32_finite(m->speed_rad_s)) return 0;
    for (i = 0; i < m->channels; i++)
        if (!fp_f32_finite(m->amplitude[i]) || m->amplitude[i] < 0.0f) return 0;
    return 1;
}

static inline size_t fp_encode_summary(const fp_summary_t *m, uint8_t *out, size_t cap) {
    size_t n = FP_SUMMARY_SIZE(m->channels), off = FP_SUMMARY_FIXED_SIZE;
    uint32_t i;
    if (!fp_summary_valid(m) || cap < n) return 0;
    fp_put_common(out, (uint8_t)FP_TYPE_SUMMARY_1X, m->flags, (uint32_t)n, m->seq, m->timestamp_us);
    out[20] = m->channels;
    out[21] = 0u;
    fp_put_u16(out + 22, 0u);
    fp_put_u32(out + 24, (m->flags & FP_FLAG_SPEED_VALID) ? fp_f32_bits(m->speed_rad_s) : 0u);
    for (i = 0; i < m->channels; i++, off += FP_SUMMARY_CHANNEL_SIZE) {
        fp_put_f32(out + off, m->amplitude[i]);
        fp_put_u16(out + off + 4u, (m->flags & FP_FLAG_KEYPHASOR) ? m->phase_steps[i] : (uint16_t)0u);
        fp_put_u16(out + off + 6u, 0u);
    }
    fp_put_u32(out + n - FP_CRC_SIZE, fp_crc32(out, n - FP_CRC_SIZE));
    return n;
}

static inline size_t fp_encode_status(const fp_status_t *st, uint8_t *out, size_t cap) {
    if (cap < FP_STATUS_SIZE || st->health > FP_HEALTH_FAULT) return 0;
    fp_put_common(out, (uint8_t)FP_TYPE_STATUS, st->flags, FP_STATUS_SIZE, st->seq, st->timestamp_us);
    out[20] = st->health;
    out[21] = 0u;
    fp_put_u16(out + 22, st->error_bits);
    fp_put_u32(out + 24, st->dropped_samples);
    out[28] = st->fw_major;
    out[29] = st->fw_minor;
    fp_put_u16(out + 30, st->fw_patch);
    fp_put_u32(out + 32, fp_crc32(out, 32u));
    return FP_STATUS_SIZE;
}

/* ---- COBS (0x00 delimiter), byte-identical to Python's `cobs` package ------------------- */

/* One shot: COBS(in) followed by the 0x00 delimiter.  out must not overlap in;
 * cap >= FP_WIRE_MAX(n) always suffices. */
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

/* Streaming COBS for frames larger than RAM allows twice: bytes go out through `emit` in
 * pieces of at most 255 bytes.  State is 260 bytes; no allocation. */
typedef void (*fp_emit_fn)(void *ctx, const uint8_t *data, size_t n);
typedef struct {
    uint8_t block[255]; /* block[0] = code, block[1..] = data */
    uint8_t code;
    uint8_t full;
    fp_emit_fn emit;
    void *ctx;
} fp_cobs_stream_t;

static inline void fp_cobs_begin(fp_cobs_stream_t *c, fp_emit_fn emit, void *ctx) {
    c->code = 1u;
    c->full = 0u;
    c->emit = emit;
    c->ctx = ctx;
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

/* Flush the last block and send the 0x00 delimiter; the stream is ready for the next frame. */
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

/* ---- classic CAN (8-byte messages) ------------------------------------------------------ */
static inline void fp_can_time(fp_can_msg_t *m, uint16_t id, uint32_t seq, uint16_t flags, uint64_t ts) {
    m->id = id;
    m->dlc = 8u;
    m->data[0] = (uint8_t)seq;
    m->data[1] = (uint8_t)flags;
    fp_put_u16(m->data + 2, (uint16_t)ts);
    fp_put_u32(m->data + 4, (uint32_t)(ts >> 16));
}

/* 2 + channels messages in sending order; 0 if invalid (flags >= 0x100, ts >= 2^48, ...). */
static inline size_t fp_can_summary(const fp_summary_t *m, uint8_t node_id, fp_can_msg_t *out, size_t cap) {
    size_t i;
    if (!fp_summary_valid(m) || node_id > FP_CAN_MAX_NODE_ID || cap < 2u + (size_t)m->channels) return 0;
    if (m->flags > 0xFFu || (m->timestamp_us >> 48) != 0u) return 0;
    out[0].id = (uint16_t)(FP_CAN_SUMMARY_HEAD + node_id);
    out[0].dlc = 8u;
    fp_put_u32(out[0].data, m->seq);
    fp_put_u32(out[0].data + 4, (m->flags & FP_FLAG_SPEED_VALID) ? fp_f32_bits(m->speed_rad_s) : 0u);
    fp_can_time(&out[1], (uint16_t)(FP_CAN_SUMMARY_TIME + node_id), m->seq, m->flags, m->timestamp_us);
    for (i = 0; i < m->channels; i++) {
        fp_can_msg_t *c = &out[2u + i];
        c->id = (uint16_t)(FP_CAN_SUMMARY_CHANNEL + node_id);
        c->dlc = 8u;
        c->data[0] = (uint8_t)m->seq;
        c->data[1] = (uint8_t)((m->channels << 4) | i);
        fp_put_u16(c->data + 2, (m->flags & FP_FLAG_KEYPHASOR) ? m->phase_steps[i] : (uint16_t)0u);
        fp_put_f32(c->data + 4, m->amplitude[i]);
    }
    return 2u + (size_t)m->channels;
}

/* 3 messages in sending order; 0 if invalid. */
static inline size_t fp_can_status(const fp_status_t *st, uint8_t node_id, fp_can_msg_t *out, size_t cap) {
    if (node_id > FP_CAN_MAX_NODE_ID || cap < 3u || st->flags > 0xFFu || (st->timestamp_us >> 48) != 0u ||
        st->health > FP_HEALTH_FAULT)
        return 0;
    out[0].id = (uint16_t)(FP_CAN_STATUS_HEAD + node_id);
    out[0].dlc = 8u;
    fp_put_u32(out[0].data, st->seq);
    fp_put_u32(out[0].data + 4, st->dropped_samples);
    fp_can_time(&out[1], (uint16_t)(FP_CAN_STATUS_TIME + node_id), st->seq, st->flags, st->timestamp_us);
    out[2].id = (uint16_t)(FP_CAN_STATUS_INFO + node_id);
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
