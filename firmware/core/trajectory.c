/* The trajectory in fixed point (trajectory.h): converting a segment into the
 * integers the tick evaluates, and evaluating them. */
#include <math.h>
#include "trajectory.h"
#include "fixed.h"
#include "fixed_product.h"
#include "joint_config.h"
#include "quintic.h"
#include "real.h"
#include "segment_check.h"
#include "status.h"
#include "yield.h"

#define REST_V 1e-6f   /* rad/s: below this an end state counts as rest */
#define REST_A 1e-4f   /* rad/s^2: likewise */

uint8_t trajectory_duration_ok(real_t t, uint32_t tick_us)
{
    return t * 1e6f >= (real_t)tick_us && t <= PLANNER_MAX_DURATION;   /* NaN fails it */
}

/* tk and tb of the slot: (2^63 - 1) / n for n = us << tb in [2^31, 2^32),
 * by long division (the quotient fits 32 bits; the first 31 bits of the
 * dividend, all ones, are below n). */
void trajectory_time_base(slot_t *d, uint32_t us)
{
    uint8_t b = 0;
    if (!us)
        us = 1;   /* validated durations are >= one tick; never loop forever */
    while (!(us & 0x80000000UL)) {
        us <<= 1;
        b++;
    }
    uint32_t r = 0x7FFFFFFFUL, q = 0;
    for (uint8_t i = 0; i < 32; i++) {
        const uint8_t carry = (uint8_t)(r >> 31);
        r = r << 1 | 1u;
        q <<= 1;
        if (carry || r >= us) {
            r -= us;
            q |= 1u;
        }
    }
    d->tb = b;
    d->tk = q;
}

void trajectory_convert_time(slot_t *d, real_t duration)
{
    int z = 0;
    d->duration = duration;
    d->inv_us = 1.0f / (duration * 1e6f);
    d->dur_us = (uint32_t)(duration * 1e6f + 0.5f);
    trajectory_time_base(d, d->dur_us);
    frexp(d->inv_us * 1e6f, &z);          /* 1 / duration in [2^(z-1), 2^z) */
    d->vk = (uint32_t)ldexp(d->inv_us * 1e6f, 32 - z);
    d->vz = (int8_t)(z - 4);
    d->rest_end = 1;
}

void trajectory_convert_joint(slot_t *d, joint_state_t *end, const segment_t *s, uint8_t j, uint8_t at_rest)
{
    const real_t rate = d->inv_us * 1e6f;
    const int8_t e = fx_mantissas(s->c[j], d->m[j]);
    d->e[j] = e;
    /* the end state: q(1) = sum m (what the tick ends on), q'(1) = sum k m[k] / T,
     * q''(1) = sum k (k - 1) m[k] / T^2, in units of 2^(e - 28) */
    const int32_t *m = d->m[j];
    end->q[j] = trajectory_end_position(d, j);
    end->v[j] = end->a[j] = 0;
    if (!at_rest) {
        /* sum k m[k] is below 5 * 2^28; of sum k (k - 1) m[k] the first terms are
         * below 12 * 2^28 / 2, 20 m[5] is not */
        end->v[j] = ldexp((real_t)(m[1] + 2 * m[2] + 3 * m[3] + 4 * m[4] + 5 * m[5]), e - 28) * rate;
        end->a[j] = ldexp((real_t)(m[2] + 3 * m[3] + 6 * m[4]) + 10 * (real_t)m[5], e - 27) * rate * rate;
    }
    if (REAL_ABS(end->v[j]) > REST_V || REAL_ABS(end->a[j]) > REST_A)
        d->rest_end = 0;
}

void trajectory_convert(slot_t *d, joint_state_t *end, const segment_t *s, uint8_t at_rest, uint8_t yields)
{
    trajectory_convert_time(d, s->duration);
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        if (yields)
            core_yield();
        trajectory_convert_joint(d, end, s, j, at_rest);
    }
}

uint8_t trajectory_check_numbers(const segment_t *s, uint32_t tick_us, uint8_t *bad_joint)
{
    if (!real_is_finite(s->duration))
        return ST_NOT_FINITE;
    if (!trajectory_duration_ok(s->duration, tick_us))
        return ST_BAD_DURATION;
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        for (uint8_t k = 0; k < 6; k++)
            if (!(REAL_ABS(s->c[j][k]) <= SEGMENT_COEFF_MAX)) {   /* NaN fails it too */
                if (bad_joint)
                    *bad_joint = j;
                return ST_NOT_FINITE;
            }
    return ST_OK;
}

uint8_t trajectory_check_joint(const slot_t *d, uint8_t j)
{
    return segment_check_mantissas(d->m[j], d->e[j], d->duration, joint_cfg[j].q_min, joint_cfg[j].q_max,
                                   joint_cfg[j].v_max);
}

uint8_t trajectory_check(const segment_t *s, uint32_t tick_us, slot_t *d, joint_state_t *end, uint8_t at_rest,
                         uint8_t *bad_joint)
{
    uint8_t st = trajectory_check_numbers(s, tick_us, bad_joint);
    if (st != ST_OK)
        return st;
    trajectory_convert(d, end, s, at_rest, 1);
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        core_yield();
        st = trajectory_check_joint(d, j);
        if (st != ST_OK) {
            if (bad_joint)
                *bad_joint = j;
            return st;
        }
    }
    return ST_OK;
}

void trajectory_coeffs(const slot_t *s, uint8_t j, real_t c[6])
{
    for (uint8_t k = 0; k < 6; k++)
        c[k] = ldexp((real_t)s->m[j][k], s->e[j] - 28);
}

void trajectory_state(const slot_t *s, uint32_t us, real_t q[], real_t v[], real_t a[])
{
    real_t c[6];
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        core_yield();
        trajectory_coeffs(s, j, c);
        quintic_eval(c, s->duration, (real_t)us * s->inv_us, q ? &q[j] : 0, v ? &v[j] : 0, a ? &a[j] : 0);
    }
}

/* Horner on k (k - 1) m[k] / 8 at t (tau * 2^32), with 16 bits of tau or
 * all 32 (full) */
static inline __attribute__((always_inline)) int32_t second_derivative(const slot_t *s, uint8_t j, uint32_t t,
                                                                       uint8_t full)
{
    const int32_t *m = s->m[j];
    const uint16_t t16 = (uint16_t)(t >> 16);
    int32_t p = fx_times5(m[5]) >> 1;
    p = (full ? fx_times(p, t) : fx_times_16(p, t16)) + (fx_times3(m[4]) >> 1);
    p = (full ? fx_times(p, t) : fx_times_16(p, t16)) + (fx_times3(m[3]) >> 2);
    return (full ? fx_times(p, t) : fx_times_16(p, t16)) + (m[2] >> 2);
}

int32_t trajectory_second_derivative(const slot_t *s, uint8_t j, uint16_t t)
{
    return second_derivative(s, j, (uint32_t)t << 16, 0);
}

void trajectory_accel(const slot_t *s, uint32_t us, real_t a[])
{
    /* d^2q/dt^2 = 8 d2 2^(e - 28) / T^2 rad/s^2 */
    const uint32_t t = us < s->dur_us ? trajectory_tau(s, us) : 0xFFFFFFFFUL;
    const real_t rate = s->inv_us * 1e6f, rate2 = rate * rate;
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        a[j] = ldexp((real_t)second_derivative(s, j, t, 1), s->e[j] - 25) * rate2;
}

uint32_t trajectory_tau(const slot_t *s, uint32_t us)
{
    /* tau * 2^32 = us * 2^32 / dur_us (us < dur_us, so < 2^32) */
    return (uint32_t)fx_mulhi((int32_t)((us << s->tb) >> 1), s->tk) << 2;
}

static int32_t shifted(int32_t x, int8_t z)
{
    /* x * 2^z; the left shift through unsigned, as C leaves it undefined
     * for negative x (the same instruction) */
    return z >= 0 ? (int32_t)((uint32_t)x << z) : x >> -z;
}

void trajectory_eval(const slot_t *s, uint8_t j, uint32_t t, int32_t *q, int32_t *v)
{
    /* Horner on the mantissas; the products inline (fixed_product.h): they
     * are most of the tick's work */
    const int32_t *m = s->m[j];
    int32_t p = m[5], p1 = m[5];
    const uint16_t t16 = (uint16_t)(t >> 16);   /* the velocity needs no more */
    p = fx_times(p, t) + m[4];
    for (int8_t k = 3; k >= 0; k--) {
        p1 = fx_times_16(p1, t16) + p;
        p = fx_times(p, t) + m[k];
    }
    *q = shifted(p, (int8_t)(s->e[j] - 4));
    *v = shifted(fx_mulhi(p1, s->vk), (int8_t)(s->vz + s->e[j]));
}

real_t trajectory_end_position(const slot_t *s, uint8_t j)
{
    const int32_t *m = s->m[j];
    return ldexp((real_t)(m[0] + m[1] + m[2] + m[3] + m[4] + m[5]), s->e[j] - 28);
}

int32_t trajectory_end_q(const slot_t *s, uint8_t j)
{
    int32_t q1 = 0;
    for (uint8_t k = 0; k < 6; k++)
        q1 += s->m[j][k];
    return shifted(q1, (int8_t)(s->e[j] - 4));
}
