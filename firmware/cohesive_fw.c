/* The portable core of a cohesive robot's microcontroller: see cohesive_fw.h. Each behaviour
 * cites its rule of docs/serial-protocol.md. */
#include "cohesive_fw.h"

#include <math.h>
#include <string.h>

#define ERROR_INTERVAL_US 1000000u /* between two Errors of one rate-limited code (E1) */
#define SPEED_SLACK (1.0f + 9.5367431640625e-07f) /* 1 + 2^-20: f32 rounding of a limit (V5) */
#define SATURATION (1.0f - 9.5367431640625e-07f)  /* a mean at the range, give or take f32 */

static int32_t since(uint32_t now, uint32_t then)
{
    return (int32_t)(now - then);
}

static void emit(cfw *fw, cl_frame *f, cfw_out *out)
{
    f->seq = fw->seq;
    fw->seq = (uint16_t)(fw->seq + 1u); /* Q1 */
    if (out->cap - out->len < cl_wire_bound(f)) {
        out->lost++;
        return;
    }
    out->len += cl_encode(f, CL_LINK_VERSION, out->buf + out->len);
}

static void error_text(cfw *fw, uint8_t code, const char *text, cfw_out *out)
{
    cl_frame f;
    size_t n = strlen(text);
    f.type = CL_ERROR;
    f.u.error.code = code;
    f.u.error.text_len = (uint8_t)(n > CL_ERROR_TEXT ? CL_ERROR_TEXT : n);
    f.u.error.text = (const uint8_t *)text;
    emit(fw, &f, out);
}

/* An Error of code, unless one went out less than a second ago (E1). */
static void error_limited(cfw *fw, uint8_t code, const char *text, uint32_t now, cfw_out *out)
{
    uint8_t bit = (uint8_t)(1u << code);
    if ((fw->errors_sent & bit) && since(now, fw->last_error[code]) < (int32_t)ERROR_INTERVAL_US) {
        return;
    }
    fw->errors_sent |= bit;
    fw->last_error[code] = now;
    error_text(fw, code, text, out);
}

void cfw_reference(const cfw *fw, uint32_t now, float reference[3])
{
    int32_t elapsed = since(now, fw->ramp_start);
    float seconds;
    int i;
    if (elapsed < 0) {
        elapsed = 0;
    }
    if ((uint32_t)elapsed > fw->ramp_length) {
        elapsed = (int32_t)fw->ramp_length;
    }
    seconds = (float)elapsed * 1e-6f;
    for (i = 0; i < 3; i++) {
        reference[i] = fw->ramp_origin[i] + fw->ramp_velocity[i] * seconds;
    }
}

/* A ramp at velocity for length [us] from now, starting where the reference is (V1, V2). */
static void ramp(cfw *fw, const float velocity[3], uint32_t length, uint32_t now)
{
    float start[3];
    cfw_reference(fw, now, start);
    memcpy(fw->ramp_origin, start, sizeof start);
    memcpy(fw->ramp_velocity, velocity, sizeof start);
    fw->ramp_start = now;
    fw->ramp_length = length > 0x7FFFFFFFu ? 0x7FFFFFFFu : length;
}

static void hold(cfw *fw, uint32_t now)
{
    static const float zero[3] = {0.0f, 0.0f, 0.0f};
    ramp(fw, zero, 0, now);
}

void cfw_init(cfw *fw, const cfw_config *cfg, uint32_t now, const int32_t counts[3])
{
    memset(fw, 0, sizeof *fw);
    fw->cfg = *cfg;
    fw->h = 1.0f / (float)cfg->loop_rate_hz;
    cl_splitter_init(&fw->splitter);
    memcpy(fw->origin, counts, sizeof fw->origin);
    memcpy(fw->last_counts, counts, sizeof fw->last_counts);
    fw->ramp_start = now;
    fw->fed_at = now;
    fw->next_report = now;
    fw->enabled = 1;
    fw->tripped = 1; /* W1: not armed until a command */
}

static void capabilities(cfw *fw, cfw_out *out)
{
    const cfw_config *c = &fw->cfg;
    cl_frame f;
    f.type = CL_CAPABILITIES;
    f.u.capabilities.version = CL_LINK_VERSION;
    f.u.capabilities.axes = c->axes;
    f.u.capabilities.watchdog_ms = (uint16_t)((c->watchdog_us + 500u) / 1000u);
    f.u.capabilities.report_period_us = c->report_period_us;
    f.u.capabilities.loop_rate_hz = c->loop_rate_hz;
    f.u.capabilities.max_speed = c->max_speed;
    f.u.capabilities.encoder_resolution = c->encoder_resolution;
    f.u.capabilities.force_range = c->force_range;
    f.u.capabilities.force_unit = c->force_unit;
    f.u.capabilities.force_sign = c->force_sign;
    f.u.capabilities.boot_id = c->boot_id;
    emit(fw, &f, out);
}

/* V1-V7: a ramp from the current reference, or a refusal. */
static void velocity(cfw *fw, const cl_velocity *v, uint32_t now, cfw_out *out)
{
    float wanted[3], speed;
    int i;
    if (!fw->hello || fw->estop) { /* V7 */
        fw->refused++;
        error_limited(fw, CL_E_COMMAND_REFUSED,
                      fw->estop ? "command refused: emergency stop latched"
                                : "command refused: no Hello since power-up",
                      now, out);
        return;
    }
    for (i = 0; i < 3; i++) {
        if (!isfinite(v->velocity[i])) { /* V4 */
            fw->refused++;
            hold(fw, now);
            fw->limited = 0;
            error_limited(fw, CL_E_COMMAND_REFUSED, "command refused: not finite", now, out);
            return;
        }
    }
    for (i = 0; i < 3; i++) { /* V6 */
        wanted[i] = (fw->cfg.axes & (1u << i)) ? v->velocity[i] : 0.0f;
    }
    speed = sqrtf(wanted[0] * wanted[0] + wanted[1] * wanted[1] + wanted[2] * wanted[2]);
    if (speed > fw->cfg.max_speed * SPEED_SLACK) { /* V5 */
        float scale = fw->cfg.max_speed / speed;
        for (i = 0; i < 3; i++) {
            wanted[i] *= scale;
        }
        fw->limited = 1;
        fw->limited_until = now + v->duration_us;
    } else {
        fw->limited = 0;
    }
    ramp(fw, wanted, v->duration_us, now); /* V1-V3 */
    fw->fed_at = now;
    fw->tripped = 0; /* W1 */
    fw->commands++;
    if (!fw->commanded) {
        fw->commanded = 1;
        fw->first_command_at = now;
    }
}

static void handle(cfw *fw, const cl_frame *f, uint32_t now, cfw_out *out)
{
    switch (f->type) {
    case CL_HELLO: /* H2, H5 */
        fw->hello = 1;
        fw->estop = 0;
        fw->enabled = 1;
        hold(fw, now);
        fw->limited = 0; /* S5: no command under way, none clamped */
        fw->tripped = 1; /* W1: armed again by the next command only */
        capabilities(fw, out);
        break;
    case CL_VELOCITY: velocity(fw, &f->u.velocity, now, out); break;
    case CL_STOP:
        fw->stops++;
        hold(fw, now); /* P1 */
        fw->limited = 0;
        if (f->u.stop_mode != 0) { /* P2, P3 */
            fw->estop = 1;
            fw->enabled = 0;
        }
        break;
    case CL_HEARTBEAT: /* W4 */
        if (!fw->tripped) {
            fw->fed_at = now;
        }
        break;
    default: break; /* frames the host does not send are ignored */
    }
}

static const char *why(enum cl_status status)
{
    switch (status) {
    case CL_BAD_COBS: return "bad frame dropped: bad COBS";
    case CL_BAD_SIZE: return "bad frame dropped: frame size";
    case CL_BAD_CRC: return "bad frame dropped: CRC mismatch";
    case CL_BAD_VERSION: return "bad frame dropped: link version";
    case CL_BAD_TYPE: return "bad frame dropped: unknown frame type";
    default: return "bad frame dropped: payload length";
    }
}

/* One frame from the splitter, decoded in its buffer. */
static void frame(cfw *fw, uint8_t *buf, size_t len, uint32_t now, cfw_out *out)
{
    cl_frame f;
    enum cl_status status;
    int n = cl_unframe(buf, len);
    if (n >= 0 && cl_asked_version(buf, (size_t)n) >= 0
        && cl_asked_version(buf, (size_t)n) != (int)CL_LINK_VERSION) { /* H3 */
        error_text(fw, CL_E_UNSUPPORTED_VERSION, "speaks 2", out);
        return;
    }
    status = n < 0 ? (enum cl_status)(-n) : cl_parse(buf, (size_t)n, &f);
    if (status != CL_OK) { /* F2 */
        fw->bad_frames++;
        error_limited(fw, CL_E_BAD_FRAME, why(status), now, out);
        return;
    }
    handle(fw, &f, now, out);
}

void cfw_receive(cfw *fw, const uint8_t *data, size_t len, uint32_t now, cfw_out *out)
{
    size_t i;
    for (i = 0; i < len; i++) {
        switch (cl_splitter_push(&fw->splitter, data[i])) {
        case CL_SPLIT_FRAME: frame(fw, fw->splitter.buf, fw->splitter.len, now, out); break;
        case CL_SPLIT_OVERFLOW: /* F3 */
            fw->bad_frames++;
            error_limited(fw, CL_E_BAD_FRAME, "overlong frame dropped", now, out);
            break;
        default: break;
        }
    }
}

uint16_t cfw_status(const cfw *fw, uint32_t now)
{
    uint16_t status = fw->enabled ? CL_ST_MOTORS_ENABLED : 0u;
    if (fw->estop) {
        status |= CL_ST_ESTOP_LATCHED;
    }
    if (fw->tripped) {
        status |= CL_ST_WATCHDOG_TRIPPED;
    }
    if (fw->limited && since(now, fw->limited_until) < 0) {
        status |= CL_ST_SPEED_LIMITED;
    }
    if (!fw->hello) {
        status |= CL_ST_NO_HELLO;
    }
    return status;
}

void cfw_tick(cfw *fw, uint32_t now, const int32_t counts[3], const float force[3],
              cfw_out *out)
{
    cl_frame f;
    int i;
    if (!fw->tripped && since(now, fw->fed_at) > (int32_t)fw->cfg.watchdog_us) { /* W2 */
        fw->tripped = 1;
        hold(fw, now);
        fw->limited = 0;
    }
    for (i = 0; i < 3; i++) {
        fw->force_sum[i] += force[i];
    }
    fw->samples++;
    if (since(now, fw->next_report) < 0) {
        return;
    }
    f.type = CL_SENSOR_REPORT;
    f.u.report.mcu_time_us = now;
    f.u.report.status = cfw_status(fw, now);
    for (i = 0; i < 3; i++) { /* S3, S4 */
        int on = (fw->cfg.axes >> i) & 1u;
        float mean = on ? fw->force_sum[i] / (float)fw->samples : 0.0f;
        f.u.report.force[i] = mean;
        f.u.report.position[i] =
            on ? (float)(counts[i] - fw->origin[i]) * fw->cfg.encoder_resolution : 0.0f;
        if (fabsf(mean) >= fw->cfg.force_range * SATURATION) {
            f.u.report.status |= CL_ST_FORCE_SATURATED;
        }
        fw->force_sum[i] = 0.0f;
    }
    fw->samples = 0;
    fw->next_report += fw->cfg.report_period_us; /* S1 */
    if (since(now, fw->next_report) > 0) {
        fw->next_report = now;
    }
    emit(fw, &f, out);
}

void cfw_control(cfw *fw, uint32_t end, const int32_t counts[3], float drive[3])
{
    float reference[3], norm2 = 0.0f, gain = fw->h / fw->cfg.velocity_filter;
    int32_t elapsed = since(end, fw->ramp_start);
    int moving = elapsed > 0 && (uint32_t)elapsed < fw->ramp_length;
    int i;
    cfw_reference(fw, end, reference);
    for (i = 0; i < 3; i++) {
        float position = (float)(counts[i] - fw->origin[i]) * fw->cfg.encoder_resolution;
        float measured = (float)(counts[i] - fw->last_counts[i]) * fw->cfg.encoder_resolution
                         / fw->h;
        float wanted = moving ? fw->ramp_velocity[i] : 0.0f;
        fw->last_counts[i] = counts[i];
        fw->speed[i] += gain * (measured - fw->speed[i]);
        drive[i] = fw->cfg.kff * wanted + fw->cfg.kp * (wanted - fw->speed[i])
                   + fw->cfg.ki * (reference[i] - position);
        norm2 += drive[i] * drive[i];
    }
    if (norm2 > fw->cfg.max_speed * fw->cfg.max_speed) {
        float scale = fw->cfg.max_speed / sqrtf(norm2);
        for (i = 0; i < 3; i++) {
            drive[i] *= scale;
        }
    }
    if (!fw->enabled) {
        drive[0] = drive[1] = drive[2] = 0.0f;
    }
}
