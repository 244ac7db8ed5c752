/*
 * Test harness for firmware_protocol/c/fp_protocol.h, compiled by test_protocol_c.py.
 *
 *   fp_vector_check --constants       print the header's constants ("NAME value" lines)
 *   fp_vector_check --cobs            per stdin line of hex: "ONESHOT hex", "STREAM hex" and
 *                                     "DECODE hex" (COBS-decoding the one-shot output again)
 *   fp_vector_check --misuse          API misuse checks (end after a failed begin, ...)
 *   fp_vector_check --timesync        clock discipline: stdin "S host latch delay period" (a sync),
 *                                     "C now" (the loss check), "H local"; one state line each
 *   fp_vector_check DIR NAME          encode DIR/NAME.vec with the C encoder; print
 *                                     FRAME/WIRE/CAN hex lines and one CHECK line per
 *                                     comparison with DIR/NAME.frame, .wire, .can
 * Version-2 vectors use the unsuffixed encoders, version-1 vectors the *_v1 ones; host
 * messages are decoded with fp_decode_host (the node's side) and their fields printed.
 * Exit status: 0 all checks OK, 1 a mismatch, 2 bad input, 3 vector skipped (invalid type).
 * Only static buffers: the same no-allocation rule as firmware.
 */
#include "fp_protocol.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_VALUES (FP_MAX_FRAME_BYTES / 2u)
#define WIRE_CAP FP_WIRE_MAX(FP_MAX_FRAME_BYTES)

static int16_t g_samples[MAX_VALUES];
static uint32_t g_edges[FP_MAX_KEYPHASOR_EDGES];
static float g_scale[FP_MAX_CHANNELS], g_amp[FP_MAX_CHANNELS];
static uint16_t g_phase[FP_MAX_CHANNELS];
static fp_channel_t g_ch[FP_MAX_CHANNELS];
static fp_sensor_info_t g_sensors[FP_MAX_CHANNELS];
static uint8_t g_frame[FP_MAX_FRAME_BYTES], g_frame2[FP_MAX_FRAME_BYTES], g_expect[WIRE_CAP];
static uint8_t g_wire[WIRE_CAP], g_wire2[WIRE_CAP], g_wire3[WIRE_CAP];
static char g_text[4096], g_can_expect[4096];

typedef struct {
    uint8_t *buf;
    size_t len, cap;
    int overflow;
} sink_t;

static void sink_emit(void *ctx, const uint8_t *data, size_t n) {
    sink_t *s = (sink_t *)ctx;
    if (s->len + n > s->cap) {
        s->overflow = 1;
        return;
    }
    memcpy(s->buf + s->len, data, n);
    s->len += n;
}

static int next_tok(FILE *f, char *tok) {
    while (fscanf(f, "%255s", tok) == 1) {
        if (tok[0] != '#') return 1;
        if (fscanf(f, "%*[^\n]") < 0) return 0; /* rest of a comment line */
    }
    return 0;
}

static unsigned long long tok_u(FILE *f) {
    char tok[256];
    if (!next_tok(f, tok)) {
        fprintf(stderr, "unexpected end of vector\n");
        exit(2);
    }
    return strtoull(tok, NULL, 0);
}

static long tok_i(FILE *f) {
    char tok[256];
    if (!next_tok(f, tok)) exit(2);
    return strtol(tok, NULL, 0);
}

/* float or "none"; returns 0 for none */
static int tok_f(FILE *f, float *out) {
    char tok[256];
    if (!next_tok(f, tok)) exit(2);
    if (strcmp(tok, "none") == 0) return 0;
    *out = (float)strtod(tok, NULL); /* hex literal of a float32 value: exact */
    return 1;
}

/* "count v..." or "none"; returns -1 for none */
static long tok_count(FILE *f, long max) {
    char tok[256];
    long n;
    if (!next_tok(f, tok)) exit(2);
    if (strcmp(tok, "none") == 0) return -1;
    n = strtol(tok, NULL, 0);
    if (n < 0 || n > max) {
        fprintf(stderr, "count %ld out of range\n", n);
        exit(2);
    }
    return n;
}

/* a text field given as hex bytes of ASCII, or "-" for empty */
static void tok_text(FILE *f, char *dst) {
    char tok[256];
    size_t i;
    memset(dst, 0, FP_TEXT_SIZE);
    if (!next_tok(f, tok)) exit(2);
    if (strcmp(tok, "-") == 0) return;
    for (i = 0; tok[2 * i] && tok[2 * i + 1] && i < FP_TEXT_SIZE; i++) {
        char byte[3] = {tok[2 * i], tok[2 * i + 1], 0};
        dst[i] = (char)strtol(byte, NULL, 16);
    }
}

static size_t read_file(const char *path, uint8_t *buf, size_t cap, int *found) {
    FILE *f = fopen(path, "rb");
    size_t n;
    *found = f != NULL;
    if (!f) return 0;
    n = fread(buf, 1, cap, f);
    fclose(f);
    return n;
}

static void print_hex(const char *tag, const uint8_t *p, size_t n) {
    size_t i;
    printf("%s ", tag);
    for (i = 0; i < n; i++) printf("%02x", p[i]);
    printf("\n");
}

static int g_fail = 0;
static void check(const char *what, int ok) {
    printf("CHECK %s %s\n", what, ok ? "OK" : "MISMATCH");
    if (!ok) g_fail = 1;
}

static void print_constants(void) {
#define C(x) printf("%s %lu\n", #x, (unsigned long)(x))
#define D(x) printf("%s %.17g\n", #x, (double)(x))
    C(FP_PROTOCOL_VERSION); C(FP_TYPE_ACCEL_BLOCK); C(FP_TYPE_SUMMARY_1X); C(FP_TYPE_STATUS);
    C(FP_TYPE_DEVICE_INFO); C(FP_TYPE_REQUEST_DEVICE_INFO); C(FP_TYPE_SET_CONFIG); C(FP_TYPE_TIME_SYNC); C(FP_TYPE_POLL);
    C(FP_POLL_MIN_WIRE_BYTES);
    C(FP_FLAG_SPEED_VALID); C(FP_FLAG_KEYPHASOR); C(FP_FLAG_CLIPPED); C(FP_FLAG_TIME_SYNCED);
    C(FP_FLAG_PHASE_LEAD); C(FP_FLAG_KP_FALLING_EDGE); C(FP_FLAG_REVERSE_ROTATION); C(FP_FLAG_POLLED);
    C(FP_HEALTH_OK); C(FP_HEALTH_DEGRADED); C(FP_HEALTH_FAULT);
    C(FP_ERR_ADC_OVERRUN); C(FP_ERR_CLOCK_UNSYNCED); C(FP_ERR_KEYPHASOR_LOST); C(FP_ERR_OVER_TEMPERATURE);
    C(FP_ERR_SUPPLY_LOW); C(FP_ERR_CONFIG_ERROR); C(FP_ERR_SELF_TEST_FAILED); C(FP_ERR_TX_OVERFLOW);
    C(FP_ERR_SENSOR_FAULT);
    C(FP_QUANTITY_ACCELERATION); C(FP_QUANTITY_VELOCITY); C(FP_QUANTITY_DISPLACEMENT);
    C(FP_CH_CLIPPED); C(FP_CH_DELAY_COMPENSATED);
    C(FP_FAULT_NONE); C(FP_FAULT_OPEN); C(FP_FAULT_SHORT); C(FP_FAULT_OTHER);
    C(FP_SENSOR_UNKNOWN); C(FP_SENSOR_IEPE_ACCELEROMETER); C(FP_SENSOR_MEMS_ACCELEROMETER);
    C(FP_SENSOR_VELOCITY_SENSOR); C(FP_SENSOR_PROXIMITY_PROBE);
    C(FP_AXIS_UNKNOWN); C(FP_AXIS_RADIAL); C(FP_AXIS_AXIAL);
    C(FP_COMMON_HEADER_SIZE); C(FP_COMMON_HEADER_V2_SIZE); C(FP_CRC_SIZE); C(FP_ACCEL_FIXED_SIZE);
    C(FP_ACCEL_CHANNEL_SIZE); C(FP_SUMMARY_FIXED_SIZE); C(FP_SUMMARY_CHANNEL_SIZE); C(FP_STATUS_SIZE);
    C(FP_DEVICE_INFO_FIXED_SIZE); C(FP_DEVICE_INFO_CHANNEL_SIZE); C(FP_TEXT_SIZE);
    C(FP_ACCEL_FIXED_SIZE_V1); C(FP_SUMMARY_FIXED_SIZE_V1); C(FP_SUMMARY_CHANNEL_SIZE_V1); C(FP_STATUS_SIZE_V1);
    C(FP_MAX_FRAME_BYTES); C(FP_MAX_CHANNELS); C(FP_MAX_KEYPHASOR_EDGES); C(FP_PHASE_STEPS);
    C(FP_MAX_NODE_ADDRESS); C(FP_BROADCAST_NODE); C(FP_MAX_QUALITY_PCT);
    D(FP_SAMPLE_RATE_MIN_HZ); D(FP_SAMPLE_RATE_MAX_HZ); D(FP_MAX_SPEED_RAD_S); D(FP_SCALE_MIN); D(FP_SCALE_MAX);
    D(FP_MAX_AMPLITUDE); D(FP_MAX_GROUP_DELAY_S); D(FP_WINDOW_MIN_S); D(FP_WINDOW_MAX_S); D(FP_SENSITIVITY_MIN);
    D(FP_SENSITIVITY_MAX); D(FP_MAX_EDGE_SPAN_NS);
    C(FP_CAN_BASE_DEFAULT); C(FP_CAN_MAX_NODE_ID); C(FP_CAN_ISOTP_NODE_TX_OFFSET); C(FP_CAN_ISOTP_HOST_TX_OFFSET);
    C(FP_MUX_SUMMARY_HEAD); C(FP_MUX_SUMMARY_TIME); C(FP_MUX_SUMMARY_BOOT); C(FP_MUX_SUMMARY_SPEED);
    C(FP_MUX_SUMMARY_WINDOW); C(FP_MUX_SUMMARY_CHANNEL); C(FP_MUX_SUMMARY_CHANNEL_INFO); C(FP_MUX_STATUS_HEAD);
    C(FP_MUX_STATUS_TIME); C(FP_MUX_STATUS_BOOT); C(FP_MUX_STATUS_INFO); C(FP_MUX_STATUS_DROPPED);
    C(FP_CAN_V1_MAX_NODE_ID); C(FP_CAN_V1_SUMMARY_HEAD); C(FP_CAN_V1_SUMMARY_TIME); C(FP_CAN_V1_SUMMARY_CHANNEL);
    C(FP_CAN_V1_STATUS_HEAD); C(FP_CAN_V1_STATUS_TIME); C(FP_CAN_V1_STATUS_INFO); C(FP_CAN_V1_ISOTP_SENSOR_TX);
    C(FP_CAN_V1_ISOTP_HOST_TX);
    C(FP_WIRE_MAX(FP_MAX_FRAME_BYTES)); C(FP_WIRE_MAX_V1(FP_MAX_FRAME_BYTES));
    C(FP_SYNC_AGREE_US); C(FP_SYNC_STEP_US); C(FP_SYNC_AGREE_COUNT); C(FP_SYNC_LOSS_PERIODS); C(FP_SYNC_SLEW_DIV);
    printf("sizeof(fp_cobs_stream_t) %lu\n", (unsigned long)sizeof(fp_cobs_stream_t));
    printf("sizeof(void*) %lu\n", (unsigned long)sizeof(void *));
#undef C
#undef D
}

static int hexval(int ch) {
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
    return -1;
}

/* COBS cross-check: one-shot and streaming (in 3-byte pieces) encodings of each input line */
static int cobs_lines(void) {
    static char line[2u * 4096u + 16u];
    while (fgets(line, sizeof line, stdin)) {
        size_t n = 0, k, nwire;
        sink_t sink = {g_wire2, 0, sizeof g_wire2, 0};
        fp_cobs_stream_t cs;
        for (k = 0; hexval(line[k]) >= 0 && hexval(line[k + 1]) >= 0; k += 2)
            g_frame[n++] = (uint8_t)(hexval(line[k]) * 16 + hexval(line[k + 1]));
        {   /* an exactly sized heap buffer: AddressSanitizer sees any write past it */
            uint8_t *exact = (uint8_t *)malloc(FP_WIRE_MAX_V1(n));
            if (!exact) return 2;
            nwire = fp_cobs_encode(g_frame, n, exact, FP_WIRE_MAX_V1(n));
            memcpy(g_wire, exact, nwire);
            if (nwire == 0 || fp_cobs_encode(g_frame, n, exact, nwire - 1u) != 0) {
                free(exact);
                return 1; /* must fit FP_WIRE_MAX_V1(n), and must refuse a buffer one byte short */
            }
            free(exact);
        }
        print_hex("ONESHOT", g_wire, nwire);
        fp_cobs_begin_v1(&cs, sink_emit, &sink);
        for (k = 0; k < n; k += 3u) fp_cobs_put(&cs, g_frame + k, n - k < 3u ? n - k : 3u);
        fp_cobs_end(&cs);
        print_hex("STREAM", g_wire2, sink.len);
        if (nwire > FP_WIRE_MAX_V1(n)) return 1;
        {
            size_t got = 0;
            if (!fp_cobs_decode(g_wire, nwire - 1u, g_frame2, sizeof g_frame2, &got)) return 1;
            print_hex("DECODE", g_frame2, got);
        }
    }
    return 0;
}

static int timesync_lines(void) {
    fp_timesync_t t;
    char line[256];
    fp_timesync_init(&t);
    while (fgets(line, sizeof line, stdin)) {
        unsigned long long a = 0, b = 0, c = 0, d = 0;
        if (line[0] == 'S' && sscanf(line + 1, "%llu %llu %llu %llu", &a, &b, &c, &d) == 4) {
            int stepped = 0;
            long long err = (long long)fp_timesync_update(&t, (uint64_t)a, (uint64_t)b, (uint32_t)c, (uint32_t)d,
                                                          &stepped);
            printf("S %lld %d %lld %lu %u\n", err, stepped, (long long)t.offset_us, (unsigned long)t.agree,
                   (unsigned)t.synced);
        } else if (line[0] == 'C' && sscanf(line + 1, "%llu", &a) == 1) {
            fp_timesync_check(&t, (uint64_t)a);
            printf("C %lld %lu %u\n", (long long)t.offset_us, (unsigned long)t.agree, (unsigned)t.synced);
        } else if (line[0] == 'H' && sscanf(line + 1, "%llu", &a) == 1) {
            printf("H %llu\n", (unsigned long long)fp_timesync_host_us(&t, (uint64_t)a));
        } else {
            return 2;
        }
    }
    return 0;
}

/* API misuse: what a node gets when it ignores a return value (exit 0 = all refused cleanly) */
static int misuse(void) {
    fp_accel_stream_t s;
    fp_accel_block_t bad;
    uint8_t out[64];
    int16_t samples[2] = {1, 2};
    float scale = 0.01f;
    memset(&s, 0, sizeof s);
    memset(&bad, 0, sizeof bad); /* zero channels: invalid */
    bad.scale = &scale;
    check("begin_refuses_invalid", fp_accel_begin(&s, &bad, out, sizeof out) == 0);
    check("end_after_failed_begin", fp_accel_end(&s, out, sizeof out) == 0);
    check("put_after_failed_begin", fp_accel_put_samples(&s, samples, 2, out, sizeof out) == 0);
    memset(&s, 0, sizeof s);
    check("end_on_zeroed_state", fp_accel_end(&s, out, sizeof out) == 0);
    bad.channels = 1;
    bad.samples_per_channel = 2;
    bad.sample_rate_hz = 5120.0f;
    bad.samples = samples;
    check("one_channel_block_ok", fp_encode_accel_block(&bad, g_frame, sizeof g_frame) > 0);
    check("end_twice", fp_accel_begin(&s, &bad, g_frame, sizeof g_frame) > 0 &&
                           fp_accel_put_samples(&s, samples, 2, g_frame2, sizeof g_frame2) == 4 &&
                           fp_accel_end(&s, g_frame2, sizeof g_frame2) == 4 && fp_accel_end(&s, g_frame2, 4) == 0);
    bad.sample_rate_hz = 1e-30f; /* finite but implausible */
    check("implausible_rate", fp_encode_accel_block(&bad, g_frame, sizeof g_frame) == 0);
    bad.sample_rate_hz = 3.4e38f;
    check("implausible_rate_high", fp_encode_accel_block(&bad, g_frame, sizeof g_frame) == 0);
    bad.sample_rate_hz = 5120.0f;
    scale = 3e38f;
    check("implausible_scale", fp_encode_accel_block(&bad, g_frame, sizeof g_frame) == 0);
    scale = 0.01f;
    bad.flags = FP_FLAG_SPEED_VALID;
    bad.speed_rad_s = 1e30f;
    check("implausible_speed", fp_encode_accel_block(&bad, g_frame, sizeof g_frame) == 0);
    bad.speed_rad_s = -1.0f;
    check("negative_speed_v2", fp_encode_accel_block(&bad, g_frame, sizeof g_frame) == 0);
    check("negative_speed_v1_ok", fp_encode_accel_block_v1(&bad, g_frame, sizeof g_frame) > 0);
    {
        uint32_t late = 500000u; /* 2 samples at 5120 Hz last 390625 ns */
        bad.flags = FP_FLAG_KEYPHASOR;
        bad.n_edges = 1;
        bad.edges_ns = &late;
        check("edge_after_block", fp_encode_accel_block(&bad, g_frame, sizeof g_frame) == 0);
        late = 390624u;
        check("edge_inside_block", fp_encode_accel_block(&bad, g_frame, sizeof g_frame) > 0);
        bad.n_edges = 0;
        bad.samples_per_channel = 1;
        bad.sample_rate_hz = 0.2f; /* 5 s > 2^32 ns: edges could not be expressed */
        check("long_block_with_keyphasor", fp_encode_accel_block(&bad, g_frame, sizeof g_frame) == 0);
    }
    return g_fail;
}

static void print_can(const fp_can_msg_t *msgs, size_t nmsgs) {
    size_t len = 0, i, k;
    for (i = 0; i < nmsgs; i++) {
        len += (size_t)snprintf(g_text + len, sizeof g_text - len, "0x%03x ", (unsigned)msgs[i].id);
        for (k = 0; k < msgs[i].dlc; k++)
            len += (size_t)snprintf(g_text + len, sizeof g_text - len, "%02x", msgs[i].data[k]);
        len += (size_t)snprintf(g_text + len, sizeof g_text - len, "\n");
        printf("CAN 0x%03x %u ", (unsigned)msgs[i].id, (unsigned)msgs[i].dlc);
        for (k = 0; k < msgs[i].dlc; k++) printf("%02x", msgs[i].data[k]);
        printf("\n");
    }
}

int main(int argc, char **argv) {
    char path[1024], tok[256], type[256] = "";
    FILE *f;
    fp_accel_block_t blk;
    fp_summary_t sum;
    fp_status_t st;
    fp_device_info_t info;
    fp_host_msg_t host;
    fp_can_msg_t msgs[5u + 2u * FP_MAX_CHANNELS];
    size_t nframe = 0, nmsgs = 0, i;
    long node = -1, version = 1;
    int is_accel = 0, is_summary = 0, is_status = 0, is_info = 0, is_host = 0, found;

    if (argc == 2 && strcmp(argv[1], "--constants") == 0) {
        print_constants();
        return 0;
    }
    if (argc == 2 && strcmp(argv[1], "--cobs") == 0) return cobs_lines();
    if (argc == 2 && strcmp(argv[1], "--misuse") == 0) return misuse();
    if (argc == 2 && strcmp(argv[1], "--timesync") == 0) return timesync_lines();
    if (argc != 3) {
        fprintf(stderr, "usage: %s DIR NAME | --constants | --cobs | --misuse\n", argv[0]);
        return 2;
    }
    memset(&blk, 0, sizeof blk);
    memset(&sum, 0, sizeof sum);
    memset(&st, 0, sizeof st);
    memset(&info, 0, sizeof info);
    memset(&host, 0, sizeof host);
    memset(g_ch, 0, sizeof g_ch);
    for (i = 0; i < FP_MAX_CHANNELS; i++) g_ch[i].quantity = FP_QUANTITY_ACCELERATION;
    snprintf(path, sizeof path, "%s/%s.vec", argv[1], argv[2]);
    f = fopen(path, "r");
    if (!f) {
        fprintf(stderr, "cannot open %s\n", path);
        return 2;
    }
    while (next_tok(f, tok) && strcmp(tok, "end") != 0) {
        if (strcmp(tok, "name") == 0) {
            if (!next_tok(f, tok)) return 2;
        } else if (strcmp(tok, "type") == 0) {
            if (!next_tok(f, type)) return 2;
            is_accel = strcmp(type, "accel_block") == 0;
            is_summary = strcmp(type, "summary_1x") == 0;
            is_status = strcmp(type, "status") == 0;
            is_info = strcmp(type, "device_info") == 0;
            is_host = strcmp(type, "request_device_info") == 0 || strcmp(type, "set_config") == 0 ||
                      strcmp(type, "time_sync") == 0 || strcmp(type, "poll") == 0;
            if (!is_accel && !is_summary && !is_status && !is_info && !is_host) {
                printf("SKIP %s (%s)\n", argv[2], type);
                fclose(f);
                return 3;
            }
        } else if (strcmp(tok, "version") == 0) {
            version = tok_i(f);
        } else if (strcmp(tok, "seq") == 0) {
            blk.seq = sum.seq = st.seq = info.seq = host.seq = (uint32_t)tok_u(f);
        } else if (strcmp(tok, "timestamp_us") == 0) {
            blk.timestamp_us = sum.timestamp_us = st.timestamp_us = info.timestamp_us = host.timestamp_us =
                (uint64_t)tok_u(f);
        } else if (strcmp(tok, "flags") == 0) {
            blk.flags = sum.flags = st.flags = info.flags = host.flags = (uint16_t)tok_u(f);
        } else if (strcmp(tok, "boot_id") == 0) {
            blk.boot_id = sum.boot_id = st.boot_id = info.boot_id = host.boot_id = (uint32_t)tok_u(f);
        } else if (strcmp(tok, "node") == 0) {
            blk.node = sum.node = st.node = info.node = host.node = (uint8_t)tok_u(f);
        } else if (strcmp(tok, "node_id") == 0) {
            node = tok_i(f);
        } else if (strcmp(tok, "sample_rate_hz") == 0) {
            (void)tok_f(f, &blk.sample_rate_hz);
            info.sample_rate_hz = host.sample_rate_hz = blk.sample_rate_hz;
        } else if (strcmp(tok, "speed_rad_s") == 0) {
            float v = 0.0f;
            if (tok_f(f, &v)) { /* the flag says whether the field is sent */
                blk.flags |= FP_FLAG_SPEED_VALID;
                sum.flags |= FP_FLAG_SPEED_VALID;
            }
            blk.speed_rad_s = sum.speed_rad_s = v;
        } else if (strcmp(tok, "scale") == 0) {
            long n = tok_count(f, FP_MAX_CHANNELS);
            for (i = 0; i < (size_t)n; i++) (void)tok_f(f, &g_scale[i]);
            blk.scale = g_scale;
        } else if (strcmp(tok, "keyphasor_ns") == 0) {
            long n = tok_count(f, FP_MAX_KEYPHASOR_EDGES);
            if (n >= 0) {
                blk.flags |= FP_FLAG_KEYPHASOR;
                for (i = 0; i < (size_t)n; i++) g_edges[i] = (uint32_t)tok_u(f);
                blk.n_edges = (uint16_t)n;
                blk.edges_ns = g_edges;
            }
        } else if (strcmp(tok, "samples") == 0) {
            unsigned long long n = tok_u(f), c = tok_u(f);
            if (c < 1u || c > FP_MAX_CHANNELS || n * c > MAX_VALUES) return 2;
            for (i = 0; i < (size_t)(n * c); i++) g_samples[i] = (int16_t)tok_i(f);
            blk.samples_per_channel = (uint32_t)n;
            blk.channels = (uint8_t)c;
            blk.samples = g_samples;
        } else if (strcmp(tok, "samples_lost") == 0) {
            blk.samples_lost = (uint32_t)tok_u(f);
        } else if (strcmp(tok, "quantity") == 0) {
            long n = tok_count(f, FP_MAX_CHANNELS);
            for (i = 0; i < (size_t)n; i++) g_ch[i].quantity = (uint8_t)tok_u(f);
            blk.ch = sum.ch = g_ch;
        } else if (strcmp(tok, "group_delay_s") == 0) {
            long n = tok_count(f, FP_MAX_CHANNELS);
            for (i = 0; i < (size_t)n; i++) (void)tok_f(f, &g_ch[i].group_delay_s);
        } else if (strcmp(tok, "delay_compensated") == 0 || strcmp(tok, "clipped") == 0) {
            uint8_t bit = tok[0] == 'd' ? FP_CH_DELAY_COMPENSATED : FP_CH_CLIPPED;
            long n = tok_count(f, FP_MAX_CHANNELS);
            for (i = 0; i < (size_t)n; i++)
                if (tok_u(f)) g_ch[i].channel_flags |= bit;
        } else if (strcmp(tok, "sensor_fault") == 0) {
            long n = tok_count(f, FP_MAX_CHANNELS);
            for (i = 0; i < (size_t)n; i++) g_ch[i].sensor_fault = (uint8_t)tok_u(f);
        } else if (strcmp(tok, "quality_pct") == 0) {
            long n = tok_count(f, FP_MAX_CHANNELS);
            for (i = 0; i < (size_t)n; i++) g_ch[i].quality_pct = (uint8_t)tok_u(f);
        } else if (strcmp(tok, "window_s") == 0) {
            (void)tok_f(f, &sum.window_s);
        } else if (strcmp(tok, "revolutions") == 0) {
            sum.revolutions = (uint16_t)tok_u(f);
        } else if (strcmp(tok, "amplitude") == 0) {
            long n = tok_count(f, FP_MAX_CHANNELS);
            for (i = 0; i < (size_t)n; i++) (void)tok_f(f, &g_amp[i]);
            sum.channels = (uint8_t)n;
            sum.amplitude = g_amp;
        } else if (strcmp(tok, "phase_steps") == 0) {
            long n = tok_count(f, FP_MAX_CHANNELS);
            if (n >= 0) {
                for (i = 0; i < (size_t)n; i++) g_phase[i] = (uint16_t)tok_u(f);
                sum.flags |= FP_FLAG_KEYPHASOR;
                sum.phase_steps = g_phase;
            }
        } else if (strcmp(tok, "health") == 0) {
            st.health = (uint8_t)tok_u(f);
        } else if (strcmp(tok, "error_bits") == 0) {
            st.error_bits = (uint16_t)tok_u(f);
        } else if (strcmp(tok, "dropped_samples") == 0) {
            st.dropped_samples = (uint32_t)tok_u(f);
        } else if (strcmp(tok, "channel_faults") == 0) {
            st.channel_faults = (uint8_t)tok_u(f);
        } else if (strcmp(tok, "firmware_version") == 0) {
            st.fw_major = info.fw_major = (uint8_t)tok_u(f);
            st.fw_minor = info.fw_minor = (uint8_t)tok_u(f);
            st.fw_patch = info.fw_patch = (uint16_t)tok_u(f);
        } else if (strcmp(tok, "node_serial") == 0) {
            tok_text(f, info.node_serial);
        } else if (strcmp(tok, "samples_per_channel") == 0) {
            info.samples_per_channel = host.samples_per_channel = (uint32_t)tok_u(f);
        } else if (strcmp(tok, "info_period_s") == 0) {
            info.info_period_s = (uint16_t)tok_u(f);
        } else if (strcmp(tok, "sync_period_ms") == 0) {
            host.sync_period_ms = (uint32_t)tok_u(f);
        } else if (strcmp(tok, "max_wire_bytes") == 0) {
            host.max_wire_bytes = (uint32_t)tok_u(f);
        } else if (strcmp(tok, "max_frames") == 0) {
            host.max_frames = (uint16_t)tok_u(f);
        } else if (strcmp(tok, "channel_info") == 0) {
            long n = tok_count(f, FP_MAX_CHANNELS);
            for (i = 0; i < (size_t)n; i++) {
                g_sensors[i].sensor_type = (uint8_t)tok_u(f);
                g_sensors[i].quantity = (uint8_t)tok_u(f);
                g_sensors[i].axis = (uint8_t)tok_u(f);
                (void)tok_f(f, &g_sensors[i].sensitivity_v_per_unit);
                (void)tok_f(f, &g_sensors[i].angle_rad);
                tok_text(f, g_sensors[i].sensor_serial);
                tok_text(f, g_sensors[i].location);
            }
            info.channels = (uint8_t)n;
            info.sensors = g_sensors;
        } else {
            fprintf(stderr, "unknown key %s\n", tok);
            fclose(f);
            return 2;
        }
    }
    fclose(f);
    snprintf(path, sizeof path, "%s/%s.frame", argv[1], argv[2]);
    i = read_file(path, g_expect, sizeof g_expect, &found);

    if (is_host) { /* the node's side: decode the host message and print what it holds */
        uint8_t want_type = strcmp(type, "set_config") == 0  ? (uint8_t)FP_TYPE_SET_CONFIG
                            : strcmp(type, "time_sync") == 0 ? (uint8_t)FP_TYPE_TIME_SYNC
                            : strcmp(type, "poll") == 0      ? (uint8_t)FP_TYPE_POLL
                                                             : (uint8_t)FP_TYPE_REQUEST_DEVICE_INFO;
        fp_host_msg_t got;
        int ok = found && fp_decode_host(g_expect, i, &got);
        printf("HOST %u %lu %llu %lu %u %u %.9g %lu %lu %lu %u\n", (unsigned)got.type, (unsigned long)got.seq,
               (unsigned long long)got.timestamp_us, (unsigned long)got.boot_id, (unsigned)got.node,
               (unsigned)got.flags, (double)got.sample_rate_hz, (unsigned long)got.samples_per_channel,
               (unsigned long)got.sync_period_ms, (unsigned long)got.max_wire_bytes, (unsigned)got.max_frames);
        check("host_decode", ok && got.type == want_type && got.seq == host.seq &&
                                 got.timestamp_us == host.timestamp_us && got.boot_id == host.boot_id &&
                                 got.node == host.node && got.flags == host.flags &&
                                 got.sample_rate_hz == host.sample_rate_hz &&
                                 got.samples_per_channel == host.samples_per_channel &&
                                 got.sync_period_ms == host.sync_period_ms &&
                                 got.max_wire_bytes == host.max_wire_bytes && got.max_frames == host.max_frames);
        if (ok && got.type == FP_TYPE_POLL) { /* the turn books whole frames until a budget runs out */
            fp_poll_turn_t turn;
            fp_host_msg_t turn_msg;
            uint32_t sent = 0u, wire = 0u;
            fp_poll_turn_begin(&turn, &got);
            while (sent < 70000u && fp_poll_turn_take(&turn, 18575u)) { /* default block, worst-case wire */
                sent++;
                wire += 18575u;
            }
            printf("TURN %lu\n", (unsigned long)sent);
            { /* a POLL for every node (255) or without room for the status is refused, CRC or not */
                uint8_t bad[40];
                memcpy(bad, g_expect, sizeof bad);
                bad[24] = 255u;
                fp_put_u32(bad + 36, fp_crc32(bad, 36));
                check("poll_refuses_broadcast", !fp_decode_host(bad, sizeof bad, &turn_msg));
                memcpy(bad, g_expect, sizeof bad);
                fp_put_u32(bad + 28, FP_POLL_MIN_WIRE_BYTES - 1u);
                fp_put_u32(bad + 36, fp_crc32(bad, 36));
                check("poll_refuses_small_budget", !fp_decode_host(bad, sizeof bad, &turn_msg));
                memcpy(bad, g_expect, sizeof bad);
                fp_put_u32(bad + 28, FP_POLL_MIN_WIRE_BYTES);
                fp_put_u32(bad + 36, fp_crc32(bad, 36));
                check("poll_takes_least_budget", fp_decode_host(bad, sizeof bad, &turn_msg) &&
                                                     turn_msg.max_wire_bytes == FP_POLL_MIN_WIRE_BYTES);
            }
            check("poll_turn_budget", sent <= got.max_frames && wire + FP_POLL_MIN_WIRE_BYTES <= got.max_wire_bytes &&
                                          (sent == got.max_frames ||
                                           wire + 18575u + FP_POLL_MIN_WIRE_BYTES > got.max_wire_bytes));
        }
        g_expect[i / 2u] ^= 0x01u; /* any damaged byte: refused */
        check("host_decode_refuses_damage", !fp_decode_host(g_expect, i, &got));
        g_expect[i / 2u] ^= 0x01u;
        {   /* and through the serial wire: 0x00, COBS, 0x00 */
            size_t nw, got_len = 0;
            snprintf(path, sizeof path, "%s/%s.wire", argv[1], argv[2]);
            nw = read_file(path, g_wire, sizeof g_wire, &found);
            check("host_wire_decode", found && nw >= 3u && g_wire[0] == 0u && g_wire[nw - 1u] == 0u &&
                                          fp_cobs_decode(g_wire + 1, nw - 2u, g_frame, sizeof g_frame, &got_len) &&
                                          got_len == i && memcmp(g_frame, g_expect, i) == 0);
        }
        return g_fail;
    }

    /* one-shot frame encoders */
    if (is_accel) nframe = (version >= 2 ? fp_encode_accel_block : fp_encode_accel_block_v1)(&blk, g_frame, sizeof g_frame);
    if (is_summary) nframe = (version >= 2 ? fp_encode_summary : fp_encode_summary_v1)(&sum, g_frame, sizeof g_frame);
    if (is_status) nframe = (version >= 2 ? fp_encode_status : fp_encode_status_v1)(&st, g_frame, sizeof g_frame);
    if (is_info) nframe = fp_encode_device_info(&info, g_frame, sizeof g_frame);
    if (nframe == 0) {
        fprintf(stderr, "encoder rejected the vector\n");
        return 2;
    }
    print_hex("FRAME", g_frame, nframe);
    check("frame_oneshot", found && i == nframe && memcmp(g_expect, g_frame, nframe) == 0);
    {   /* again into an exactly sized heap buffer (AddressSanitizer), then one byte short */
        uint8_t *exact = (uint8_t *)malloc(nframe);
        size_t again = 0, short_by_one = 1;
        if (!exact) return 2;
        if (is_accel) {
            size_t (*enc)(const fp_accel_block_t *, uint8_t *, size_t) =
                version >= 2 ? fp_encode_accel_block : fp_encode_accel_block_v1;
            again = enc(&blk, exact, nframe);
            short_by_one = enc(&blk, exact, nframe - 1u);
        }
        if (is_summary) {
            size_t (*enc)(const fp_summary_t *, uint8_t *, size_t) =
                version >= 2 ? fp_encode_summary : fp_encode_summary_v1;
            again = enc(&sum, exact, nframe);
            short_by_one = enc(&sum, exact, nframe - 1u);
        }
        if (is_status) {
            size_t (*enc)(const fp_status_t *, uint8_t *, size_t) =
                version >= 2 ? fp_encode_status : fp_encode_status_v1;
            again = enc(&st, exact, nframe);
            short_by_one = enc(&st, exact, nframe - 1u);
        }
        if (is_info) {
            again = fp_encode_device_info(&info, exact, nframe);
            short_by_one = fp_encode_device_info(&info, exact, nframe - 1u);
        }
        check("frame_exact_buffer", again == nframe && memcmp(exact, g_frame, nframe) == 0 && short_by_one == 0);
        free(exact);
    }

    if (is_accel) { /* streaming block encoder, samples in odd-sized pieces */
        fp_accel_stream_t s;
        size_t off = (version >= 2 ? fp_accel_begin : fp_accel_begin_v1)(&s, &blk, g_frame2, sizeof g_frame2);
        size_t done = 0, total = (size_t)blk.samples_per_channel * blk.channels;
        int ok = off > 0u;
        while (ok && done < total) {
            size_t piece = total - done < 97u ? total - done : 97u;
            size_t k = fp_accel_put_samples(&s, g_samples + done, piece, g_frame2 + off, sizeof g_frame2 - off);
            ok = k == 2u * piece;
            off += k;
            done += piece;
        }
        off += fp_accel_end(&s, g_frame2 + off, sizeof g_frame2 - off);
        check("frame_stream", ok && off == nframe && memcmp(g_frame2, g_frame, nframe) == 0);
    }

    /* serial framing: one-shot, streaming COBS, and the firmware path (streaming block encoder
       feeding streaming COBS through a small buffer); version 2 adds the leading delimiter */
    {
        size_t nwire = version >= 2 ? fp_wire_encode(g_frame, nframe, g_wire, sizeof g_wire)
                                    : fp_cobs_encode(g_frame, nframe, g_wire, sizeof g_wire);
        sink_t sink = {g_wire2, 0, sizeof g_wire2, 0};
        fp_cobs_stream_t cs;
        void (*begin)(fp_cobs_stream_t *, fp_emit_fn, void *) = version >= 2 ? fp_cobs_begin : fp_cobs_begin_v1;
        print_hex("WIRE", g_wire, nwire);
        snprintf(path, sizeof path, "%s/%s.wire", argv[1], argv[2]);
        i = read_file(path, g_expect, sizeof g_expect, &found);
        check("wire_oneshot", nwire > 0 && found && i == nwire && memcmp(g_expect, g_wire, nwire) == 0);
        check("wire_max", nwire <= (version >= 2 ? FP_WIRE_MAX(nframe) : FP_WIRE_MAX_V1(nframe)));
        {
            size_t lead = version >= 2 ? 1u : 0u, got_len = 0;
            check("wire_decode", fp_cobs_decode(g_wire + lead, nwire - lead - 1u, g_frame2, sizeof g_frame2, &got_len) &&
                                     got_len == nframe && memcmp(g_frame2, g_frame, nframe) == 0);
        }

        begin(&cs, sink_emit, &sink);
        for (i = 0; i < nframe; i += 61u) fp_cobs_put(&cs, g_frame + i, nframe - i < 61u ? nframe - i : 61u);
        fp_cobs_end(&cs);
        check("wire_stream", !sink.overflow && sink.len == nwire && memcmp(g_wire2, g_wire, nwire) == 0);

        if (is_accel) {
            sink_t s3 = {g_wire3, 0, sizeof g_wire3, 0};
            fp_accel_stream_t as;
            uint8_t tmp[256];
            size_t total = (size_t)blk.samples_per_channel * blk.channels, done = 0, k;
            int ok;
            k = (version >= 2 ? fp_accel_begin : fp_accel_begin_v1)(&as, &blk, g_frame2, sizeof g_frame2);
            ok = k > 0u; /* header: needs its own RAM */
            begin(&cs, sink_emit, &s3);
            fp_cobs_put(&cs, g_frame2, k);
            while (ok && done < total) {
                size_t piece = total - done < 128u ? total - done : 128u;
                k = fp_accel_put_samples(&as, g_samples + done, piece, tmp, sizeof tmp);
                ok = k > 0u;
                fp_cobs_put(&cs, tmp, k);
                done += piece;
            }
            k = fp_accel_end(&as, tmp, sizeof tmp);
            ok = ok && k > 0u;
            fp_cobs_put(&cs, tmp, k);
            fp_cobs_end(&cs);
            check("wire_firmware_path", ok && !s3.overflow && s3.len == nwire && memcmp(g_wire3, g_wire, nwire) == 0);
        }
    }

    /* classic CAN */
    if (node >= 0 && (is_summary || is_status)) {
        if (version >= 2 && (long)sum.node != node && (long)st.node != node) return 2;
        if (is_summary)
            nmsgs = version >= 2 ? fp_can_summary(&sum, FP_CAN_BASE_DEFAULT, msgs, sizeof msgs / sizeof msgs[0])
                                 : fp_can_summary_v1(&sum, (uint8_t)node, msgs, sizeof msgs / sizeof msgs[0]);
        if (is_status)
            nmsgs = version >= 2 ? fp_can_status(&st, FP_CAN_BASE_DEFAULT, msgs, sizeof msgs / sizeof msgs[0])
                                 : fp_can_status_v1(&st, (uint8_t)node, msgs, sizeof msgs / sizeof msgs[0]);
        print_can(msgs, nmsgs);
        snprintf(path, sizeof path, "%s/%s.can", argv[1], argv[2]);
        i = read_file(path, (uint8_t *)g_can_expect, sizeof g_can_expect - 1u, &found);
        g_can_expect[i] = '\0';
        check("can", nmsgs > 0 && found && strcmp(g_text, g_can_expect) == 0);
    }
    return g_fail;
}
