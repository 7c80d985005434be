/* Reads golden frames (golden_frames.txt: "name hex expectation") on stdin; for each prints
 * "name DECODED ENCODED": what cl_decode makes of the hex, in the canonical form of the file
 * ("ok TYPE SEQ FIELD..." or "bad"), then the hex cl_encode makes of the expectation's fields
 * ("-" for a bad frame). tests/test_firmware_link.py compares both with the Python codec. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cohesive_link.h"

static size_t unhex(const char *hex, uint8_t *out, size_t cap)
{
    size_t n = 0;
    unsigned byte;
    while (n < cap && sscanf(hex + 2 * n, "%2x", &byte) == 1) {
        out[n++] = (uint8_t)byte;
    }
    return n;
}

static void print_hex(const uint8_t *data, size_t len)
{
    size_t i;
    if (len == 0) {
        printf("-");
    }
    for (i = 0; i < len; i++) {
        printf("%02x", data[i]);
    }
}

static void print_frame(const cl_frame *f)
{
    int i;
    printf("ok %u %u", f->type, f->seq);
    switch (f->type) {
    case CL_HELLO:
        printf(" %u %lu %u", f->u.hello.version, (unsigned long)f->u.hello.dt_us,
               f->u.hello.heartbeat_ms);
        break;
    case CL_CAPABILITIES: {
        const cl_capabilities *c = &f->u.capabilities;
        printf(" %u %u %u %lu %u %.9g %.9g %.9g %u %d %lu", c->version, c->axes, c->watchdog_ms,
               (unsigned long)c->report_period_us, c->loop_rate_hz, c->max_speed,
               c->encoder_resolution, c->force_range, c->force_unit, c->force_sign,
               (unsigned long)c->boot_id);
        break;
    }
    case CL_SENSOR_REPORT:
        printf(" %lu", (unsigned long)f->u.report.mcu_time_us);
        for (i = 0; i < 3; i++) {
            printf(" %.9g", f->u.report.position[i]);
        }
        for (i = 0; i < 3; i++) {
            printf(" %.9g", f->u.report.force[i]);
        }
        printf(" %u", f->u.report.status);
        break;
    case CL_VELOCITY:
        for (i = 0; i < 3; i++) {
            printf(" %.9g", f->u.velocity.velocity[i]);
        }
        printf(" %lu", (unsigned long)f->u.velocity.duration_us);
        break;
    case CL_STOP: printf(" %u", f->u.stop_mode); break;
    case CL_HEARTBEAT: printf(" %lu", (unsigned long)f->u.heartbeat_time_us); break;
    default:
        printf(" %u ", f->u.error.code);
        print_hex(f->u.error.text, f->u.error.text_len);
        break;
    }
}

/* The frame an expectation's words describe; 0 when they do not parse. */
static int parse(char *words, cl_frame *f)
{
    char *w[16];
    int n = 0, i;
    for (w[n] = strtok(words, " \n"); w[n] && n < 15; w[++n] = strtok(NULL, " \n")) {
    }
    if (n < 3 || strcmp(w[0], "ok") != 0) {
        return 0;
    }
    f->type = (uint8_t)strtoul(w[1], NULL, 10);
    f->seq = (uint16_t)strtoul(w[2], NULL, 10);
    switch (f->type) {
    case CL_HELLO:
        f->u.hello.version = (uint8_t)strtoul(w[3], NULL, 10);
        f->u.hello.dt_us = (uint32_t)strtoul(w[4], NULL, 10);
        f->u.hello.heartbeat_ms = (uint16_t)strtoul(w[5], NULL, 10);
        break;
    case CL_CAPABILITIES: {
        cl_capabilities *c = &f->u.capabilities;
        c->version = (uint8_t)strtoul(w[3], NULL, 10);
        c->axes = (uint8_t)strtoul(w[4], NULL, 10);
        c->watchdog_ms = (uint16_t)strtoul(w[5], NULL, 10);
        c->report_period_us = (uint32_t)strtoul(w[6], NULL, 10);
        c->loop_rate_hz = (uint16_t)strtoul(w[7], NULL, 10);
        c->max_speed = strtof(w[8], NULL);
        c->encoder_resolution = strtof(w[9], NULL);
        c->force_range = strtof(w[10], NULL);
        c->force_unit = (uint8_t)strtoul(w[11], NULL, 10);
        c->force_sign = (int8_t)strtol(w[12], NULL, 10);
        c->boot_id = (uint32_t)strtoul(w[13], NULL, 10);
        break;
    }
    case CL_SENSOR_REPORT:
        f->u.report.mcu_time_us = (uint32_t)strtoul(w[3], NULL, 10);
        for (i = 0; i < 3; i++) {
            f->u.report.position[i] = strtof(w[4 + i], NULL);
            f->u.report.force[i] = strtof(w[7 + i], NULL);
        }
        f->u.report.status = (uint16_t)strtoul(w[10], NULL, 10);
        break;
    case CL_VELOCITY:
        for (i = 0; i < 3; i++) {
            f->u.velocity.velocity[i] = strtof(w[3 + i], NULL);
        }
        f->u.velocity.duration_us = (uint32_t)strtoul(w[6], NULL, 10);
        break;
    case CL_STOP: f->u.stop_mode = (uint8_t)strtoul(w[3], NULL, 10); break;
    case CL_HEARTBEAT: f->u.heartbeat_time_us = (uint32_t)strtoul(w[3], NULL, 10); break;
    default: {
        static uint8_t text[CL_ERROR_TEXT];
        f->u.error.code = (uint8_t)strtoul(w[3], NULL, 10);
        f->u.error.text_len = strcmp(w[4], "-") == 0 ? 0 : (uint8_t)unhex(w[4], text, sizeof text);
        f->u.error.text = text;
        break;
    }
    }
    return 1;
}

int main(void)
{
    static char line[4096];
    while (fgets(line, sizeof line, stdin)) {
        char *name = strtok(line, " "), *hex = strtok(NULL, " "), *rest = strtok(NULL, "");
        static uint8_t wire[2048], out[CL_WIRE_MAX];
        cl_frame f;
        size_t n;
        if (!name || !hex || !rest) {
            continue;
        }
        n = unhex(hex, wire, sizeof wire);
        printf("%s ", name);
        if (cl_decode(wire, n, &f) == CL_OK) {
            print_frame(&f);
        } else {
            printf("bad");
        }
        printf(" ");
        if (parse(rest, &f)) {
            n = cl_encode(&f, CL_LINK_VERSION, out);
            print_hex(out, n > 0 ? n - 1 : 0);
        } else {
            printf("-");
        }
        printf("\n");
    }
    return 0;
}
