/*
 * Test harness for firmware_protocol/c/fp_protocol.h, compiled by test_protocol_c.py.
 *
 *   fp_vector_check --constants       print the header's constants ("NAME value" lines)
 *   fp_vector_check --cobs            per stdin line of hex: "ONESHOT hex" and "STREAM hex"
 *   fp_vector_check DIR NAME          encode DIR/NAME.vec with the C encoder; print
 *                                     FRAME/WIRE/CAN hex lines and one CHECK line per
 *                                     comparison with DIR/NAME.frame, .wire, .can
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
    C(FP_PROTOCOL_VERSION); C(FP_TYPE_ACCEL_BLOCK); C(FP_TYPE_SUMMARY_1X); C(FP_TYPE_STATUS);
    C(FP_FLAG_SPEED_VALID); C(FP_FLAG_KEYPHASOR); C(FP_FLAG_CLIPPED); C(FP_FLAG_TIME_SYNCED);
    C(FP_HEALTH_OK); C(FP_HEALTH_DEGRADED); C(FP_HEALTH_FAULT);
    C(FP_ERR_ADC_OVERRUN); C(FP_ERR_CLOCK_UNSYNCED); C(FP_ERR_KEYPHASOR_LOST); C(FP_ERR_OVER_TEMPERATURE);
    C(FP_ERR_SUPPLY_LOW); C(FP_ERR_CONFIG_ERROR); C(FP_ERR_SELF_TEST_FAILED); C(FP_ERR_TX_OVERFLOW);
    C(FP_COMMON_HEADER_SIZE); C(FP_CRC_SIZE); C(FP_ACCEL_FIXED_SIZE); C(FP_SUMMARY_FIXED_SIZE);
    C(FP_SUMMARY_CHANNEL_SIZE); C(FP_STATUS_SIZE); C(FP_MAX_FRAME_BYTES); C(FP_MAX_CHANNELS);
    C(FP_MAX_KEYPHASOR_EDGES); C(FP_PHASE_STEPS); C(FP_CAN_MAX_NODE_ID);
    C(FP_CAN_SUMMARY_HEAD); C(FP_CAN_SUMMARY_TIME); C(FP_CAN_SUMMARY_CHANNEL); C(FP_CAN_STATUS_HEAD);
    C(FP_CAN_STATUS_TIME); C(FP_CAN_STATUS_INFO); C(FP_CAN_ISOTP_SENSOR_TX); C(FP_CAN_ISOTP_HOST_TX);
    C(FP_WIRE_MAX(FP_MAX_FRAME_BYTES));
#undef C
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
            uint8_t *exact = (uint8_t *)malloc(FP_WIRE_MAX(n));
            if (!exact) return 2;
            nwire = fp_cobs_encode(g_frame, n, exact, FP_WIRE_MAX(n));
            memcpy(g_wire, exact, nwire);
            if (nwire == 0 || fp_cobs_encode(g_frame, n, exact, nwire - 1u) != 0) {
                free(exact);
                return 1; /* must fit FP_WIRE_MAX(n), and must refuse a buffer one byte short */
            }
            free(exact);
        }
        print_hex("ONESHOT", g_wire, nwire);
        fp_cobs_begin(&cs, sink_emit, &sink);
        for (k = 0; k < n; k += 3u) fp_cobs_put(&cs, g_frame + k, n - k < 3u ? n - k : 3u);
        fp_cobs_end(&cs);
        print_hex("STREAM", g_wire2, sink.len);
        if (nwire > FP_WIRE_MAX(n)) return 1;
    }
    return 0;
}

int main(int argc, char **argv) {
    char path[1024], tok[256], type[256] = "";
    FILE *f;
    fp_accel_block_t blk;
    fp_summary_t sum;
    fp_status_t st;
    fp_can_msg_t msgs[2u + FP_MAX_CHANNELS];
    size_t nframe = 0, nmsgs = 0, i;
    long node = -1;
    int is_accel = 0, is_summary = 0, is_status = 0, found;

    if (argc == 2 && strcmp(argv[1], "--constants") == 0) {
        print_constants();
        return 0;
    }
    if (argc == 2 && strcmp(argv[1], "--cobs") == 0) return cobs_lines();
    if (argc != 3) {
        fprintf(stderr, "usage: %s DIR NAME | --constants\n", argv[0]);
        return 2;
    }
    memset(&blk, 0, sizeof blk);
    memset(&sum, 0, sizeof sum);
    memset(&st, 0, sizeof st);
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
            if (!is_accel && !is_summary && !is_status) {
                printf("SKIP %s (%s)\n", argv[2], type);
                fclose(f);
                return 3;
            }
        } else if (strcmp(tok, "seq") == 0) {
            blk.seq = sum.seq = st.seq = (uint32_t)tok_u(f);
        } else if (strcmp(tok, "timestamp_us") == 0) {
            blk.timestamp_us = sum.timestamp_us = st.timestamp_us = (uint64_t)tok_u(f);
        } else if (strcmp(tok, "flags") == 0) {
            blk.flags = sum.flags = st.flags = (uint16_t)tok_u(f);
        } else if (strcmp(tok, "node_id") == 0) {
            node = tok_i(f);
        } else if (strcmp(tok, "sample_rate_hz") == 0) {
            (void)tok_f(f, &blk.sample_rate_hz);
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
        } else if (strcmp(tok, "firmware_version") == 0) {
            st.fw_major = (uint8_t)tok_u(f);
            st.fw_minor = (uint8_t)tok_u(f);
            st.fw_patch = (uint16_t)tok_u(f);
        } else {
            fprintf(stderr, "unknown key %s\n", tok);
            fclose(f);
            return 2;
        }
    }
    fclose(f);

    /* one-shot frame encoders */
    if (is_accel) nframe = fp_encode_accel_block(&blk, g_frame, sizeof g_frame);
    if (is_summary) nframe = fp_encode_summary(&sum, g_frame, sizeof g_frame);
    if (is_status) nframe = fp_encode_status(&st, g_frame, sizeof g_frame);
    if (nframe == 0) {
        fprintf(stderr, "encoder rejected the vector\n");
        return 2;
    }
    print_hex("FRAME", g_frame, nframe);
    {   /* again into an exactly sized heap buffer (AddressSanitizer), then one byte short */
        uint8_t *exact = (uint8_t *)malloc(nframe);
        size_t again = 0, short_by_one = 1;
        if (!exact) return 2;
        if (is_accel) {
            again = fp_encode_accel_block(&blk, exact, nframe);
            short_by_one = fp_encode_accel_block(&blk, exact, nframe - 1u);
        }
        if (is_summary) {
            again = fp_encode_summary(&sum, exact, nframe);
            short_by_one = fp_encode_summary(&sum, exact, nframe - 1u);
        }
        if (is_status) {
            again = fp_encode_status(&st, exact, nframe);
            short_by_one = fp_encode_status(&st, exact, nframe - 1u);
        }
        check("frame_exact_buffer", again == nframe && memcmp(exact, g_frame, nframe) == 0 && short_by_one == 0);
        free(exact);
    }
    snprintf(path, sizeof path, "%s/%s.frame", argv[1], argv[2]);
    i = read_file(path, g_expect, sizeof g_expect, &found);
    check("frame_oneshot", found && i == nframe && memcmp(g_expect, g_frame, nframe) == 0);

    if (is_accel) { /* streaming block encoder, samples in odd-sized pieces */
        fp_accel_stream_t s;
        size_t off = fp_accel_begin(&s, &blk, g_frame2, sizeof g_frame2), done = 0;
        size_t total = (size_t)blk.samples_per_channel * blk.channels;
        while (done < total) {
            size_t piece = total - done < 97u ? total - done : 97u;
            off += fp_accel_put_samples(&s, g_samples + done, piece, g_frame2 + off, sizeof g_frame2 - off);
            done += piece;
        }
        off += fp_accel_end(&s, g_frame2 + off, sizeof g_frame2 - off);
        check("frame_stream", off == nframe && memcmp(g_frame2, g_frame, nframe) == 0);
    }

    /* serial framing: one-shot COBS, streaming COBS, and the firmware path
       (streaming block encoder feeding streaming COBS through a small buffer) */
    {
        size_t nwire = fp_cobs_encode(g_frame, nframe, g_wire, sizeof g_wire);
        sink_t sink = {g_wire2, 0, sizeof g_wire2, 0};
        fp_cobs_stream_t cs;
        print_hex("WIRE", g_wire, nwire);
        snprintf(path, sizeof path, "%s/%s.wire", argv[1], argv[2]);
        i = read_file(path, g_expect, sizeof g_expect, &found);
        check("wire_oneshot", nwire > 0 && found && i == nwire && memcmp(g_expect, g_wire, nwire) == 0);
        check("wire_max", nwire <= FP_WIRE_MAX(nframe));

        fp_cobs_begin(&cs, sink_emit, &sink);
        for (i = 0; i < nframe; i += 61u) fp_cobs_put(&cs, g_frame + i, nframe - i < 61u ? nframe - i : 61u);
        fp_cobs_end(&cs);
        check("wire_stream", !sink.overflow && sink.len == nwire && memcmp(g_wire2, g_wire, nwire) == 0);

        if (is_accel) {
            sink_t s3 = {g_wire3, 0, sizeof g_wire3, 0};
            fp_accel_stream_t as;
            uint8_t tmp[256];
            size_t total = (size_t)blk.samples_per_channel * blk.channels, done = 0, k;
            fp_cobs_begin(&cs, sink_emit, &s3);
            k = fp_accel_begin(&as, &blk, g_frame2, sizeof g_frame2); /* header: needs its own RAM */
            fp_cobs_put(&cs, g_frame2, k);
            while (done < total) {
                size_t piece = total - done < 128u ? total - done : 128u;
                k = fp_accel_put_samples(&as, g_samples + done, piece, tmp, sizeof tmp);
                fp_cobs_put(&cs, tmp, k);
                done += piece;
            }
            k = fp_accel_end(&as, tmp, sizeof tmp);
            fp_cobs_put(&cs, tmp, k);
            fp_cobs_end(&cs);
            check("wire_firmware_path", !s3.overflow && s3.len == nwire && memcmp(g_wire3, g_wire, nwire) == 0);
        }
    }

    /* classic CAN */
    if (node >= 0 && (is_summary || is_status)) {
        size_t len = 0;
        if (is_summary) nmsgs = fp_can_summary(&sum, (uint8_t)node, msgs, sizeof msgs / sizeof msgs[0]);
        if (is_status) nmsgs = fp_can_status(&st, (uint8_t)node, msgs, sizeof msgs / sizeof msgs[0]);
        for (i = 0; i < nmsgs; i++) {
            size_t k;
            len += (size_t)snprintf(g_text + len, sizeof g_text - len, "0x%03x ", (unsigned)msgs[i].id);
            for (k = 0; k < msgs[i].dlc; k++)
                len += (size_t)snprintf(g_text + len, sizeof g_text - len, "%02x", msgs[i].data[k]);
            len += (size_t)snprintf(g_text + len, sizeof g_text - len, "\n");
            printf("CAN 0x%03x %u ", (unsigned)msgs[i].id, (unsigned)msgs[i].dlc);
            for (k = 0; k < msgs[i].dlc; k++) printf("%02x", msgs[i].data[k]);
            printf("\n");
        }
        snprintf(path, sizeof path, "%s/%s.can", argv[1], argv[2]);
        i = read_file(path, (uint8_t *)g_can_expect, sizeof g_can_expect - 1u, &found);
        g_can_expect[i] = '\0';
        check("can", nmsgs > 0 && found && strcmp(g_text, g_can_expect) == 0);
    }
    return g_fail;
}
