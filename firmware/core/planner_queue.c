/* The segment queue on one time base for all joints, and the tick's step
 * along it.
 *
 * Rules: a host segment must start where the queue ends (position, velocity,
 * acceleration) so execution is continuous; a board move (board_move.c)
 * replaces the queue and starts from the current reference state; when the
 * queue runs dry away from rest (a stream that fell behind) the planner stops
 * smoothly by itself (board_stop.c); hold freezes the clock, so position
 * stays continuous and resume continues. */
#include "plan.h"
#include "board_stop.h"
#include "status.h"
#include "yield.h"

#define REPLACE_MAX_AHEAD_US 10000000L   /* us: the farthest instant a replacement may name */

void planner_init(const real_t q0[CORE_JOINTS], uint32_t period_us)
{
    plan.tick_us = period_us ? period_us : 1;
    plan.head = plan.count = 0;
    plan.seg_us = 0;
    plan.mode = PLAN_IDLE;
    plan.done = 0;
    plan_ref_rest(q0);
    planner_prepare();
}

void planner_rebase(const real_t q[CORE_JOINTS])
{
    if (plan.mode != PLAN_IDLE)
        return;
    plan.epoch++;
    plan.head = plan.count = 0;
    plan_ref_rest(q);
}

/* The state the queue ends in: where a new host segment must start. */
static void tail_state(joint_state_t *t)
{
    if (plan.count > 0) {
        *t = plan.tail;
        return;
    }
    const joint_state_t *r = plan_ref();
    const uint8_t held = plan.mode == PLAN_HOLDING;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        t->q[j] = r->q[j];
        t->v[j] = held ? 0 : r->v[j];
        t->a[j] = held ? 0 : r->a[j];
    }
}

/* Whether s starts at state t: q(0) = c0, q'(0) = c1 / T, q''(0) = 2 c2 / T^2
 * within the continuity tolerances; *bad_joint names the first joint that does not. */
static uint8_t joins(const segment_t *s, const joint_state_t *t, uint8_t *bad_joint)
{
    const real_t rate = 1 / s->duration;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        const real_t *c = s->c[j];
        if (!plan_near(c[0], t->q[j], PLANNER_CONT_TOL_Q) || !plan_near(c[1] * rate, t->v[j], PLANNER_CONT_TOL_V) ||
            !plan_near(2 * c[2] * rate * rate, t->a[j], PLANNER_CONT_TOL_A)) {
            if (bad_joint)
                *bad_joint = j;
            return ST_DISCONTINUOUS;
        }
    }
    return ST_OK;
}

/* The stop for when the stream runs dry at the new tail, built now, after
 * a yield (due ticks first), so that the tick then only switches to it. */
static void keep_stop_ready(void)
{
    yield_allow(1);
    core_yield();
    yield_allow(-1);
    board_stop_ready_tail();
}

uint8_t planner_append(const segment_t *s, uint8_t *bad_joint)
{
    if (plan.mode == PLAN_STOPPING)
        return ST_BAD_STATE;
    if (plan.count >= CORE_QUEUE_LEN)
        return ST_QUEUE_FULL;
    /* Validation, the continuity check and the conversion are slow: due ticks
     * run meanwhile (yield.h), so no stretch between them delays a 1 kHz tick
     * by a period. They work on the segment and private copies only; the
     * queue is touched at the end: a fault or a stop meanwhile dropped or
     * replaced the queue (which is also the only way into STOPPING), a
     * segment finishing only moved head on ((head + count) % LEN, the new
     * slot, and the tail's end state stay). */
    slot_t d;
    joint_state_t end;
    plan_mark_t mark;
    plan_work_begin(&mark);
    uint8_t st = trajectory_check(s, plan.tick_us, &d, &end, 0, bad_joint);
    if (st == ST_OK) {
        joint_state_t t;
        tail_state(&t);   /* as it is now: ticks may have run */
        st = joins(s, &t, bad_joint);
    }
    if (plan_work_end(&mark) & PLAN_DROPPED)
        return ST_BAD_STATE;
    if (st != ST_OK)
        return st;
    if (plan.count >= CORE_QUEUE_LEN)
        return ST_QUEUE_FULL;
    *plan_slot(plan.count) = d;
    plan.tail = end;
    plan.count++;
    keep_stop_ready();
    return ST_OK;
}

uint8_t planner_start(void)
{
    if (plan.mode != PLAN_IDLE || plan.count == 0)
        return ST_BAD_STATE;
    plan.seg_us = 0;
    plan.mode = PLAN_RUNNING;
    return ST_OK;
}

/* Where the running plan is ahead_us after the last tick: the queued
 * segment *k places after head, *us into it. 0 when that is past the
 * queue's end (*us then counts from the end). */
static uint8_t locate(uint32_t ahead_us, uint8_t *k, uint32_t *us)
{
    uint32_t t = plan.seg_us + ahead_us;
    for (uint8_t n = 0; n < plan.count; n++) {
        const uint32_t d = plan_slot(n)->dur_us;
        if (t <= d) {
            *k = n;
            *us = t;
            return 1;
        }
        t -= d;
    }
    *k = plan.count;
    *us = t;
    return 0;
}

/* A slot that rests at q for us microseconds (the wait before a replacement
 * that starts later than the plan ends). Built in plan.scratch: not while
 * yielding. */
static void dwell(slot_t *d, const real_t q[], uint32_t us)
{
    joint_state_t end;
    plan.scratch.duration = (real_t)us * 1e-6f;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        plan.scratch.c[j][0] = q[j];
        for (uint8_t k = 1; k < 6; k++)
            plan.scratch.c[j][k] = 0;
    }
    trajectory_convert(d, &end, &plan.scratch, 1, 0);
    d->dur_us = us;            /* exact, whatever the float rounding */
    trajectory_time_base(d, us);
}

uint8_t planner_replace(int32_t ahead_us, const segment_t *s, uint8_t *bad_joint)
{
    uint8_t st = trajectory_check_numbers(s, plan.tick_us, bad_joint);
    if (st != ST_OK)
        return st;
    if (ahead_us < (int32_t)plan.tick_us)
        return ST_TOO_LATE;
    if (ahead_us > REPLACE_MAX_AHEAD_US)
        return ST_BAD_DURATION;
    if (plan.mode != PLAN_RUNNING && plan.mode != PLAN_IDLE)
        return ST_BAD_STATE;
    /* The state at the instant, the continuity test and the check run with
     * due ticks in between (yield.h), on private copies; the queue is
     * changed at the end, after the instant is found again from the state
     * then: the plan went on meanwhile, or changed course. */
    const uint32_t at = plan.clock_us + (uint32_t)ahead_us;   /* the instant on the plan clock */
    const uint8_t mode0 = plan.mode;
    joint_state_t from, end;
    slot_t d;
    uint8_t k = 0;
    uint32_t us = 0;
    const uint8_t inside = mode0 == PLAN_RUNNING && locate((uint32_t)ahead_us, &k, &us);
    plan_mark_t mark;
    plan_work_begin(&mark);
    if (inside) {
        trajectory_state(plan_slot(k), us, from.q, from.v, from.a);
    } else if (mode0 == PLAN_RUNNING && !(plan.count > 0 && plan_slot((uint8_t)(plan.count - 1))->rest_end)) {
        st = ST_BAD_STATE;   /* after a queue that ends moving the board will be stopping */
    } else {
        const real_t *q = mode0 == PLAN_RUNNING ? plan.tail.q : plan_ref()->q;
        for (uint8_t j = 0; j < CORE_JOINTS; j++) {
            from.q[j] = q[j];
            from.v[j] = from.a[j] = 0;
        }
    }
    /* yields between the stages too: the state's last joint, the continuity
     * test and the check's time conversion would together overrun a 1 kHz tick */
    core_yield();
    if (st == ST_OK)
        st = joins(s, &from, bad_joint);
    core_yield();
    if (st == ST_OK)
        st = trajectory_check(s, plan.tick_us, &d, &end, 0, bad_joint);
    const uint8_t changed = plan_work_end(&mark);
    /* the plan may have come to rest at its end meanwhile (running to idle) */
    if ((changed & PLAN_DROPPED) || ((changed & PLAN_MODE) && !(mode0 == PLAN_RUNNING && plan.mode == PLAN_IDLE)))
        return ST_BAD_STATE;
    if (st != ST_OK)
        return st;
    const int32_t left = (int32_t)(at - plan.clock_us);   /* from the last tick to the instant */
    if (left < 0)
        return ST_TOO_LATE;
    if (plan.mode == PLAN_RUNNING) {
        if (locate((uint32_t)left, &k, &us)) {
            if (k + 2 > CORE_QUEUE_LEN)
                return ST_QUEUE_FULL;
            plan_slot(k)->dur_us = us;          /* ends at the instant; tau keeps its time base */
            *plan_slot((uint8_t)(k + 1)) = d;
            plan.count = (uint8_t)(k + 2);
        } else {
            /* past the end of a plan that ends at rest: wait there */
            if (plan.count + 2 > CORE_QUEUE_LEN)
                return ST_QUEUE_FULL;
            dwell(plan_slot(plan.count), plan.tail.q, us);
            *plan_slot((uint8_t)(plan.count + 1)) = d;
            plan.count = (uint8_t)(plan.count + 2);
        }
    } else {
        plan.head = plan.count = 0;
        if (left > 0)
            dwell(&plan.queue[plan.count++], plan_ref()->q, (uint32_t)left);
        plan.queue[plan.count++] = d;
        plan.seg_us = 0;
        plan.mode = PLAN_RUNNING;
    }
    plan.tail = end;
    plan.epoch++;
    plan.done = 0;
    keep_stop_ready();
    return ST_OK;
}

void planner_hold(void)
{
    if (plan_moving()) {
        plan.held_mode = plan.mode;   /* running, or a stop under way */
        plan.mode = PLAN_HOLDING;
        plan_ref_rest(plan_ref()->q);   /* velocity and acceleration drop to zero */
    }
}

uint8_t planner_resume(void)
{
    if (plan.mode != PLAN_HOLDING)
        return ST_BAD_STATE;
    plan.mode = plan.count ? plan.held_mode : PLAN_IDLE;
    return ST_OK;
}

/* The running segment ended: move on, or come to rest, or stop smoothly. */
static void segment_finished(void)
{
    const uint8_t k = plan.head;
    const slot_t *s = &plan.queue[k];
    plan.seg_us -= s->dur_us;
    plan.head = (uint8_t)((plan.head + 1) % CORE_QUEUE_LEN);
    plan.count--;
    if (plan.count > 0)
        return;   /* the next one starts where this ended (appended continuous) */
    plan.seg_us = 0;
    if (s->rest_end || plan.mode == PLAN_STOPPING) {
        plan_ref_rest_at_end(s);   /* no float rounding in the tick */
        plan.mode = PLAN_IDLE;
        plan.done = 1;
        return;
    }
    board_stop_when_dry(k);
}

void planner_step(uint32_t dt_us, int32_t q[CORE_JOINTS], int32_t v[CORE_JOINTS])
{
    plan.tick_us = dt_us ? dt_us : 1;
    plan.clock_us += plan.tick_us;
    if (plan_moving()) {
        plan.steps++;
        plan.seg_us += plan.tick_us;
        while (plan.count > 0 && plan.seg_us >= plan.queue[plan.head].dur_us)
            segment_finished();
        if (plan.count > 0 && plan_moving()) {
            const slot_t *s = &plan.queue[plan.head];
            const uint32_t t = trajectory_tau(s, plan.seg_us);
            for (uint8_t j = 0; j < CORE_JOINTS; j++)
                trajectory_eval(s, j, t, &plan.fx_q[j], &plan.fx_v[j]);
            plan.floats_stale = 1;
        }
    }
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        q[j] = plan.fx_q[j];
        v[j] = plan.mode == PLAN_HOLDING ? 0 : plan.fx_v[j];
    }
}

void planner_state(real_t q[CORE_JOINTS], real_t v[CORE_JOINTS], real_t a[CORE_JOINTS])
{
    const joint_state_t *r = plan_ref();
    if (a)
        plan_ref_accel();
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        if (q) q[j] = r->q[j];
        if (v) v[j] = r->v[j];
        if (a) a[j] = r->a[j];
    }
}

uint8_t planner_mode(void) { return plan.mode; }
uint8_t planner_depth(void) { return plan.count; }
uint8_t planner_capacity(void) { return CORE_QUEUE_LEN; }

uint8_t planner_take_done(void)
{
    const uint8_t d = plan.done;
    plan.done = 0;
    return d;
}
