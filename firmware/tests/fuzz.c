/* Fuzzes the frame decoder and the firmware core, built with -fsanitize=address,undefined
 * (make fuzz; tests/test_firmware_fuzz.py). Usage: fuzz INPUTS SEED.
 *
 * Inputs, in turn: random bytes; valid frames of every type with random fields (each must
 * decode); such frames truncated, bit-flipped or with a byte inserted or deleted; and streams of such pieces, overlong runs and
 * delimiters fed to a running core between its loop ticks. Every input must either decode or be
 * rejected, and a decoded one must encode back to the same bytes; everything the core sends
 * must decode, its drive must be finite and within its speed limit, and no reserved status bit
 * may be set. It prints the counts and the findings (violations), and exits 1 on any; a
 * sanitizer report aborts it. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cohesive_fw.h"

static uint64_t state;
static unsigned long findings, decoded, rejected;

static uint32_t rnd(void)
{
    state ^= state << 13;
    state ^= state >> 7;
    state ^= state << 17;
    return (uint32_t)(state >> 16);
}

static float rnd_float(void)
{
    uint32_t bits = rnd();
    float v;
    if (rnd() % 4) {
        return ((float)(rnd() % 20001) - 10000.0f) * 1e-5f; /* a plausible value */
    }
    memcpy(&v, &bits, sizeof v); /* any bit pattern: NaN, infinity, subnormal */
    return v;
}

static void finding(const char *what)
{
    findings++;
    if (findings <= 10) {
        fprintf(stderr, "finding: %s\n", what);
    }
}

static const uint8_t types[] = {CL_HELLO, CL_CAPABILITIES, CL_SENSOR_REPORT, CL_VELOCITY,
                                CL_STOP, CL_HEARTBEAT, CL_ERROR};

/* A valid frame of a random type, fields and sequence number: its wire bytes (delimiter
 * included), and the count. */
static size_t random_frame(uint8_t *wire)
{
    cl_frame f;
    int i;
    memset(&f, 0, sizeof f);
    f.type = types[rnd() % sizeof types];
    f.seq = (uint16_t)rnd();
    switch (f.type) {
    case CL_HELLO:
        f.u.hello.version = (uint8_t)(rnd() % 4 ? CL_LINK_VERSION : rnd());
        f.u.hello.dt_us = rnd();
        f.u.hello.heartbeat_ms = (uint16_t)rnd();
        break;
    case CL_CAPABILITIES:
        f.u.capabilities.version = (uint8_t)rnd();
        f.u.capabilities.max_speed = rnd_float();
        f.u.capabilities.boot_id = rnd();
        break;
    case CL_SENSOR_REPORT:
        f.u.report.mcu_time_us = rnd();
        for (i = 0; i < 3; i++) {
            f.u.report.position[i] = rnd_float();
            f.u.report.force[i] = rnd_float();
        }
        f.u.report.status = (uint16_t)rnd();
        break;
    case CL_VELOCITY:
        for (i = 0; i < 3; i++) {
            f.u.velocity.velocity[i] = rnd_float();
        }
        f.u.velocity.duration_us = rnd() % 4 ? rnd() % 100000u : rnd();
        break;
    case CL_STOP: f.u.stop_mode = (uint8_t)(rnd() % 4 ? 0 : rnd()); break;
    case CL_HEARTBEAT: f.u.heartbeat_time_us = rnd(); break;
    default: {
        static uint8_t text[CL_ERROR_TEXT];
        f.u.error.code = (uint8_t)rnd();
        f.u.error.text_len = (uint8_t)(rnd() % (CL_ERROR_TEXT + 1));
        for (i = 0; i < f.u.error.text_len; i++) {
            text[i] = (uint8_t)rnd();
        }
        f.u.error.text = text;
        break;
    }
    }
    return cl_encode(&f, CL_LINK_VERSION, wire);
}

/* A corrupted copy of a valid frame, without its delimiter: truncated, bit-flipped, or with a
 * byte inserted or deleted. */
static size_t mutated(uint8_t *buf)
{
    size_t n = random_frame(buf) - 1, at;
    int flips;
    switch (rnd() % 4) {
    case 0: return n == 0 ? 0 : rnd() % n; /* truncated */
    case 1:
        for (flips = 1 + (int)(rnd() % 3); flips > 0; flips--) {
            buf[rnd() % n] ^= (uint8_t)(1u << (rnd() % 8));
        }
        return n;
    case 2:
        at = rnd() % (n + 1);
        memmove(buf + at + 1, buf + at, n - at);
        buf[at] = (uint8_t)rnd();
        return n + 1;
    default:
        at = rnd() % n;
        memmove(buf + at, buf + at + 1, n - at - 1);
        return n - 1;
    }
}

/* Decode one input: decoded (and then it encodes back to itself) or rejected. */
static void decode_one(const uint8_t *in, size_t n)
{
    static uint8_t copy[2 * CL_WIRE_MAX];
    cl_frame f;
    uint8_t again[CL_WIRE_MAX];
    enum cl_status status;
    int raw;
    memcpy(copy, in, n);
    raw = cl_unframe(copy, n);
    if (raw >= 0) {
        (void)cl_asked_version(copy, (size_t)raw);
    }
    memcpy(copy, in, n);
    status = cl_decode(copy, n, &f);
    if (status == CL_OK) {
        size_t m = cl_encode(&f, CL_LINK_VERSION, again);
        decoded++;
        if (m != n + 1 || memcmp(again, in, n) != 0) {
            finding("a decoded frame does not encode back to its bytes");
        }
    } else if (status > CL_BAD_LENGTH) {
        finding("an unknown decoder status");
    } else {
        rejected++;
    }
}

static void check_output(const uint8_t *out, size_t len)
{
    cl_splitter s;
    cl_frame f;
    size_t i;
    cl_splitter_init(&s);
    for (i = 0; i < len; i++) {
        if (cl_splitter_push(&s, out[i]) == CL_SPLIT_FRAME) {
            if (cl_decode(s.buf, s.len, &f) != CL_OK) {
                finding("the core sent a frame that does not decode");
            } else if (f.type == CL_SENSOR_REPORT && (f.u.report.status & ~0x7Fu)) {
                finding("a report with a reserved status bit");
            }
        }
    }
    if (len > 0 && out[len - 1] != 0) {
        finding("the core's output does not end with a delimiter");
    }
}

/* One stream of pieces into a running core, with loop ticks between them. */
static unsigned long stream(cfw *fw, uint32_t *now)
{
    static uint8_t in[4 * CL_WIRE_MAX + 64], sent[1 << 14];
    unsigned long inputs = 0;
    int pieces = 1 + (int)(rnd() % 8), k;
    for (k = 0; k < pieces; k++) {
        cfw_out out;
        size_t n = 0;
        int32_t counts[3];
        float force[3], drive[3];
        int i;
        switch (rnd() % 5) {
        case 0: n = random_frame(in); break;
        case 1: n = mutated(in); in[n++] = 0; break;
        case 2:
            n = rnd() % sizeof in;
            for (i = 0; i < (int)n; i++) {
                in[i] = (uint8_t)(rnd() % 3 ? rnd() | 1u : 0u);
            }
            break;
        case 3: n = 1; in[0] = 0; break;
        default:
            n = random_frame(in);
            n = n > 2 ? 2 + rnd() % (n - 2) : n; /* a frame cut by the next one */
            break;
        }
        out.buf = sent;
        out.cap = sizeof sent;
        out.len = 0;
        out.lost = 0;
        *now += rnd() % 3000u;
        cfw_receive(fw, in, n, *now, &out);
        inputs++;
        for (i = 0; i < 3; i++) {
            counts[i] = (int32_t)(rnd() % 2001u) - 1000;
            force[i] = rnd_float();
        }
        cfw_tick(fw, *now, counts, force, &out);
        cfw_control(fw, *now + 1000u, counts, drive);
        check_output(sent, out.len);
        for (i = 0; i < 3; i++) {
            if (!isfinite(drive[i])) {
                finding("a drive that is not finite");
            }
        }
        if (sqrtf(drive[0] * drive[0] + drive[1] * drive[1] + drive[2] * drive[2])
            > fw->cfg.max_speed * 1.0001f) {
            finding("a drive above the speed limit");
        }
    }
    return inputs;
}

int main(int argc, char **argv)
{
    static uint8_t buf[2 * CL_WIRE_MAX];
    unsigned long wanted = argc > 1 ? strtoul(argv[1], NULL, 10) : 1000000ul, inputs = 0;
    cfw_config cfg = {7, 1000, 5000, 90000, 0.5f, 30.0f, 1.0f, 0.005f, 0.05f, 1e-4f, 10.0f,
                      0, 0, 1};
    static const int32_t zero[3] = {0, 0, 0};
    cfw fw;
    uint32_t now = 0;
    state = argc > 2 ? strtoull(argv[2], NULL, 10) | 1u : 88172645463325252ull;
    cfw_init(&fw, &cfg, now, zero);
    while (inputs < wanted) {
        size_t n, i;
        switch (inputs % 4) {
        case 0:
            n = rnd() % (CL_MAX_ENCODED + 40);
            for (i = 0; i < n; i++) {
                buf[i] = (uint8_t)rnd();
            }
            decode_one(buf, n);
            inputs++;
            break;
        case 1: {
            static uint8_t copy[CL_WIRE_MAX];
            n = random_frame(buf) - 1;
            memcpy(copy, buf, n);
            if (cl_decode(copy, n, &(cl_frame){0}) != CL_OK) {
                finding("a valid frame is rejected");
            }
            decode_one(buf, n);
            inputs++;
            break;
        }
        case 2:
            decode_one(buf, mutated(buf));
            inputs++;
            break;
        default: inputs += stream(&fw, &now); break;
        }
    }
    printf("fuzz: %lu inputs, %lu decoded, %lu rejected, %lu bad frames counted by the core, "
           "%lu findings\n",
           inputs, decoded, rejected, (unsigned long)fw.bad_frames, findings);
    return findings == 0 ? 0 : 1;
}
