/* The main loop of a cohesive robot's microcontroller over hal.h: call cfw_start once, then
 * cfw_poll as often as the board's loop allows (at least a few times per loop period). */
#ifndef COHESIVE_RUN_H
#define COHESIVE_RUN_H

#include "cohesive_fw.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    cfw fw;
    uint32_t next_tick; /* when the next loop period begins [us] */
} cfw_runner;

/* Power up: read the encoder as its origin, the first report goes out at the first poll. */
void cfw_start(cfw_runner *run, const cfw_config *cfg);

/* Serve received bytes and, when a loop period is due, run one period: read the sensors,
 * the watchdog and a report when due (cfw_tick), then the motor drive (cfw_control). */
void cfw_poll(cfw_runner *run);

#ifdef __cplusplus
}
#endif

#endif
