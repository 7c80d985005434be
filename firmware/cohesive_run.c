/* The main loop over hal.h: see cohesive_run.h. */
#include "cohesive_run.h"

#include "hal.h"

void cfw_start(cfw_runner *run, const cfw_config *cfg)
{
    int32_t counts[3];
    uint32_t now = hal_micros();
    hal_encoder(counts);
    cfw_init(&run->fw, cfg, now, counts);
    run->next_tick = now;
}

void cfw_poll(cfw_runner *run)
{
    cfw *fw = &run->fw;
    /* The replies to 16 bytes fit in 128: two Hellos at most end in them (two Capabilities,
     * 72 bytes), with one Error 1 (46); a report is 38. A reply that does not fit is dropped. */
    uint8_t in[16], reply[128];
    cfw_out out;
    size_t n;
    uint32_t period = 1000000u / fw->cfg.loop_rate_hz;
    out.buf = reply;
    out.cap = sizeof reply;
    out.lost = 0;
    while ((n = hal_serial_read(in, sizeof in)) > 0) {
        out.len = 0;
        cfw_receive(fw, in, n, hal_micros(), &out); /* V1: the receipt is this read */
        hal_serial_write(reply, out.len);
    }
    if ((int32_t)(hal_micros() - run->next_tick) >= 0) {
        int32_t counts[3];
        float force[3], drive[3];
        uint32_t now = hal_micros();
        hal_encoder(counts);
        hal_load_cell(force);
        out.len = 0;
        cfw_tick(fw, now, counts, force, &out);
        hal_serial_write(reply, out.len);
        cfw_control(fw, now + period, counts, drive);
        hal_motor(drive);
        run->next_tick += period;
        if ((int32_t)(now - run->next_tick) > (int32_t)period) {
            run->next_tick = now + period; /* after a stall, no burst of catch-up periods */
        }
    }
}
