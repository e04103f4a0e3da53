/* The smooth stops the board builds itself: a STOP, a fault's stop, the stop
 * when a stream runs dry (board_stop.h), and the abort that freezes the
 * reference where no stop fits. */
#include "board_stop.h"
#include "plan.h"
#include "joint_config.h"
#include "quintic.h"
#include "settings.h"
#include "yield.h"

/* The stop follows q(s) = q0 + V0 (s - s^3 + s^4/2) + A0 (s^2/2 - 2s^3/3 + s^4/4)
 * (normalised V0 = v0 T, A0 = a0 T^2): the quintic from (q0, v0, a0) to rest
 * at q0 + V0/2 + A0/12. Both terms are monotone in s, with speeds
 * V0 (1-s)^2 (1+2s) and A0 s (1-s)^2 <= 4/27 A0, so the whole-segment check
 * is exact and cheap (a stop must not stall the loop). Near a limit, shorter
 * stops travel less. */
uint8_t board_stop_build(const real_t q0[], const real_t v0[], const real_t a0[])
{
    real_t t = settings.stop_time > 0.01f ? settings.stop_time : 0.01f;
    for (int i = 0; i < 6; i++, t *= 0.5f) {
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
            if (lo < c->q_min || hi > c->q_max || vpk > c->v_max * 1.00001f) {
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

void board_stop_when_dry(void)
{
    plan_ref_set(&plan.tail);
    plan.mode = PLAN_RUNNING;   /* planner_stop builds a stop only from a moving mode */
    planner_stop();
}
