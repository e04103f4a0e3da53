/* The control tick: sensors -> filter -> planner -> safety -> controllers,
 * telemetry out at its own rate. Everything the board decides happens here
 * or in the modules it calls; the board only moves bytes and pins. */
#include <string.h>
#include "core.h"
#include "core_state.h"
#include "commands.h"
#include "comms.h"
#include "control.h"
#include "events.h"
#include "filter.h"
#include "fixed.h"
#include "joint_config.h"
#include "joint_fx.h"
#include "params.h"
#include "planner.h"
#include "report.h"
#include "safety.h"
#include "settings.h"
#include "txbuf.h"
#include "yield.h"

static avg_filter_t enc_filter[CORE_JOINTS];
static uint16_t telemetry_acc;    /* telemetry_hz accumulated per tick; a frame each tick_hz */
static uint8_t in_request;        /* core_rx runs: ticks in its yields hold their telemetry */

uint32_t core_tick_period_us(void)
{
    core_config_derive();
    return settings_fx.tick_us;
}

void core_init(uint32_t now_us, uint8_t reset_cause)
{
    memset(&core_state, 0, sizeof core_state);
    joint_config_reset();
    settings_reset();
    params_load_or_defaults();
    core_config_changed();
    core_config_derive();
    core_state.now_us = now_us;
    core_state.last_rx_us = now_us;
    core_state.reset_cause = reset_cause;
    memset(core_state.cell_age, 0xFF, sizeof core_state.cell_age);   /* never heard from */
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        filter_reset(&enc_filter[j]);
    real_t zero[CORE_JOINTS] = {0};
    planner_init(zero, core_tick_period_us());
    telemetry_acc = 0;
    in_request = 0;
    report_init();
    comms_init();
    commands_init();
    txbuf_init();
    safety_init((reset_cause & 0x08) ? FAULT_WATCHDOG : 0);
}

/* Defence in depth: validated segments never leave the limits, but the
 * reference handed to the controllers is clamped all the same. */
static void take_reference(const int32_t q[], const int32_t v[])
{
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        const joint_fx_t *f = &joint_fx[j];
        core_state.q_ref_fx[j] = q[j] < f->q_min ? f->q_min : q[j] > f->q_max ? f->q_max : q[j];
        const int32_t x = v ? v[j] : 0;
        core_state.v_ref_fx[j] = x < -f->v_max ? -f->v_max : x > f->v_max ? f->v_max : x;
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
                out->servo_us[j] = control_servo_pulse(c, &joint_fx[j], core_state.q_ref_fx[j]);
            core_state.u[j] = (int16_t)out->servo_us[j];
        } else {
            if (on)
                out->duty[j] = control_linear_duty(&joint_fx[j], core_state.q_ref_fx[j],
                                                   core_state.v_ref_fx[j], core_state.q_meas_fx[j], 0);
            core_state.u[j] = out->duty[j];
        }
    }
    static const uint8_t led_of_state[6] = {2, 1, 1, 1, 1, 3};
    out->led = led_of_state[core_state.state < 6 ? core_state.state : 5];
}

void core_tick(uint32_t now_us, const core_inputs_t *in, core_outputs_t *out)
{
    const uint32_t dt = core_tick_period_us();   /* derives changed configuration first */
    core_state.now_us = now_us;
    core_state.ticks++;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        /* offset + scale * mean: a 32x16-bit product (joint_fx.h) */
        const joint_fx_t *f = &joint_fx[j];
        const uint16_t sum = filter_update(&enc_filter[j], in->enc_raw[j]);
        const int32_t d = (int32_t)(fx_mul_u16(f->enc_k, sum) << f->enc_shift);
        core_state.q_meas_fx[j] = f->enc_off + (f->enc_neg ? -d : d);
    }
    /* A cell's age counts the ticks that ran (a paused loop, as during an
     * EEPROM write, gave the cells no chance to be read); a cell older than
     * cell_timeout_ms is not alive and its force is not trusted. */
    uint8_t alive = 0;
    uint16_t *age = core_state.cell_age;
    for (uint8_t i = 0, bit = 1; i < CORE_LOADCELLS; i++, bit <<= 1, age++) {
        if (in->cells_fresh & bit) {
            core_state.cell_raw[i] = in->cell_raw[i] - settings_fx.cell_tare[i];
            *age = 0;
        } else if (*age != 0xFFFF) {
            ++*age;
        }
        if (*age <= settings_fx.cell_timeout_ticks)
            alive |= bit;
    }
    core_state.cells_alive = alive;

    if (core_state.recalibrated) {
        core_state.recalibrated = 0;
        safety_recalibrated();
    }

    int32_t q[CORE_JOINTS], v[CORE_JOINTS];
    planner_step(dt, q, v);
    if (planner_take_done()) {
        report_event(EV_MOTION_DONE, 0);
        safety_motion_done();
    }
    take_reference(q, v);
    /* a fault may have frozen the reference this tick */
    if (safety_tick(in, dt)) {
        real_t held[CORE_JOINTS];
        planner_state(held, 0, 0);
        for (uint8_t j = 0; j < CORE_JOINTS; j++)
            q[j] = fx_from_real(held[j]);
        const uint8_t moving = planner_mode() == PLAN_RUNNING || planner_mode() == PLAN_STOPPING;
        take_reference(q, moving ? v : 0);
    } else if (planner_mode() == PLAN_HOLDING || planner_mode() == PLAN_IDLE) {
        for (uint8_t j = 0; j < CORE_JOINTS; j++)
            core_state.v_ref_fx[j] = 0;
    }
    drive(out);

    /* A frame falls due every tick_hz / telemetry_hz ticks. One due while the
     * board works on a request (a tick run in its yields) is held and sent
     * after the reply (core_tx): the reply does not wait behind it; frames
     * due while some are held are held too, so they keep their order. */
    if (settings.telemetry_hz) {
        telemetry_acc += settings.telemetry_hz;
        if (telemetry_acc >= settings.tick_hz) {
            telemetry_acc -= settings.tick_hz;
            if (in_request || report_held())
                report_telemetry_held();
            else
                report_telemetry();
        }
    }
}

void core_rx(const uint8_t *data, size_t len, uint32_t now_us)
{
    in_request = 1;
    for (size_t i = 0; i < len; i++) {
        const frame_decoder_t *f = comms_rx_byte(data[i]);
        if (f)
            commands_dispatch(frame_version(f), frame_type(f), frame_seq(f), frame_payload(f),
                              frame_payload_len(f), frame_crc(f), now_us);
    }
    /* a parameter these frames set is derived here, between ticks, not in the
     * next tick (the derivation takes several tick periods' worth of cycles),
     * letting a due tick run between joints */
    yield_allow(1);
    core_config_derive();
    planner_prepare();
    yield_allow(-1);
    in_request = 0;
}

void core_rx_discard(void)
{
    comms_rx_discard();
}

void core_note_rx_lost(uint16_t frames)
{
    comms_note_rx_lost(frames);
}

size_t core_tx(uint8_t *buf, size_t max)
{
    size_t n = txbuf_take(buf, max);
    /* held telemetry follows once the buffer (the reply) is out, a frame at a
     * time while the caller has room (on the board: one a call) */
    while (n < max && !in_request && report_release_one())
        n += txbuf_take(buf + n, max - n);
    return n;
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
