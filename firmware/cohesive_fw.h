/* The portable core of a cohesive robot's microcontroller, serial link version 2
 * (docs/serial-protocol.md): handshake and capabilities, velocity commands as exact position
 * ramps under a PI plus feed-forward velocity loop, stop and emergency stop, the watchdog,
 * sensor reports with the load cell averaged over each report's window, and rate-limited errors.
 * It is the C twin of the emulator's Python model (cohesive.twin.emulation.firmware).
 *
 * Pure C99, no heap, no I/O: times, readings and received bytes go in; frames to send and the
 * motor drive come out. cohesive_run.c ties it to a board through hal.h. One thread (or the
 * main loop) calls it; an interrupt handler that receives bytes must queue them, not call in.
 *
 * Numbers are single-precision floats (an FPU on Cortex-M4F does them in one cycle; the link's
 * floats are f32 anyway) and times are 32-bit microsecond counters compared by wrapping
 * differences, so they work across the 71-minute wrap. */
#ifndef COHESIVE_FW_H
#define COHESIVE_FW_H

#include <stddef.h>
#include <stdint.h>

#include "cohesive_link.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    uint8_t axes;              /* axis mask driven and sensed: bit 0 x, 1 y, 2 z */
    uint16_t loop_rate_hz;     /* rate at which cfw_control is called [Hz] */
    uint32_t report_period_us; /* time between sensor reports [us] */
    uint32_t watchdog_us;      /* hold when unfed this long, once armed [us] */
    float kp;                  /* velocity-error gain [1] */
    float ki;                  /* position-error gain [1/s] (the velocity error's integral) */
    float kff;                 /* feed-forward gain on the commanded velocity [1] */
    float velocity_filter;     /* time constant of the encoder speed low-pass [s] */
    float max_speed;           /* speed limit on a command's norm and on the drive [m/s] */
    float encoder_resolution;  /* distance per count [m] */
    float force_range;         /* the load cell's range per axis [force unit] */
    uint8_t force_unit;        /* 0 newtons, 1 the sensor's raw unit */
    int8_t force_sign;         /* +1 follows S4's sign, -1 opposite, 0 unknown */
    uint32_t boot_id;          /* non-zero, new at every power-up (C2) */
} cfw_config;

/* Where bytes to send go: frames that do not fit in cap are dropped and counted in lost. */
typedef struct {
    uint8_t *buf;
    size_t cap;
    size_t len;
    uint32_t lost;
} cfw_out;

typedef struct {
    cfw_config cfg;
    float h;                     /* loop period [s] */
    cl_splitter splitter;
    uint16_t seq;
    int32_t origin[3];           /* encoder counts at power-up */
    int32_t last_counts[3];
    float speed[3];              /* filtered encoder speed [m/s] */
    float ramp_origin[3];        /* reference at the ramp's receipt [m since power-up] */
    float ramp_velocity[3];      /* [m/s] */
    uint32_t ramp_start;         /* receipt [us] */
    uint32_t ramp_length;        /* [us] */
    uint32_t fed_at;             /* last feed of the watchdog [us] */
    uint32_t limited_until;      /* end of the clamped command under way [us] */
    uint32_t next_report;        /* [us] */
    uint32_t last_error[6];      /* when each error code last went out [us] */
    float force_sum[3];          /* load-cell samples since the last report [force unit] */
    uint16_t samples;
    uint8_t errors_sent;         /* bit per code: last_error is valid */
    uint8_t hello;               /* a Hello came since power-up */
    uint8_t estop;               /* emergency stop latched */
    uint8_t enabled;             /* motors powered */
    uint8_t tripped;             /* watchdog not armed: the robot holds */
    uint8_t limited;             /* limited_until is valid */
    uint8_t commanded;           /* first_command_at is valid */
    uint32_t first_command_at;   /* [us] */
    uint32_t bad_frames;         /* frames dropped for COBS, CRC, version, type, length, size */
    uint32_t refused;            /* velocity commands refused (V4, V7) */
    uint32_t commands;           /* velocity commands accepted */
    uint32_t stops;              /* Stop frames received */
} cfw;

/* Power up at time now [us] with the encoder at counts; the first report is due at once. */
void cfw_init(cfw *fw, const cfw_config *cfg, uint32_t now, const int32_t counts[3]);

/* Bytes from the host whose last byte arrived at now [us]; replies go to out. */
void cfw_receive(cfw *fw, const uint8_t *data, size_t len, uint32_t now, cfw_out *out);

/* Once per loop period at now [us], with the encoder and the load cell just read: the
 * watchdog, the averaging, and a sensor report to out when one is due (S1-S5). */
void cfw_tick(cfw *fw, uint32_t now, const int32_t counts[3], const float force[3],
              cfw_out *out);

/* The velocity loop: the motor drive [m/s] for the loop period ending at end [us], from the
 * encoder read at its start; aims at the reference ramp's value at end (V1). Zero when the
 * motors are off (P2). Call it once per loop period, after cfw_tick. */
void cfw_control(cfw *fw, uint32_t end, const int32_t counts[3], float drive[3]);

/* The reference [m since power-up] at now [us]: the ramp of the last command, then its end. */
void cfw_reference(const cfw *fw, uint32_t now, float reference[3]);

/* The status bits a report at now [us] carries (S5). */
uint16_t cfw_status(const cfw *fw, uint32_t now);

#ifdef __cplusplus
}
#endif

#endif
