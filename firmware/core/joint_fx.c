#include <math.h>
#include "joint_fx.h"
#include "fixed.h"
#include "joint_config.h"
#include "protocol_gen.h"
#include "safety.h"
#include "settings.h"
#include "yield.h"

joint_fx_t joint_fx[CORE_JOINTS];
settings_fx_t settings_fx;
static uint8_t changed = 1;

void core_config_changed(void)
{
    changed = 1;
}

/* x * 2^bits rounded, saturating at the int32 range (no NaN: parameters are validated finite). */
static int32_t scaled(real_t x, int bits)
{
    const real_t y = ldexp(x, bits - FX_BITS);
    return fx_from_real(y);
}

static uint32_t to_u32(real_t x)
{
    return x >= 4.29e9f ? 0xFFFFFFFFu : (uint32_t)(x + (real_t)0.5);
}

/* Out of line: the check below runs every tick, without this one's register saves. */
static void __attribute__((noinline)) derive(void)
{
    changed = 0;
    settings_fx_t *s = &settings_fx;
    s->tick_us = 1000000UL / (settings.tick_hz ? settings.tick_hz : CORE_TICK_HZ);
    const real_t dt = (real_t)s->tick_us * 1e-6f;
    s->dt = (uint32_t)fx_from_real(dt);
    s->host_timeout_us = (uint32_t)settings.host_timeout_ms * 1000u;
    s->frozen_us = (uint32_t)settings.frozen_ms * 1000u;
    s->goal_us = to_u32(settings.goal_time * 1e6f);
    s->cell_limit = scaled(settings.force_limit / REAL_ABS(settings.cell_scale), 0);
    s->force_code_k2 = fx_from_real(settings.cell_scale * (2 * PROTO_SCALE_TELEMETRY_FORCE));
    s->cell_timeout_ticks = (uint16_t)(((uint32_t)settings.cell_timeout_ms * 1000u) / s->tick_us);
    for (uint8_t i = 0; i < CORE_LOADCELLS; i++)
        s->cell_tare[i] = (int32_t)settings.cell_tare[i];
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        /* a due tick may run between joints (core_rx allows it): each joint's
         * fields are all old or all new, and one PARAM_SET changes one value */
        core_yield();
        const joint_config_t *c = &joint_cfg[j];
        joint_fx_t *f = &joint_fx[j];
        f->enc_off = fx_from_real(c->enc_offset);
        /* the limits rounded inwards: a reference clamped to them (a hold at a
         * measured position past a limit) stays inside by the float's test too */
        f->q_min = fx_from_real(c->q_min);
        if (fx_to_real(f->q_min) < c->q_min)
            f->q_min++;
        f->q_max = fx_from_real(c->q_max);
        if (fx_to_real(f->q_max) > c->q_max)
            f->q_max--;
        f->v_max = fx_from_real(c->v_max);
        f->path_tol = fx_from_real(c->path_tol);
        f->goal_tol = fx_from_real(c->goal_tol);
        f->deadband = fx_from_real(c->deadband);
        /* angle = offset + (enc_k * sum) / 2^16 << enc_shift: one 32x16-bit product */
        real_t k = ldexp(REAL_ABS(c->enc_scale) / CORE_FILTER_WINDOW, FX_BITS + 16);
        f->enc_shift = 0;
        while (k >= (real_t)4294967040.0 && f->enc_shift < 16) {
            k *= (real_t)0.5;
            f->enc_shift++;
        }
        f->enc_k = (uint32_t)(k + (real_t)0.5);
        f->enc_neg = c->enc_scale < 0;
        f->travel = fx_from_real(SAFETY_FROZEN_TRAVEL * REAL_ABS(c->enc_scale) / dt);
        if (f->travel > INT32_MAX / 2)
            f->travel = INT32_MAX / 2;        /* the sum it is compared with must not overflow */
        const real_t jump = settings.jump_speed * dt / REAL_ABS(c->enc_scale) + SAFETY_JUMP_MARGIN;
        f->jump = jump >= 65535 ? 65535 : (uint16_t)jump;
        if (c->actuator == ACTUATOR_SERVO) {
            f->gain = scaled(c->servo_us_per_rad, 16);
            f->offset = scaled(c->servo_center_us, 16);
        } else {
            f->gain = fx_from_real(c->kp);
            f->offset = scaled(1000 / c->v_max, 8);
        }
    }
}

void core_config_derive(void)
{
    if (changed)
        derive();
}
