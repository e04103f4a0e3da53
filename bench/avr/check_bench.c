/* The board's planning work in CPU cycles, one mark pair (GPIOR0 1/2, counted
 * by cycles.c) around each call: the whole-segment check of one joint's
 * quintic (segment_check_joint) on a set of moves, planner_append of a host
 * segment (check, continuity, conversion), and planner_move_to of a shortest
 * MOVE while the arm moves (the link run's set, move_cases.h, which
 * bench/checks.py writes from bench/link.py's move_rounds: no tick runs in
 * its yields here). BENCH_CHECK_WHAT selects: 1 the check alone, 2 appends,
 * 3 MOVEs onward, 4 MOVEs reversing. GPIOR1 0xEE: a refusal. 0xFF on GPIOR0
 * ends the run. */
#include <avr/io.h>
#include <stdint.h>
#include "core_config.h"
#include "joint_config.h"
#include "planner.h"
#include "quintic.h"
#include "segment_check.h"
#include "settings.h"

#ifndef BENCH_CHECK_WHAT
#define BENCH_CHECK_WHAT 1
#endif

static volatile real_t knob = 1.0f;   /* keeps the inputs out of the compiler's reach */

#if BENCH_CHECK_WHAT == 3 || BENCH_CHECK_WHAT == 4
#include "move_cases.h"
#define CORE_TICK_US (1000000UL / CORE_TICK_HZ)

/* A pose from fractions of each joint's range. */
static void pose(const float f[CORE_JOINTS], real_t q[CORE_JOINTS])
{
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        q[j] = joint_cfg[j].q_min + (joint_cfg[j].q_max - joint_cfg[j].q_min) * f[j];
}
#endif

int main(void)
{
    joint_config_reset();
    settings_reset();
    const joint_config_t *c = &joint_cfg[0];
    const real_t mid = (c->q_min + c->q_max) / 2, span = (c->q_max - c->q_min) / 2;
#if BENCH_CHECK_WHAT == 1
    real_t co[6];
    /* moves from moving states, speeds from slow to near the maximum, some to near a limit */
    for (uint8_t i = 0; i < 40; i++) {
        const real_t f = knob * (real_t)(i % 10) / 10, g = knob * (real_t)(i / 10) / 4;
        const real_t q0 = mid + span * (f - 0.5f), q1 = mid + span * (0.9f * g + 0.05f - 0.5f * f);
        const real_t v0 = c->v_max * (0.8f * f - 0.3f), a0 = c->v_max * (g - 0.4f);
        const real_t T = 0.4f + 2 * f * g;
        quintic_from_boundary(q0, v0, a0, q1, 0, 0, T, co);
        GPIOR0 = 1;
        const uint8_t st = segment_check_joint(co, T, c->q_min, c->q_max, c->v_max);
        GPIOR0 = 2;
        GPIOR2 = st;
    }
#elif BENCH_CHECK_WHAT == 3 || BENCH_CHECK_WHAT == 4
    static const uint8_t onward = BENCH_CHECK_WHAT == 3;
    real_t q[CORE_JOINTS];
    int32_t fq[CORE_JOINTS], fv[CORE_JOINTS];
    uint8_t bad;
    for (uint8_t i = 0; i < MOVE_CASES; i++) {
        if (move_onward[i] != onward)
            continue;
        pose(move_start[i], q);
        planner_init(q, CORE_TICK_US);
        pose(move_goal[i], q);
        if (planner_move_to(q, 0, &bad) != 0)
            GPIOR1 = 0xEE;
        for (uint8_t k = 0; k <= move_frames[i]; k++)   /* the MOVING frame, then `frames` more */
            planner_step(CORE_TICK_US, fq, fv);
        pose(move_then[i], q);
        GPIOR0 = 1;
        const uint8_t st = planner_move_to(q, 0, &bad);
        GPIOR0 = 2;
        if (st != 0)
            GPIOR1 = 0xEE;
    }
#else
    real_t q0[CORE_JOINTS];
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        q0[j] = (joint_cfg[j].q_min + joint_cfg[j].q_max) / 2;
    planner_init(q0, 5000);
    segment_t seg;
    real_t q[CORE_JOINTS], v[CORE_JOINTS];
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        q[j] = q0[j];
        v[j] = 0;
    }
    for (uint8_t k = 0; k < CORE_QUEUE_LEN; k++) {
        seg.duration = 0.25f * knob;
        for (uint8_t j = 0; j < CORE_JOINTS; j++) {
            const real_t step = joint_cfg[j].v_max * 0.1f * knob;
            const real_t v1 = k + 1 < CORE_QUEUE_LEN ? joint_cfg[j].v_max * 0.4f : 0;
            quintic_from_boundary(q[j], v[j], 0, q[j] + step, v1, 0, seg.duration, seg.c[j]);
            q[j] += step;
            v[j] = v1;
        }
        uint8_t bad;
        GPIOR0 = 1;
        const uint8_t st = planner_append(&seg, &bad);
        GPIOR0 = 2;
        if (st)
            GPIOR1 = 0xEE;
    }
#endif
    GPIOR0 = 0xFF;
    for (;;) {}
}
