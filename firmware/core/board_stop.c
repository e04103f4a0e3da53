/* The smooth stops the board builds itself: a STOP, a fault's stop, the stop
 * when a stream runs dry (board_stop.h), and the abort that freezes the
 * reference where no stop fits. */
#include <math.h>
#include <string.h>
#include "board_stop.h"
#include "plan.h"
#include "fixed.h"
#include "fixed_product.h"
#include "joint_config.h"
#include "quintic.h"
#include "settings.h"
#include "yield.h"

#define STOP_TRIES 6          /* stop_time, stop_time / 2, ... stop_time / 32 */
#define STOP_MIN_TIME 0.01f   /* s: stop_time below this counts as this */
#define STOP_SPEED_SLACK 1.00001f   /* the speed bound's relative slack (segment-check.md) */
#define STOP_LIMIT_MARGIN 8   /* mantissa units a fast stop keeps inside the limits: the
                                 tick's evaluation rounds by a few */

/* The stop follows q(s) = q0 + V0 (s - s^3 + s^4/2) + A0 (s^2/2 - 2s^3/3 + s^4/4)
 * (normalised V0 = v0 T, A0 = a0 T^2): the quintic from (q0, v0, a0) to rest
 * at q0 + V0/2 + A0/12. Both terms are monotone in s, with speeds
 * V0 (1-s)^2 (1+2s) and A0 s (1-s)^2 <= 4/27 A0, so the whole-segment check
 * is exact and cheap (a stop must not stall the loop). Near a limit, shorter
 * stops travel less. (The integer build below bounds the speed more tightly.) */
uint8_t board_stop_build(const real_t q0[], const real_t v0[], const real_t a0[])
{
    real_t t = settings.stop_time > STOP_MIN_TIME ? settings.stop_time : STOP_MIN_TIME;
    for (int i = 0; i < STOP_TRIES; i++, t *= 0.5f) {
        if (t * 1e6f < (real_t)plan.tick_us)
            break;
        uint8_t ok = 1;
        real_t q1[CORE_JOINTS];
        for (uint8_t j = 0; j < CORE_JOINTS; j++) {
            core_yield();   /* only where the caller allows it (a MOVE) */
            const joint_config_t *c = &joint_cfg[j];
            const real_t dv = v0[j] * t / 2, da = a0[j] * t * t / 12;
            const real_t lo = q0[j] + (dv < 0 ? dv : 0) + (da < 0 ? da : 0);
            const real_t hi = q0[j] + (dv > 0 ? dv : 0) + (da > 0 ? da : 0);
            const real_t vpk = REAL_ABS(v0[j]) + REAL_ABS(a0[j]) * t * (4.0f / 27.0f);
            if (lo < c->q_min || hi > c->q_max || vpk > c->v_max * STOP_SPEED_SLACK) {
                ok = 0;
                break;   /* this t fails: on to the shorter one */
            }
            q1[j] = q0[j] + dv + da;
        }
        if (ok) {
            plan.scratch.duration = t;
            for (uint8_t j = 0; j < CORE_JOINTS; j++) {
                core_yield();
                quintic_from_boundary(q0[j], v0[j], a0[j], q1[j], 0, 0, t, plan.scratch.c[j]);
            }
            return 1;
        }
    }
    return 0;
}


/* ---- the same stop in integers, from the tick's own numbers ----
 *
 * In the mantissa units of its exponent e (fixed.h: 2^(e - 28) rad) the stop
 * of duration T is
 *     m = [Q, 2 v, 6 a, -2 v - 8 a, v + 3 a, 0],
 * q(s) = Q + 2 v (s - s^3 + s^4/2) + 12 a (s^2/2 - 2 s^3/3 + s^4/4), with
 * 2 v = v0 T and 12 a = a0 T^2 rounded to integers: the float stop's
 * polynomial, with the same exact bounds. Position: both terms are monotone,
 * so q lies between Q + min(0, v) + min(0, a) and Q + max(0, v) + max(0, a);
 * speed: speed_within. Both are compared in integers with the
 * limits, rounded towards refusal. The time bases and speed bounds of the
 * few durations are prepared once per parameter change (planner_prepare);
 * the stop itself only multiplies, shifts and compares. */

typedef struct {
    real_t duration, inv_us;
    uint32_t dur_us, vk, tk;
    uint8_t tb;
    int8_t vz;
} stop_time_t;

/* The configuration the integer stops were prepared from, and what they
 * need of it. */
static struct {
    uint8_t ready, gen;   /* gen: counts the preparations */
    real_t stop_time, q_min[CORE_JOINTS], q_max[CORE_JOINTS], v_max[CORE_JOINTS];
    uint32_t t0k;                                     /* the first duration, T0 = t0k * 2^(t0z - 32) s */
    int8_t t0z;
    uint32_t t0k2;                                    /* (t0k^2 / 2^32) * 2/3 (ratio_squared) */
    uint32_t x_big;                                   /* 2^(25 - t0z): v0 T0 / 2 from here on needs e > 4 */
    stop_time_t time[STOP_TRIES];                     /* T0 / 2^i as a slot's time base */
    int32_t q_lo[CORE_JOINTS], q_hi[CORE_JOINTS];     /* limits, fixed.h, rounded inwards */
    uint32_t v_lim[STOP_TRIES][CORE_JOINTS];          /* v_max T0 / 2^i, fixed.h rad, rounded down */
} prep;

/* Whether x and y are the same number, bit for bit (cheaper than a float
 * comparison on the AVR). */
static uint8_t same(const real_t *x, const real_t *y)
{
    if (sizeof(real_t) == sizeof(uint32_t)) {
        uint32_t a, b;
        memcpy(&a, x, sizeof a);
        memcpy(&b, y, sizeof b);
        return a == b;
    }
    return !memcmp(x, y, sizeof *x);
}

/* Whether prep was made from the configuration as it is now. */
static uint8_t prep_current(void)
{
    if (!prep.ready || !same(&prep.stop_time, &settings.stop_time))
        return 0;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        const joint_config_t *c = &joint_cfg[j];
        if (!same(&prep.q_min[j], &c->q_min) || !same(&prep.q_max[j], &c->q_max) || !same(&prep.v_max[j], &c->v_max))
            return 0;
    }
    return 1;
}

void planner_prepare(void)
{
    if (prep_current())
        return;
    prep.ready = 0;   /* a stop in a tick run meanwhile takes the float build */
    slot_t d;
    real_t t = settings.stop_time > STOP_MIN_TIME ? settings.stop_time : STOP_MIN_TIME;
    int z = 0;
    const real_t f = frexp(t, &z);   /* t = f 2^z, f in [0.5, 1) */
    prep.t0k = (uint32_t)ldexp(f, 32);
    prep.t0z = (int8_t)z;
    prep.t0k2 = fx_mulhi_u(fx_mulhi_u(prep.t0k, prep.t0k), 2863311531UL);   /* 2/3 * 2^32 */
    prep.x_big = 25 - z < 32 ? 1UL << (25 - z) : 0xFFFFFFFFUL;
    for (uint8_t i = 0; i < STOP_TRIES; i++, t *= 0.5f) {
        core_yield();
        trajectory_convert_time(&d, t);
        stop_time_t *s = &prep.time[i];
        s->duration = d.duration;
        s->inv_us = d.inv_us;
        s->dur_us = d.dur_us;
        s->vk = d.vk;
        s->tk = d.tk;
        s->tb = d.tb;
        s->vz = d.vz;
        for (uint8_t j = 0; j < CORE_JOINTS; j++)
            prep.v_lim[i][j] = (uint32_t)ldexp(joint_cfg[j].v_max * STOP_SPEED_SLACK * t, FX_BITS);
    }
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        const joint_config_t *c = &joint_cfg[j];
        prep.q_lo[j] = fx_from_real(c->q_min) + 1;   /* fx_from_real rounds to nearest */
        prep.q_hi[j] = fx_from_real(c->q_max) - 1;
        prep.q_min[j] = c->q_min;
        prep.q_max[j] = c->q_max;
        prep.v_max[j] = c->v_max;
    }
    prep.stop_time = settings.stop_time;
    prep.gen++;
    prep.ready = 1;
}

/* x 2^z, rounded to nearest; callers keep a left shift from overflowing */
static inline int32_t shift_round(int32_t x, int8_t z)
{
    if (z >= 0)
        return (int32_t)((uint32_t)x << z);
    if (z < -30)
        return 0;
    return (int32_t)((x + (1L << (-z - 1))) >> -z);
}

static uint32_t magnitude(int32_t x)
{
    return x < 0 ? 0u - (uint32_t)x : (uint32_t)x;
}

/* At least 4/27 x: 0.1484 > 0.1481. */
static uint32_t four27(uint32_t x)
{
    return (x >> 3) + (x >> 6) + (x >> 7) + 3;
}

/* Whether the stop's largest |dq/ds| = |V (1-s)^2 (1+2s) + A s (1-s)^2| is
 * at most lim, from |V| and |A| (below 2^30). Opposed (braking) it is at
 * most the larger of |V| and 4/27 (|A| - 2 |V|): where the sum is negative
 * its size is (1-s)^2 (|A| s - |V| (1 + 2s)) <= (|A| - 2|V|) s (1-s)^2. Of the same sign its exact value is
 * 4 (3V + A)^3 / (27 (2V + A)^2), which is at most V + 4/27 A and at most
 * V + A^2 / (12 V): the difference of the two, times 27 (2V + A)^2 / V^3, is
 * 5 e^3 + 9/4 e^4 >= 0 for e = A / V. The last settles a stop from near the
 * speed bound, still accelerating; with A < V it is bounded above in
 * integers as V + (A / 256 + 1) (f + 1) / 12 + 1, f = floor(256 A / V). */
static inline uint8_t speed_within(uint32_t v, uint32_t a, uint8_t same_sign, uint32_t lim)
{
    if (!same_sign) {
        const uint32_t over = a > 2 * v ? a - 2 * v : 0;
        return v <= lim && four27(over) <= lim;
    }
    if (v + four27(a) <= lim)
        return 1;
    if (a >= v || v > lim)
        return 0;
    uint32_t r = a;
    uint16_t f = 0;
    for (uint8_t i = 0; i < 8; i++) {   /* f = floor(256 a / v) by long division */
        r <<= 1;
        f <<= 1;
        if (r >= v) {
            r -= v;
            f |= 1;
        }
    }
    const uint32_t extra = fx_mulhi_u(((a >> 8) + 1) * (uint32_t)(f + 1), 357913942UL) + 2;   /* / 12, up */
    return v + extra <= lim;
}

/* What a joint's stop is made of, in its mantissa units (2^(e - 28) rad):
 * position q, v = v0 T / 2 and a = a0 T^2 / 12 of the duration tried. */
typedef struct {
    int32_t q, v, a;
    int8_t e;
} stop_joint_t;

/* The stop's time ratio, once per stop: T0 / T_s = r 2^(t0z + vz - 28) for
 * slot s (r = t0k vk / 2^32), and r2 = (r^2 / 2^32) * 2/3 (the 1/12 of a,
 * times 8), from t0k2 = (t0k^2 / 2^32) * 2/3. */
static uint32_t ratio_squared(const slot_t *s)
{
    return fx_mulhi_u(prep.t0k2, fx_mulhi_u(s->vk, s->vk));
}

/* Joint j's stop figures for the first duration T0 from the state q, v
 * (fixed.h) and d2 = (d^2q/dtau^2) / 8 of slot s at the instant, in s's
 * mantissa units (exponent es, velocity exponent vzs); r2: ratio_squared.
 * 0 where the stop would need an exponent beyond fx_mantissas' range. */
static inline uint8_t stop_joint(stop_joint_t *o, int32_t q, int32_t v, int32_t d2, int8_t es, int8_t vzs,
                          uint32_t r2)
{
    /* v0 T0 / 2 = X 2^(sv - e) and a0 T0^2 / 12 = Y 2^(sa - e), in units 2^(e - 28):
     * a0 T0^2 = 8 d2 (T0 / T_s)^2 2^(es - e) */
    const int32_t x = fx_times(v, prep.t0k), y = fx_times(d2, r2);
    const int8_t sv = (int8_t)(prep.t0z + 3), sa = (int8_t)(2 * prep.t0z + 2 * vzs + es + 8);
    /* e so that |q| < 2^26, |v| < 2^24 and |a| < 2^22: the mantissas' sum
     * (|q| + 5 |v| + 17 |a|) stays below 2^28 */
    int8_t e = 4;
    const int8_t ea = (int8_t)(fx_bit_length(magnitude(y)) + sa - 22);
    if (ea > e) e = ea;
    if (magnitude(x) >= prep.x_big) {   /* rare: the bit length needed only then */
        const int8_t ev = (int8_t)(fx_bit_length(magnitude(x)) + sv - 24);
        if (ev > e) e = ev;
    }
    if (magnitude(q) >= (1UL << 26)) {
        const int8_t eq = (int8_t)(fx_bit_length(magnitude(q)) - 22);
        if (eq > e) e = eq;
    }
    if (e > 20)
        return 0;
    o->e = e;
    o->q = shift_round(q, (int8_t)(4 - e));
    o->v = shift_round(x, (int8_t)(sv - e));
    o->a = shift_round(y, (int8_t)(sa - e));
    return 1;
}

/* The longest prepared duration whose stop from figures o (for T0) keeps
 * every joint inside its limits and under its speed bound, built into d.
 * 0 when none fits. */
static uint8_t stop_fit(stop_joint_t o[], slot_t *d)
{
    for (uint8_t i = 0; i < STOP_TRIES; i++) {
        const stop_time_t *tm = &prep.time[i];
        if (tm->dur_us < plan.tick_us)
            break;
        if (i > 0)
            for (uint8_t j = 0; j < CORE_JOINTS; j++) {
                o[j].v >>= 1;   /* half the duration: v0 T / 2 halves, a0 T^2 / 12 quarters */
                o[j].a >>= 2;
            }
        uint8_t j = 0;
        for (; j < CORE_JOINTS; j++) {
            const int32_t v = o[j].v, a = o[j].a;
            const int32_t lo = o[j].q + (v < 0 ? v : 0) + (a < 0 ? a : 0);
            const int32_t hi = o[j].q + (v > 0 ? v : 0) + (a > 0 ? a : 0);
            /* the limits in the joint's units, rounded inwards; travel outwards keeps the
             * evaluation's margin from them, a stop that goes no further out than where it
             * starts needs its start inside the limit (as fixed.h rounds it) */
            const uint8_t z = (uint8_t)(o[j].e - 4);
            const int32_t q_lo = z ? -((-prep.q_lo[j]) >> z) : prep.q_lo[j];
            const int32_t q_hi = z ? prep.q_hi[j] >> z : prep.q_hi[j];
            const uint32_t lim = z ? prep.v_lim[i][j] >> z : prep.v_lim[i][j];
            const uint8_t lo_out = lo == o[j].q ? lo < q_lo - 1 : lo < q_lo + STOP_LIMIT_MARGIN;
            const uint8_t hi_out = hi == o[j].q ? hi > q_hi + 1 : hi > q_hi - STOP_LIMIT_MARGIN;
            if (lo_out || hi_out || !speed_within(magnitude(v) << 1, (magnitude(a) << 3) + (magnitude(a) << 2), (v < 0) == (a < 0), lim))
                break;
        }
        if (j < CORE_JOINTS)
            continue;   /* this duration fails: on to the shorter one */
        d->duration = tm->duration;
        d->inv_us = tm->inv_us;
        d->dur_us = tm->dur_us;
        d->vk = tm->vk;
        d->tk = tm->tk;
        d->tb = tm->tb;
        d->vz = tm->vz;
        d->rest_end = 1;
        for (j = 0; j < CORE_JOINTS; j++) {
            const int32_t v = o[j].v, a = o[j].a;
            int32_t *m = d->m[j];
            const int32_t v2 = v + v, a2 = a + a;   /* shifts and adds, not products */
            m[0] = o[j].q;
            m[1] = v2;
            m[2] = a2 + a2 + a2;
            m[3] = -v2 - ((a2 + a2) + (a2 + a2));
            m[4] = v + a2 + a;
            m[5] = 0;
            d->e[j] = o[j].e;
        }
        return 1;
    }
    return 0;
}

/* The smooth stop in integers from the reference (the tick's fx_q, fx_v) on
 * the running slot. 0 when none fits or prep is stale. */
static uint8_t stop_fast(void)
{
    if (plan.count == 0 || !prep_current())
        return 0;
    const slot_t *s = &plan.queue[plan.head];
    const uint16_t t = (uint16_t)(trajectory_tau(s, plan.seg_us) >> 16);
    const uint32_t r2 = ratio_squared(s);
    stop_joint_t o[CORE_JOINTS];
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        if (!stop_joint(&o[j], plan.fx_q[j], plan.fx_v[j], trajectory_second_derivative(s, j, t), s->e[j], s->vz, r2))
            return 0;
    if (!stop_fit(o, plan.queue))
        return 0;
    plan_run(plan.queue, 0, PLAN_STOPPING);
    return 1;
}

/* The smooth stop in integers from the end of slot s (tau = 1), built into
 * d (which may be s: s is read first). 0 when none fits or prep is stale. */
static uint8_t stop_from_end(const slot_t *s, slot_t *d)
{
    if (!prep_current())
        return 0;
    /* q = sum m, q' = sum k m, q'' / 8 = sum k (k - 1) m / 8 */
    const uint32_t r2 = ratio_squared(s);
    stop_joint_t o[CORE_JOINTS];
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        const int32_t *m = s->m[j];
        const int32_t d1 = m[1] + 2 * m[2] + fx_times3(m[3]) + 4 * m[4] + fx_times5(m[5]);
        const int32_t d2 = (m[2] >> 2) + (fx_times3(m[3]) >> 2) + (fx_times3(m[4]) >> 1) + (fx_times5(m[5]) >> 1);
        const int32_t v = shift_round(fx_mulhi(d1, s->vk), (int8_t)(s->vz + s->e[j]));
        if (!stop_joint(&o[j], trajectory_end_q(s, j), v, d2, s->e[j], s->vz, r2))
            return 0;
    }
    return stop_fit(o, d);
}

uint8_t board_stop_at(const slot_t *s, uint32_t us, slot_t *d)
{
    if (us >= s->dur_us)
        return stop_from_end(s, d);
    if (!prep_current())
        return 0;
    const uint32_t t = trajectory_tau(s, us);
    const uint32_t r2 = ratio_squared(s);
    stop_joint_t o[CORE_JOINTS];
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        core_yield();   /* a MOVE's stop-then-go: due ticks run between joints */
        int32_t q, v;
        trajectory_eval(s, j, t, &q, &v);
        if (!stop_joint(&o[j], q, v, trajectory_second_derivative(s, j, (uint16_t)(t >> 16)), s->e[j], s->vz, r2))
            return 0;
    }
    core_yield();
    return stop_fit(o, d);
}

/* The stop kept ready for the queue's tail (board_stop_ready_tail): slot
 * `slot` holds the stop from the end of slot `tail`, built for this queue
 * (epoch), preparation (gen) and control period. */
static struct {
    uint8_t ready, slot, tail, epoch, gen;
    uint32_t tick_us;
} dry;

void board_stop_ready_tail(void)
{
    dry.ready = 0;
    if (plan.count == 0 || plan.count >= CORE_QUEUE_LEN)
        return;   /* nothing to stop from, or no free slot to keep it in */
    const uint8_t tail = (uint8_t)((plan.head + plan.count - 1) % CORE_QUEUE_LEN);
    const uint8_t slot = (uint8_t)((tail + 1) % CORE_QUEUE_LEN);
    if (plan.queue[tail].rest_end || !stop_from_end(&plan.queue[tail], &plan.queue[slot]))
        return;   /* it ends at rest, or no integer stop fits: the tick builds its own */
    dry.slot = slot;
    dry.tail = tail;
    dry.epoch = plan.epoch;
    dry.gen = prep.gen;
    dry.tick_us = plan.tick_us;
    dry.ready = 1;
}

void planner_abort(void)
{
    plan_drop();
}

void planner_stop(void)
{
    if (!plan_moving()) {
        /* idle or holding: already at rest; drop what is queued */
        planner_abort();
        return;
    }
    if (stop_fast())
        return;
    /* the float build: where the prepared figures are stale or none fits */
    plan_ref_accel();
    const joint_state_t *r = plan_ref();
    if (board_stop_build(r->q, r->v, r->a)) {
        /* converted in place, in one piece: the tick's stops must be quick */
        joint_state_t end;
        trajectory_convert(plan.queue, &end, &plan.scratch, 1, 0);
        plan_run(plan.queue, &end, PLAN_STOPPING);
    } else {
        planner_abort();   /* failing all, freeze */
    }
}

void board_stop_when_dry(uint8_t k)
{
    /* the stop kept ready, if it is still the one for this queue's end */
    if (dry.ready && dry.tail == k && dry.epoch == plan.epoch && dry.gen == prep.gen &&
        dry.tick_us == plan.tick_us && prep_current()) {
        dry.ready = 0;
        plan_run_at(dry.slot, PLAN_STOPPING);
        return;
    }
    plan.mode = PLAN_RUNNING;   /* a stop is built only from a moving mode */
    if (stop_from_end(&plan.queue[k], plan.queue)) {
        plan_run(plan.queue, 0, PLAN_STOPPING);
        return;
    }
    plan_ref_set(&plan.tail);   /* the float build, from the tail's end state */
    planner_stop();
}
