/* The planner's shared state (plan.h). */
#include "plan.h"
#include "fixed.h"
#include "yield.h"

plan_t plan;
static joint_state_t ref;   /* the reference in floats (plan_ref) */

const joint_state_t *plan_ref(void)
{
    if (plan.floats_stale) {
        plan.floats_stale = 0;
        for (uint8_t j = 0; j < CORE_JOINTS; j++) {
            ref.q[j] = fx_to_real(plan.fx_q[j]);
            ref.v[j] = fx_to_real(plan.fx_v[j]);
        }
    }
    return &ref;
}

void plan_ref_set(const joint_state_t *s)
{
    if (s != &ref)
        ref = *s;
    plan.floats_stale = 0;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        plan.fx_q[j] = fx_from_real(ref.q[j]);
        plan.fx_v[j] = fx_from_real(ref.v[j]);
    }
}

void plan_ref_rest_at_end(const slot_t *s)
{
    plan.floats_stale = 0;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        plan.fx_q[j] = trajectory_end_q(s, j);
        plan.fx_v[j] = 0;
        ref.q[j] = fx_to_real(plan.fx_q[j]);
        ref.v[j] = ref.a[j] = 0;
    }
}

void plan_ref_rest(const real_t q[CORE_JOINTS])
{
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        ref.q[j] = q[j];
        ref.v[j] = 0;
        ref.a[j] = 0;
    }
    plan_ref_set(&ref);
}

uint8_t plan_moving(void)
{
    return plan.mode == PLAN_RUNNING || plan.mode == PLAN_STOPPING;
}

void plan_ref_accel(void)
{
    if (plan_moving() && plan.count > 0)
        trajectory_accel(&plan.queue[plan.head], plan.seg_us, ref.a);
}

slot_t *plan_slot(uint8_t n)
{
    return &plan.queue[(uint8_t)((plan.head + n) % CORE_QUEUE_LEN)];
}

void plan_run(const slot_t *d, const joint_state_t *end, uint8_t mode)
{
    plan.epoch++;
    plan.head = 0;
    plan.count = 1;
    if (d != plan.queue)
        plan.queue[0] = *d;
    if (end)
        plan.tail = *end;
    plan.seg_us = 0;
    plan.mode = mode;
}

void plan_run_at(uint8_t k, uint8_t mode)
{
    plan.epoch++;
    plan.head = k;
    plan.count = 1;
    plan.seg_us = 0;
    plan.mode = mode;
}

void plan_drop(void)
{
    plan.epoch++;
    plan.head = plan.count = 0;
    plan.seg_us = 0;
    plan.mode = PLAN_IDLE;
    plan_ref_rest(plan_ref()->q);
}

void plan_work_begin(plan_mark_t *m)
{
    m->epoch = plan.epoch;
    m->mode = plan.mode;
    m->head = plan.head;
    m->count = plan.count;
    yield_allow(1);
}

uint8_t plan_work_end(const plan_mark_t *m)
{
    yield_allow(-1);
    uint8_t changed = 0;
    if (plan.epoch != m->epoch)
        changed |= PLAN_DROPPED;
    if (plan.mode != m->mode)
        changed |= PLAN_MODE;
    if (plan.head != m->head || plan.count != m->count)
        changed |= PLAN_MOVED_ON;
    return changed;
}

uint8_t plan_near(real_t x, real_t y, real_t tol)
{
    const real_t d = x - y;
    return d <= tol && d >= -tol;
}
