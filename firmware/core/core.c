/* The control tick: sensors -> filter -> planner -> safety -> controllers,
 * telemetry out at its own rate. Everything the board decides happens here
 * or in the modules it calls; the board only moves bytes and pins. */
#include <string.h>
#include "core.h"
#include "core_state.h"
#include "comms.h"
#include "control.h"
#include "events.h"
#include "filter.h"
#include "joint_config.h"
#include "params.h"
#include "planner.h"
#include "safety.h"
#include "settings.h"

core_state_t core_state;
static avg_filter_t enc_filter[CORE_JOINTS];
static uint16_t telemetry_acc;    /* telemetry_hz accumulated per tick; a frame each tick_hz */

uint32_t core_tick_period_us(void)
{
    /* recomputed only when the rate changes: a 32-bit division is ~600 AVR cycles */
    static uint16_t hz;
    static uint32_t period_us;
    const uint16_t want = settings.tick_hz ? settings.tick_hz : CORE_TICK_HZ;
    if (want != hz) {
        hz = want;
        period_us = 1000000UL / hz;
    }
    return period_us;
}

void core_init(uint32_t now_us, uint8_t reset_cause)
{
    memset(&core_state, 0, sizeof core_state);
    joint_config_reset();
    settings_reset();
    params_load_or_defaults();
    core_state.now_us = now_us;
    core_state.last_rx_us = now_us;
    core_state.reset_cause = reset_cause;
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        filter_reset(&enc_filter[j]);
    real_t zero[CORE_JOINTS] = {0};
    planner_init(zero, core_tick_period_us());
    telemetry_acc = 0;
    comms_init();
    safety_init((reset_cause & 0x08) ? FAULT_WATCHDOG : 0);
}

static void clamp_reference(void)
{
    /* Defence in depth: validated segments never leave the limits, but the
     * reference handed to the controllers is clamped all the same. */
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        const joint_config_t *c = &joint_cfg[j];
        if (!(core_state.q_ref[j] >= c->q_min))
            core_state.q_ref[j] = c->q_min;
        if (core_state.q_ref[j] > c->q_max)
            core_state.q_ref[j] = c->q_max;
        if (!(core_state.v_ref[j] >= -c->v_max))
            core_state.v_ref[j] = -c->v_max;
        if (core_state.v_ref[j] > c->v_max)
            core_state.v_ref[j] = c->v_max;
    }
}

static void drive(core_outputs_t *out)
{
    uint8_t mask = safety_drive_mask();
    out->enable = mask != 0;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        const joint_config_t *c = &joint_cfg[j];
        uint8_t on = (mask >> j) & 1u;
        out->servo_us[j] = 0;
        out->duty[j] = 0;
        if (c->actuator == ACTUATOR_SERVO) {
            if (on)
                out->servo_us[j] = control_servo_pulse(c, core_state.q_ref[j]);
            core_state.u[j] = out->servo_us[j];
        } else {
            if (on)
                out->duty[j] = control_linear_duty(c, core_state.q_ref[j], core_state.v_ref[j],
                                                   core_state.q_meas[j], 0);
            core_state.u[j] = out->duty[j];
        }
    }
    static const uint8_t led_of_state[6] = {2, 1, 1, 1, 1, 3};
    out->led = led_of_state[core_state.state < 6 ? core_state.state : 5];
}

void core_tick(uint32_t now_us, const core_inputs_t *in, core_outputs_t *out)
{
    const uint32_t dt = core_tick_period_us();
    core_state.now_us = now_us;
    core_state.ticks++;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        real_t counts = filter_update(&enc_filter[j], in->enc_raw[j]);
        core_state.q_meas[j] = joint_cfg[j].enc_offset + joint_cfg[j].enc_scale * counts;
    }
    for (uint8_t i = 0; i < CORE_LOADCELLS; i++)
        if (in->cells_fresh & (1u << i))
            core_state.force[i] = (real_t)in->cell_raw[i] * settings.cell_scale;

    planner_step(dt, core_state.q_ref, core_state.v_ref);
    if (planner_take_done()) {
        comms_send_event(EV_MOTION_DONE, 0);
        safety_motion_done();
    }
    safety_tick(in, dt);
    /* a fault may have frozen the reference this tick */
    planner_state(core_state.q_ref, 0, 0);
    if (planner_mode() == PLAN_HOLDING || planner_mode() == PLAN_IDLE)
        for (uint8_t j = 0; j < CORE_JOINTS; j++)
            core_state.v_ref[j] = 0;
    clamp_reference();
    drive(out);

    if (settings.telemetry_hz) {
        telemetry_acc += settings.telemetry_hz;
        if (telemetry_acc >= settings.tick_hz) {
            telemetry_acc -= settings.tick_hz;
            comms_send_telemetry();
        }
    }
}

void core_rx(const uint8_t *data, size_t len, uint32_t now_us)
{
    for (size_t i = 0; i < len; i++)
        comms_rx_byte(data[i], now_us);
}

size_t core_tx(uint8_t *buf, size_t max)
{
    return comms_tx(buf, max);
}

void core_note_overrun(void)
{
    if (core_state.overruns < 0xFFFF)
        core_state.overruns++;
}

void core_note_stack_peak(uint16_t bytes)
{
    core_state.stack_peak = bytes;
}
