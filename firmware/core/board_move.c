/* The moves the board plans itself (planner_move_to): minimum angle jerk from
 * the reference state to a target at rest, the shortest the speed limits
 * allow or of a given duration, and where no single quintic makes it from a
 * moving state, a smooth stop followed by a move from rest. */
#include "plan.h"
#include "board_stop.h"
#include "fixed.h"
#include "joint_config.h"
#include "real.h"
#include "status.h"
#include "yield.h"

#define MIN_MOVE_TIME 0.05f    /* s: shortest move the board plans */
#define REPLAN_LEAD_US 40000u  /* us: how far ahead a stop-then-go starts (stop_then_go) */
#define REST_MOVE_ONE_PIECE_US 4000u   /* us: tick periods from which a move from rest is made in one piece */

/* PLANNER_CONT_TOL_Q and _V in fixed.h units */
#define FX_TOL_Q ((int32_t)(PLANNER_CONT_TOL_Q * FX_ONE))
#define FX_TOL_V ((int32_t)(PLANNER_CONT_TOL_V * FX_ONE))

/* Whether fixed.h values x and y are within tol (no overflow: both are
 * references of an arm inside its limits and speeds). */
static uint8_t near_fx(int32_t x, int32_t y, int32_t tol)
{
    const int32_t d = x - y;
    return d <= tol && d >= -tol;
}

/* The quintic from (q0, v0, a0) to q1 at rest in t seconds: what
 * quintic_from_boundary gives with v1 = a1 = 0 (the same floats: the terms
 * left out are exact zeros), without their arithmetic. */
static void to_rest(real_t q0, real_t v0, real_t a0, real_t q1, real_t t, real_t c[6])
{
    const real_t h = q1 - q0, V = v0 * t, A = a0 * t * t;
    c[0] = q0;
    c[1] = V;
    c[2] = A / 2;
    c[3] = 10 * h - 6 * V - 3 * A / 2;
    c[4] = -15 * h + 8 * V + 3 * A / 2;
    c[5] = 6 * h - 3 * V - A / 2;
}

/* Build in plan.scratch the rest-to-rest minimum-jerk move from q0 to q1 in
 * duration: q0 + h (10 tau^3 - 15 tau^4 + 6 tau^5), h = q1 - q0. */
static void build_rest_to_rest(const real_t q0[], const real_t q1[], real_t duration)
{
    plan.scratch.duration = duration;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        real_t *c = plan.scratch.c[j];
        const real_t h = q1[j] - q0[j];
        c[0] = q0[j];
        c[1] = c[2] = 0;
        c[3] = 10 * h;
        c[4] = -15 * h;
        c[5] = 6 * h;
    }
}

/* The velocity and acceleration of the reference r (plan_ref), zero unless
 * moving. */
static void current_va(const joint_state_t *r, real_t v[], real_t a[])
{
    plan_ref_accel();
    const uint8_t moving = plan_moving();
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        v[j] = moving ? r->v[j] : 0;
        a[j] = moving ? r->a[j] : 0;
    }
}

/* Whether the reference r rests exactly where the move in plan.scratch starts. */
static uint8_t rests_where_move_starts(const joint_state_t *r)
{
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        if (r->q[j] != plan.scratch.c[j][0] || r->v[j] != 0)
            return 0;
    return 1;
}

/* Duration at which the rest-to-rest minimum-jerk move from q0 to q1 peaks
 * (1.875 D / T) at the slowest joint's maximum speed; *slowest names that joint. */
static real_t rest_to_rest_time(const real_t q0[], const real_t q1[], uint8_t *slowest)
{
    real_t t = 0;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        real_t need = 1.875f * REAL_ABS(q1[j] - q0[j]) / joint_cfg[j].v_max;
        if (need > t) {
            t = need;
            *slowest = j;
        }
    }
    return t;
}

/* Whether the move of joint j from q0 (v0, a0) to q1 at rest in t seconds
 * (to_rest) surely exceeds its speed bound: its speed halfway, (1.875 h -
 * 0.4375 V - 0.03125 A) / t, beyond v_max by more than the whole-segment
 * check's slack and every rounding (the float one here, the mantissas'
 * there, both below 1e-6 of the coefficients' size). A point of the curve
 * outside is inside its hull, so the check refuses every move this refuses:
 * a cheap way past the durations that fail. */
static uint8_t surely_too_fast(real_t q0, real_t q1, real_t t, real_t v0, real_t a0, uint8_t j)
{
    const real_t h = q1 - q0, V = v0 * t, A = a0 * t * t;
    const real_t mid = REAL_ABS(1.875f * h - 0.4375f * V - 0.03125f * A);
    const real_t lim = joint_cfg[j].v_max * t * 1.001f;
    return mid > lim && mid > lim + 1e-6f * (REAL_ABS(q0) + 32 * (REAL_ABS(h) + REAL_ABS(V) + REAL_ABS(A)));
}

/* A move from q0 (v0, a0) to q1 at rest in t seconds, built, converted (into
 * d, end) and checked joint by joint, starting with joint *first, the one
 * that failed the last try: a failing try costs one joint. Due ticks run
 * between joints. */
static uint8_t try_move(const real_t q0[], const real_t q1[], real_t t, const real_t v0[], const real_t a0[],
                        slot_t *d, joint_state_t *end, uint8_t *first, uint8_t *bad_joint)
{
    if (!trajectory_duration_ok(t, plan.tick_us))
        return ST_BAD_DURATION;
    plan.scratch.duration = t;
    trajectory_convert_time(d, t);
    for (uint8_t i = 0; i < CORE_JOINTS; i++) {
        const uint8_t j = (uint8_t)((*first + i) % CORE_JOINTS);
        core_yield();
        to_rest(q0[j], v0[j], a0[j], q1[j], t, plan.scratch.c[j]);
        trajectory_convert_joint(d, end, &plan.scratch, j, 1);
        core_yield();
        const uint8_t st = trajectory_check_joint(d, j);
        if (st != ST_OK) {
            *first = j;
            if (bad_joint)
                *bad_joint = j;
            return st;
        }
    }
    return ST_OK;
}

/* The state where the stop in slot s ends, at rest. */
static void stop_end(const slot_t *s, joint_state_t *end)
{
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        end->q[j] = trajectory_end_position(s, j);
        end->v[j] = end->a[j] = 0;
    }
}

/* A new target no single quintic reaches within the speed limits from the
 * current (moving, accelerating) state: stop smoothly, then minimum jerk from
 * rest. Building and converting take time of the CPU, so due ticks run
 * meanwhile and the plan goes on: the stop starts where the plan will be
 * REPLAN_LEAD_US from now (the segment running then ends there, what follows
 * is dropped), or twice that where no stop fits (at the peak of a move at
 * full speed, still accelerating). Refused (BAD_STATE) if the plan reached
 * that point or changed course first. The stop is built in integers from the
 * queued slot (board_stop_at), in float where that finds none (or the
 * preparation is stale); both checks are analytic. */
static uint8_t stop_then_go(const real_t q[CORE_JOINTS])
{
    uint8_t k, fits, st = ST_OK;
    uint32_t us, lead = REPLAN_LEAD_US;
    slot_t d[2];
    joint_state_t end;
    real_t q0[CORE_JOINTS], v0[CORE_JOINTS], a0[CORE_JOINTS];
    plan_mark_t mark;
    plan_work_begin(&mark);
    do {
        k = plan.head;
        us = plan.seg_us + lead;
        for (uint8_t ahead = 1; us > plan.queue[k].dur_us && ahead < plan.count; ahead++) {
            us -= plan.queue[k].dur_us;
            k = (uint8_t)((k + 1) % CORE_QUEUE_LEN);
        }
        if (us > plan.queue[k].dur_us)
            us = plan.queue[k].dur_us;   /* the plan ends sooner: from its end */
        fits = board_stop_at(&plan.queue[k], us, &d[0]);
        if (fits) {
            stop_end(&d[0], &end);
        } else {
            trajectory_state(&plan.queue[k], us, q0, v0, a0);
            fits = board_stop_build(q0, v0, a0);
            if (fits)
                trajectory_convert(&d[0], &end, &plan.scratch, 1, 1);
        }
        lead *= 2;
    } while (!fits && lead <= 2 * REPLAN_LEAD_US);
    if (!fits)
        st = ST_SPEED;
    else {
        uint8_t slowest = 0;
        real_t t = rest_to_rest_time(end.q, q, &slowest);
        if (t < MIN_MOVE_TIME)
            t = MIN_MOVE_TIME;
        build_rest_to_rest(end.q, q, t * (1 + 1e-6f));
        trajectory_convert(&d[1], &end, &plan.scratch, 1, 1);
    }
    const uint8_t changed = plan_work_end(&mark);
    if (st != ST_OK)
        return st;
    /* k still queued, at the same place (no segment was appended meanwhile) */
    const uint8_t now_ahead = (uint8_t)((k + CORE_QUEUE_LEN - plan.head) % CORE_QUEUE_LEN);
    if ((changed & (PLAN_DROPPED | PLAN_MODE)) || now_ahead >= plan.count ||
        (now_ahead == 0 && plan.seg_us >= us) || now_ahead + 3 > CORE_QUEUE_LEN)
        return ST_BAD_STATE;
    plan.queue[k].dur_us = us;
    plan.count = (uint8_t)(now_ahead + 3);
    plan.queue[(uint8_t)((k + 1) % CORE_QUEUE_LEN)] = d[0];
    plan.queue[(uint8_t)((k + 2) % CORE_QUEUE_LEN)] = d[1];
    plan.tail = end;
    plan.epoch++;
    plan.mode = PLAN_RUNNING;
    plan.done = 0;
    return ST_OK;
}

uint8_t planner_move_to(const real_t q[CORE_JOINTS], real_t duration, uint8_t *bad_joint)
{
    real_t v0[CORE_JOINTS], a0[CORE_JOINTS];
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        if (!real_is_finite(q[j])) {
            if (bad_joint) *bad_joint = j;
            return ST_NOT_FINITE;
        }
        if (q[j] < joint_cfg[j].q_min || q[j] > joint_cfg[j].q_max) {
            if (bad_joint) *bad_joint = j;
            return ST_LIMIT;
        }
    }
    if (!real_is_finite(duration))
        return ST_NOT_FINITE;
    slot_t d;
    joint_state_t end;
    /* The whole-segment check of a move from a moving state is slow, so due
     * ticks run meanwhile (yield.h) and the old motion goes on. The new
     * segment then starts that many ticks in, where it still matches the
     * reference; if the motion changed course meanwhile (fault, stop, segment
     * end) the move is refused. From rest the move is closed form and quick,
     * made in one piece at the usual tick rates: no tick, and no telemetry
     * frame one makes due, comes between the request and its reply (a due
     * tick waits for it instead). */
    const uint32_t steps0 = plan.steps;
    const joint_state_t *r = plan_ref();   /* its floats stay as they are until plan_ref() again */
    uint8_t st = ST_OK, converted = 0;
    plan_mark_t mark;
    plan_work_begin(&mark);
    current_va(r, v0, a0);
    int at_rest = 1;
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        if (v0[j] != 0 || a0[j] != 0)
            at_rest = 0;
    if (at_rest) {
        /* Rest to rest the minimum-jerk profile is monotone between the two
         * (in-limit) ends and peaks at 1.875 D / T: the check is exact and
         * cheap. Shortest duration: the slowest joint at its maximum speed. */
        uint8_t slowest = 0;
        const real_t need = rest_to_rest_time(r->q, q, &slowest);
        real_t t = duration;
        if (duration <= 0)
            t = need > MIN_MOVE_TIME ? need * (1 + 1e-6f) : MIN_MOVE_TIME;
        if (need > t * (1 + 1e-6f)) {
            if (bad_joint) *bad_joint = slowest;
            st = ST_SPEED;
        } else if (!trajectory_duration_ok(t, plan.tick_us)) {
            st = ST_BAD_DURATION;
        } else {
            /* in one piece where the tick period leaves room for it; at fast
             * ticks due ones run between joints instead (else one is late) */
            const uint8_t one_piece = plan.tick_us >= REST_MOVE_ONE_PIECE_US;
            if (one_piece)
                yield_allow(-1);
            build_rest_to_rest(r->q, q, t);
            trajectory_convert(&d, &end, &plan.scratch, 1, !one_piece);
            if (one_piece)
                yield_allow(1);
            converted = 1;
        }
    } else if (duration > 0) {
        uint8_t first = 0;
        st = try_move(r->q, q, duration, v0, a0, &d, &end, &first, bad_joint);
        converted = 1;
    } else {
        /* Shortest duration from a moving state: the rest-to-rest time t0 =
         * 1.875 D / v_max bounds nothing here (the arm may be on its way
         * already, or accelerating, where a longer move is worse), so try a
         * ladder around t0, shortest first; failing all, stop first and go from
         * rest (below), or report the verdict at t0. The ladder starts above
         * t0 / 1.875: no shorter move can work, a joint that travels D under
         * v_max takes at least D / v_max. */
        uint8_t slowest = 0;
        core_yield();
        real_t t0 = rest_to_rest_time(r->q, q, &slowest);
        if (t0 < MIN_MOVE_TIME)
            t0 = MIN_MOVE_TIME;
        uint8_t at_t0 = ST_SPEED, joint_t0 = 0, seen_t0 = 0, first = slowest;
        st = ST_SPEED;
        real_t f = 0.75f;   /* 0.75 t0 ... 3.8 t0 in steps of 1.5; then stop_then_go */
        for (uint8_t i = 0; i < 5 && st != ST_OK; i++, f *= 1.5f) {
            const real_t t = t0 * f;
            if (t < MIN_MOVE_TIME)
                continue;
            /* the joint that failed last (the slowest at first) is the one to try */
            core_yield();
            if (trajectory_duration_ok(t, plan.tick_us) && surely_too_fast(r->q[first], q[first], t, v0[first],
                                                                           a0[first], first)) {
                st = ST_SPEED;
                if (bad_joint)
                    *bad_joint = first;
            } else {
                st = try_move(r->q, q, t, v0, a0, &d, &end, &first, bad_joint);
                converted = 1;
            }
            if (f >= 1.0f && !seen_t0) {
                seen_t0 = 1;
                at_t0 = st;
                joint_t0 = bad_joint ? *bad_joint : 0;
            }
        }
        if (st != ST_OK) {
            st = at_t0;
            if (bad_joint)
                *bad_joint = joint_t0;
        }
    }
    if (st == ST_OK && !converted)
        trajectory_convert(&d, &end, &plan.scratch, 1, 1);
    if (plan_work_end(&mark))
        return ST_BAD_STATE;
    if ((st == ST_SPEED || st == ST_LIMIT) && duration <= 0)
        return stop_then_go(q);
    if (st != ST_OK)
        return st;
    uint32_t late_us = (plan.steps - steps0) * plan.tick_us;
    /* from a rest the ticks meanwhile kept (a REPLACE's wait) the move starts
     * at its beginning: that many ticks in would step the velocity */
    if (late_us && at_rest && rests_where_move_starts(plan_ref()))
        late_us = 0;
    if (late_us) {
        if (late_us >= d.dur_us)
            return ST_BAD_STATE;
        /* the new segment there, as the tick will evaluate it, against the
         * reference the ticks run meanwhile left (both fixed.h) */
        const uint32_t tau = trajectory_tau(&d, late_us);
        for (uint8_t j = 0; j < CORE_JOINTS; j++) {
            int32_t qn, vn;
            trajectory_eval(&d, j, tau, &qn, &vn);
            if (!near_fx(qn, plan.fx_q[j], FX_TOL_Q) || !near_fx(vn, plan.fx_v[j], FX_TOL_V))
                return duration <= 0 ? stop_then_go(q) : ST_BAD_STATE;
        }
    }
    plan.done = 0;
    plan_run(&d, &end, PLAN_RUNNING);
    plan.seg_us = late_us;
    return ST_OK;
}
