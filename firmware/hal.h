/* What a board provides to run the cohesive firmware core (cohesive_run.c). Six functions,
 * called only from the main loop (cfw_poll), never from an interrupt:
 *
 *   hal_micros        a free-running microsecond counter since power-up, wrapping at 2^32,
 *                     within 1 % of real time (S2). On Arduino: micros().
 *   hal_encoder       each axis's encoder count since power-up (signed, counts; the firmware
 *                     multiplies by cfw_config.encoder_resolution [m per count]); axes outside
 *                     the mask may read 0. Read it at the instant it is called.
 *   hal_load_cell     one sample per axis of the load cell, in the force unit of cfw_config
 *                     (newtons, or the ADC's raw unit with force_unit 1), signed as S4 says
 *                     (positive when the object pulls the robot towards - on that axis) or
 *                     with force_sign -1 when the wiring gives the opposite. Called once per
 *                     loop period; it must not block (keep the ADC converting in the
 *                     background and return its latest result).
 *   hal_motor         the drive for the next loop period: velocity [m/s] per axis, to be
 *                     turned into PWM by the board's calibrated motor map; all zero means
 *                     motors off or braking. Called once per loop period.
 *   hal_serial_read   up to cap bytes received so far; returns how many (0 when none); never
 *                     blocks. A UART's receive interrupt should fill a ring buffer that this
 *                     drains (at 115 200 baud a byte comes every 87 us).
 *   hal_serial_write  queue len bytes for sending; it may block until they fit in the
 *                     transmit buffer, but a report (38 bytes) must leave within one loop
 *                     period.
 */
#ifndef COHESIVE_HAL_H
#define COHESIVE_HAL_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

uint32_t hal_micros(void);
void hal_encoder(int32_t counts[3]);
void hal_load_cell(float force[3]);
void hal_motor(const float velocity[3]);
size_t hal_serial_read(uint8_t *buf, size_t cap);
void hal_serial_write(const uint8_t *buf, size_t len);

#ifdef __cplusplus
}
#endif

#endif
