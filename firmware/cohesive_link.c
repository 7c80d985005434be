/* cohesive serial link, version 2: see cohesive_link.h and docs/serial-protocol.md. */
#include "cohesive_link.h"

#include <string.h>

#define HEADER 4u
#define CRC 2u

uint16_t cl_crc16(const uint8_t *data, size_t len)
{
    uint16_t crc = 0xFFFFu;
    size_t i;
    for (i = 0; i < len; i++) {
        int bit;
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (bit = 0; bit < 8; bit++) {
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
        }
    }
    return crc;
}

size_t cl_cobs_encode(const uint8_t *in, size_t len, uint8_t *out)
{
    size_t code_at = 0, o = 1, i;
    uint8_t code = 1;
    for (i = 0; i < len; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 0xFF) {
                out[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return o;
}

int cl_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap)
{
    size_t i = 0, o = 0;
    while (i < len) {
        uint8_t code = in[i++];
        size_t k;
        if (code == 0 || i + code - 1u > len) {
            return -1;
        }
        for (k = 1; k < code; k++) {
            if (in[i] == 0 || o >= cap) {
                return -1;
            }
            out[o++] = in[i++];
        }
        if (code != 0xFF && i < len) {
            if (o >= cap) {
                return -1;
            }
            out[o++] = 0;
        }
    }
    return (int)o;
}

static void put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

static void put32(uint8_t *p, uint32_t v)
{
    put16(p, (uint16_t)v);
    put16(p + 2, (uint16_t)(v >> 16));
}

static void putf(uint8_t *p, float v)
{
    uint32_t bits;
    memcpy(&bits, &v, sizeof bits);
    put32(p, bits);
}

static uint16_t get16(const uint8_t *p)
{
    return (uint16_t)(p[0] | (uint16_t)p[1] << 8);
}

static uint32_t get32(const uint8_t *p)
{
    return (uint32_t)get16(p) | (uint32_t)get16(p + 2) << 16;
}

static float getf(const uint8_t *p)
{
    uint32_t bits = get32(p);
    float v;
    memcpy(&v, &bits, sizeof v);
    return v;
}

/* The payload length of a type, -1 for an unknown type (an Error's is its minimum). */
static int payload_size(uint8_t type)
{
    switch (type) {
    case CL_HELLO: return 7;
    case CL_CAPABILITIES: return 28;
    case CL_SENSOR_REPORT: return 30;
    case CL_VELOCITY: return 16;
    case CL_STOP: return 1;
    case CL_HEARTBEAT: return 4;
    case CL_ERROR: return 1;
    default: return -1;
    }
}

size_t cl_wire_bound(const cl_frame *f)
{
    int size = payload_size(f->type);
    size_t n;
    if (size < 0 || (f->type == CL_ERROR && f->u.error.text_len > CL_ERROR_TEXT)) {
        return 0;
    }
    n = HEADER + (size_t)size + (f->type == CL_ERROR ? f->u.error.text_len : 0u) + CRC;
    return n + n / 254u + 2u; /* one COBS code per 254 bytes, the first, and the delimiter */
}

size_t cl_encode(const cl_frame *f, uint8_t version, uint8_t *out)
{
    uint8_t *raw = out + 1; /* built one byte on, then COBS-encoded in place */
    uint8_t *p = raw + HEADER;
    size_t n, i;
    int size = payload_size(f->type);
    if (cl_wire_bound(f) == 0) {
        return 0;
    }
    raw[0] = version;
    raw[1] = f->type;
    put16(raw + 2, f->seq);
    switch (f->type) {
    case CL_HELLO:
        p[0] = f->u.hello.version;
        put32(p + 1, f->u.hello.dt_us);
        put16(p + 5, f->u.hello.heartbeat_ms);
        break;
    case CL_CAPABILITIES: {
        const cl_capabilities *c = &f->u.capabilities;
        p[0] = c->version;
        p[1] = c->axes;
        put16(p + 2, c->watchdog_ms);
        put32(p + 4, c->report_period_us);
        put16(p + 8, c->loop_rate_hz);
        putf(p + 10, c->max_speed);
        putf(p + 14, c->encoder_resolution);
        putf(p + 18, c->force_range);
        p[22] = c->force_unit;
        p[23] = (uint8_t)c->force_sign;
        put32(p + 24, c->boot_id);
        break;
    }
    case CL_SENSOR_REPORT:
        put32(p, f->u.report.mcu_time_us);
        for (i = 0; i < 3; i++) {
            putf(p + 4 + 4 * i, f->u.report.position[i]);
            putf(p + 16 + 4 * i, f->u.report.force[i]);
        }
        put16(p + 28, f->u.report.status);
        break;
    case CL_VELOCITY:
        for (i = 0; i < 3; i++) {
            putf(p + 4 * i, f->u.velocity.velocity[i]);
        }
        put32(p + 12, f->u.velocity.duration_us);
        break;
    case CL_STOP: p[0] = f->u.stop_mode; break;
    case CL_HEARTBEAT: put32(p, f->u.heartbeat_time_us); break;
    default: /* CL_ERROR */
        p[0] = f->u.error.code;
        if (f->u.error.text_len > 0) {
            memcpy(p + 1, f->u.error.text, f->u.error.text_len);
        }
        size += f->u.error.text_len;
        break;
    }
    n = HEADER + (size_t)size;
    put16(raw + n, cl_crc16(raw, n));
    n = cl_cobs_encode(raw, n + CRC, out);
    out[n] = 0;
    return n + 1;
}

int cl_unframe(uint8_t *buf, size_t len)
{
    int got;
    size_t n;
    if (len > CL_MAX_ENCODED) {
        return -(int)CL_BAD_SIZE; /* it decodes to more than CL_MAX_FRAME bytes, if at all */
    }
    got = cl_cobs_decode(buf, len, buf, len);
    if (got < 0) {
        return -(int)CL_BAD_COBS;
    }
    n = (size_t)got;
    if (n < HEADER + CRC || n > CL_MAX_FRAME) {
        return -(int)CL_BAD_SIZE;
    }
    if (cl_crc16(buf, n - CRC) != get16(buf + n - CRC)) {
        return -(int)CL_BAD_CRC;
    }
    return got;
}

enum cl_status cl_parse(const uint8_t *raw, size_t n, cl_frame *f)
{
    const uint8_t *p = raw + HEADER;
    size_t payload = n - HEADER - CRC, i;
    int size;
    if (raw[0] != CL_LINK_VERSION) {
        return CL_BAD_VERSION;
    }
    size = payload_size(raw[1]);
    if (size < 0) {
        return CL_BAD_TYPE;
    }
    if (raw[1] == CL_ERROR ? (payload < 1 || payload > 1 + CL_ERROR_TEXT)
                           : payload != (size_t)size) {
        return CL_BAD_LENGTH;
    }
    f->type = raw[1];
    f->seq = get16(raw + 2);
    switch (f->type) {
    case CL_HELLO:
        f->u.hello.version = p[0];
        f->u.hello.dt_us = get32(p + 1);
        f->u.hello.heartbeat_ms = get16(p + 5);
        break;
    case CL_CAPABILITIES: {
        cl_capabilities *c = &f->u.capabilities;
        c->version = p[0];
        c->axes = p[1];
        c->watchdog_ms = get16(p + 2);
        c->report_period_us = get32(p + 4);
        c->loop_rate_hz = get16(p + 8);
        c->max_speed = getf(p + 10);
        c->encoder_resolution = getf(p + 14);
        c->force_range = getf(p + 18);
        c->force_unit = p[22];
        c->force_sign = (int8_t)p[23];
        c->boot_id = get32(p + 24);
        break;
    }
    case CL_SENSOR_REPORT:
        f->u.report.mcu_time_us = get32(p);
        for (i = 0; i < 3; i++) {
            f->u.report.position[i] = getf(p + 4 + 4 * i);
            f->u.report.force[i] = getf(p + 16 + 4 * i);
        }
        f->u.report.status = get16(p + 28);
        break;
    case CL_VELOCITY:
        for (i = 0; i < 3; i++) {
            f->u.velocity.velocity[i] = getf(p + 4 * i);
        }
        f->u.velocity.duration_us = get32(p + 12);
        break;
    case CL_STOP: f->u.stop_mode = p[0]; break;
    case CL_HEARTBEAT: f->u.heartbeat_time_us = get32(p); break;
    default: /* CL_ERROR */
        f->u.error.code = p[0];
        f->u.error.text_len = (uint8_t)(payload - 1);
        f->u.error.text = p + 1;
        break;
    }
    return CL_OK;
}

enum cl_status cl_decode(uint8_t *buf, size_t len, cl_frame *f)
{
    int n = cl_unframe(buf, len);
    return n < 0 ? (enum cl_status)(-n) : cl_parse(buf, (size_t)n, f);
}

int cl_asked_version(const uint8_t *raw, size_t n)
{
    return n > HEADER + CRC && raw[1] == CL_HELLO ? raw[HEADER] : -1;
}

void cl_splitter_init(cl_splitter *s)
{
    s->len = 0;
    s->overflowed = 0;
    s->ready = 0;
}

enum cl_split cl_splitter_push(cl_splitter *s, uint8_t byte)
{
    if (s->ready) {
        s->ready = 0;
        s->len = 0;
    }
    if (byte == 0) {
        uint16_t len = s->len;
        s->len = 0;
        if (s->overflowed) {
            s->overflowed = 0;
            return CL_SPLIT_NONE;
        }
        if (len == 0) {
            return CL_SPLIT_NONE; /* an empty frame is no frame (F1) */
        }
        s->len = len;
        s->ready = 1;
        return CL_SPLIT_FRAME;
    }
    if (s->overflowed) {
        return CL_SPLIT_NONE;
    }
    if (s->len == CL_MAX_ENCODED) {
        s->len = 0;
        s->overflowed = 1;
        return CL_SPLIT_OVERFLOW;
    }
    s->buf[s->len++] = byte;
    return CL_SPLIT_NONE;
}
