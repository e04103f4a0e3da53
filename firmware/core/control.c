#include "control.h"
#include "fixed.h"

uint16_t control_servo_pulse(const joint_config_t *c, const joint_fx_t *f, int32_t q_ref)
{
    /* us * 2^16: the calibration's gain and centre (joint_fx.c) */
    int32_t us = f->offset + fx_mul(q_ref, f->gain);
    const int32_t lo = (int32_t)c->servo_min_us << 16, hi = (int32_t)c->servo_max_us << 16;
    if (us < lo)
        us = lo;
    if (us > hi)
        us = hi;
    return (uint16_t)((us + 0x8000) >> 16);
}

static int32_t bounded(int32_t x)
{
    const int32_t lim = 32L << FX_BITS;   /* 2^29 */
    return x > lim ? lim : x < -lim ? -lim : x;
}

int16_t control_linear_duty(const joint_fx_t *f, int32_t q_ref, int32_t v_ref, int32_t q_meas,
                            int32_t *v_cmd)
{
    int32_t err = (int32_t)((uint32_t)q_ref - (uint32_t)q_meas);
    if ((q_ref ^ q_meas) < 0 && (err ^ q_ref) < 0)   /* overflowed: saturate */
        err = q_ref < 0 ? INT32_MIN : INT32_MAX;
    if (err < f->deadband && err > -f->deadband)
        err = 0;
    /* saturating: both terms cut at 32 rad/s (above any v_max) cannot overflow the sum */
    int32_t v = bounded(v_ref) + bounded(fx_mul(f->gain, err));
    if (v > f->v_max)
        v = f->v_max;
    if (v < -f->v_max)
        v = -f->v_max;
    if (v_cmd)
        *v_cmd = v;
    /* duty is the fraction of full speed: the actuator runs at v_max at full
     * duty (per mille * 2^8, rounded half away from zero) */
    const int32_t d = fx_mul(v, f->offset);
    return (int16_t)(d >= 0 ? (d + 128) >> 8 : -((-d + 128) >> 8));
}
