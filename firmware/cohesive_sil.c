/* Software in the loop: what the emulator reads of a running core through its shared library
 * (cohesive.twin.emulation.native_firmware), beside the core's own functions. Not for boards. */
#include <stddef.h>

#include "cohesive_fw.h"

/* The bytes a cfw takes, so that a caller that does not know its layout can allocate one. */
size_t cfw_size(void);

typedef struct {
    uint32_t fed_at;           /* last feed of the watchdog [us] */
    uint32_t first_command_at; /* [us]; valid when commanded */
    uint32_t bad_frames;
    uint32_t refused;
    uint32_t commands;
    uint32_t stops;
    uint8_t tripped; /* watchdog not armed: the robot holds */
    uint8_t commanded;
    uint8_t estop;
} cfw_view;

void cfw_view_of(const cfw *fw, cfw_view *view);

size_t cfw_size(void)
{
    return sizeof(cfw);
}

void cfw_view_of(const cfw *fw, cfw_view *view)
{
    view->fed_at = fw->fed_at;
    view->first_command_at = fw->first_command_at;
    view->bad_frames = fw->bad_frames;
    view->refused = fw->refused;
    view->commands = fw->commands;
    view->stops = fw->stops;
    view->tripped = fw->tripped;
    view->commanded = fw->commanded;
    view->estop = fw->estop;
}
