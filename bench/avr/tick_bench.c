/* AVR side of the control-tick benchmark: the real core, an ideal arm
 * (encoders read the reference), a multi-segment move. Each tick is framed
 * by writes to GPIOR0 (1 = start, 2 = end) that the simavr harness
 * (cycles.c) timestamps in CPU cycles; 0xFF ends the run. GPIOR1 flags a
 * refused request or a wait for the board that ran out (0xEE: GPIOR2 then
 * says which, see refused()) or an arm that faulted (0xEF: the figures would
 * be those of a held arm, not of the move). */
#include <avr/io.h>
#include "core.h"
#include "core_state.h"
#include "fixed.h"
#include "joint_config.h"
#include "planner.h"
#include "quintic.h"
#include "safety.h"
#include "settings.h"
#include "joint_fx.h"
#include "persist.h"

uint8_t persist_write(const uint8_t *blob, uint16_t len) { (void)blob; (void)len; return 0; }
uint16_t persist_read(uint8_t *blob, uint16_t max) { (void)blob; (void)max; return 0; }

#ifndef BENCH_SEGMENTS
#define BENCH_SEGMENTS 4
#endif
/* s: the longest the benchmark waits for the board (a move to reach a point
 * or to end), the same time at any tick rate */
#define WAIT_S 10

/* The first request the board refused, for the harness: GPIOR1 = 0xEE and
 * GPIOR2 = what << 5 | the status (status.h); what = REFUSED_WAIT is a wait
 * that ran out (the run after it would not be the benchmark's). */
enum { REFUSED_MOVE = 1, REFUSED_SEGMENT, REFUSED_START, REFUSED_REPLACE, REFUSED_STOP, REFUSED_WAIT };
static uint8_t refusal;

static void refused(uint8_t what, uint8_t st)
{
    if (refusal)
        return;
    refusal = (uint8_t)(what << 5 | st);
    GPIOR1 = 0xEE;
    GPIOR2 = refusal;
}

static uint16_t wait_ticks(void)
{
    return (uint16_t)(WAIT_S * settings.tick_hz);
}
/* -DBENCH_TELEMETRY=0 / 1: no telemetry, or a frame every tick (default: the
 * board's default rate); the difference of the two is a frame's cost.
 * -DBENCH_YIELDS: the marks frame the stretches between the core's yields
 * while a board move from rest, each segment and a REPLACE mid-motion are
 * checked and queued, not the ticks. -DBENCH_STOP: they frame one
 * planner_stop() halfway through a board move (a STOP, or the smooth stop of
 * a fault, built in the tick). -DBENCH_THIRD_END: they frame only the tick in
 * which the third segment ends; with BENCH_SEGMENTS=3 the stream runs dry
 * there and the board builds its smooth stop, with 4 the next segment
 * follows: the difference is what the stop adds to that tick. */
#ifdef BENCH_YIELDS
#include "yield.h"
#define TICK_MARK 0
static void stretch_ends(void)
{
    GPIOR0 = 2;
    GPIOR0 = 1;
}

static void marked_move(const real_t *from, real_t by)
{
    real_t goal[CORE_JOINTS];
    uint8_t bad;
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        goal[j] = from[j] + by;
    core_set_yield(stretch_ends);
    GPIOR0 = 1;
    const uint8_t st = planner_move_to(goal, 0, &bad);
    GPIOR0 = 2;
    if (st != 0)
        refused(REFUSED_MOVE, st);
    core_set_yield(0);
}

#elif defined(BENCH_STOP)
#define TICK_MARK 0
#else
#define TICK_MARK 1
#endif

static core_inputs_t in;
static core_outputs_t out;
static uint8_t sink[64];
static segment_t seg;

#ifdef BENCH_THIRD_END
static uint8_t segment_ends;   /* ticks in which a segment ended (the queue shrank or the mode changed) */
#endif

static void tick(uint32_t *now, uint8_t mark)
{
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        const joint_config_t *c = &joint_cfg[j];
        in.enc_raw[j] = (uint16_t)((core_q_ref(j) - c->enc_offset) / c->enc_scale + 0.5f);
    }
    in.cells_fresh = (1u << CORE_LOADCELLS) - 1u;   /* healthy load cells */
    *now += core_tick_period_us();
#ifdef BENCH_THIRD_END
    const uint8_t depth0 = planner_depth(), mode0 = planner_mode();
    if (mark) GPIOR0 = 1;
    core_tick(*now, &in, &out);
    if (mark && (planner_depth() < depth0 || planner_mode() != mode0) && ++segment_ends == 3) GPIOR0 = 2;
#else
    if (mark) GPIOR0 = 1;
    core_tick(*now, &in, &out);
    if (mark) GPIOR0 = 2;
#endif
    while (core_tx(sink, sizeof sink)) {}
    core_state.last_rx_us = *now;   /* the host is alive */
}

#if defined(BENCH_YIELDS) || defined(BENCH_STOP)
/* Ticks until joint 0's reference reaches q (a board move part of the way). */
static void wait_halfway(uint32_t *now, real_t q)
{
    for (uint16_t i = 0; i < wait_ticks() && core_q_ref(0) < q; i++)
        tick(now, 0);
    if (core_q_ref(0) < q)
        refused(REFUSED_WAIT, 0);
}

/* Ticks until the plan is idle: a benchmark that went on while the board
 * still moved would append its segments to a moving plan they do not join. */
static void wait_idle(uint32_t *now)
{
    for (uint16_t i = 0; i < wait_ticks() && planner_mode() != PLAN_IDLE; i++)
        tick(now, 0);
    if (planner_mode() != PLAN_IDLE)
        refused(REFUSED_WAIT, 0);
}
#endif

#ifdef BENCH_YIELDS
/* A REPLACE mid-motion: ticks until the plan is ahead_ticks into its last
 * segment (last, from plan time start_us, ending at rest), then the plan from
 * two ticks on replaced with a segment from the state there to rest a little
 * further on (the plan time after n ticks from planner_start is n periods). */
static segment_t replacement;

static void marked_replace(uint32_t *now, const segment_t *last, uint32_t start_us, uint16_t ahead_ticks)
{
    const uint32_t period = core_tick_period_us();
    uint32_t ticks = 0;
    for (; ticks < start_us / period + ahead_ticks; ticks++)
        tick(now, 0);
    const real_t tau = ((real_t)((ticks + 2) * period) - (real_t)start_us) / (last->duration * 1e6f);
    replacement.duration = 0.5f;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        real_t q, v, a;
        quintic_eval(last->c[j], last->duration, tau, &q, &v, &a);
        quintic_from_boundary(q, v, a, q + 0.3f * v * replacement.duration, 0, 0, replacement.duration,
                              replacement.c[j]);
    }
    uint8_t bad;
    core_set_yield(stretch_ends);
    GPIOR0 = 1;
    const uint8_t st = planner_replace((int32_t)(2 * period), &replacement, &bad);
    GPIOR0 = 2;
    if (st != 0)
        refused(REFUSED_REPLACE, st);
    core_set_yield(0);
}
#endif

int main(void)
{
    uint32_t now = 0;
    core_init(now, 1);
#ifdef BENCH_YIELDS
    /* at the fastest tick a PARAM_SET may choose (core_config.h): from
     * 250 Hz down a move from rest is made in one piece (board_move.c), as a
     * tick period allows */
    settings.tick_hz = CORE_TICK_HZ_MAX;
    core_config_changed();
#endif
#ifdef BENCH_TELEMETRY
    settings.telemetry_hz = BENCH_TELEMETRY ? settings.tick_hz : 0;
    core_config_changed();
#endif
    /* the planner rests where the encoders read from the first tick on (a
     * reference jumping from 0 there tripped the encoder-jump check) */
    real_t mid[CORE_JOINTS];
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        mid[j] = (joint_cfg[j].q_min + joint_cfg[j].q_max) / 2;
    planner_rebase(mid);
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        core_state.q_ref_fx[j] = fx_from_real(mid[j]);
    safety_hello();
    for (int i = 0; i < 20; i++)
        tick(&now, 0);
#ifdef BENCH_STOP
    real_t goal[CORE_JOINTS];
    uint8_t bad_move;
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        goal[j] = mid[j] + 0.01f;
    const uint8_t st_move = planner_move_to(goal, 0, &bad_move);
    if (st_move != 0)
        refused(REFUSED_MOVE, st_move);
    wait_halfway(&now, mid[0] + 0.005f);
    GPIOR0 = 1;
    planner_stop();
    GPIOR0 = 2;
    if (planner_mode() != PLAN_STOPPING)
        refused(REFUSED_STOP, 0);   /* no stop was built (the reference froze): not the figure */
    wait_idle(&now);
#endif
#ifdef BENCH_YIELDS
    /* first board moves: one from rest, and halfway through it one back,
     * which the board makes a stop and a move from rest */
    marked_move(mid, 0.01f);
    wait_halfway(&now, mid[0] + 0.005f);
    marked_move(mid, -0.01f);
    wait_idle(&now);
#endif
    /* four host segments through via points with nonzero velocity, then rest;
     * with -DBENCH_SEGMENTS=3 the stream runs dry while moving, and the tick
     * where the board builds its smooth stop is the worst */
    real_t q[CORE_JOINTS], v[CORE_JOINTS], a[CORE_JOINTS];
    planner_state(q, v, a);
    for (uint8_t k = 0; k < BENCH_SEGMENTS; k++) {
        seg.duration = 0.5f;
        for (uint8_t j = 0; j < CORE_JOINTS; j++) {
            real_t span = joint_cfg[j].v_max * 0.4f * 0.5f;
            real_t v1 = k < 3 ? joint_cfg[j].v_max * 0.5f : 0;
            quintic_from_boundary(q[j], v[j], 0, q[j] + span, v1, 0, seg.duration, seg.c[j]);
            q[j] += span;
            v[j] = v1;
        }
        uint8_t bad;
#ifdef BENCH_YIELDS
        core_set_yield(stretch_ends);
        GPIOR0 = 1;
#endif
        const uint8_t st = planner_append(&seg, &bad);
#ifdef BENCH_YIELDS
        GPIOR0 = 2;
        core_set_yield(0);
#endif
        if (st != 0)
            refused(REFUSED_SEGMENT, st);
    }
    const uint8_t st_start = planner_start();
    if (st_start != 0)
        refused(REFUSED_START, st_start);
#ifdef BENCH_YIELDS
    /* a fifth of the way into the last segment */
    marked_replace(&now, &seg, (uint32_t)((BENCH_SEGMENTS - 1) * seg.duration * 1e6f),
                   (uint16_t)(seg.duration * 0.2e6f / core_tick_period_us()));
#endif
    for (uint16_t i = 0; i < wait_ticks() && planner_mode() != PLAN_IDLE; i++)
        tick(&now, TICK_MARK);
    if (planner_mode() != PLAN_IDLE)
        refused(REFUSED_WAIT, 0);
    if (core_state.state == ARM_FAULT || core_state.faults) GPIOR1 = 0xEF;
    GPIOR0 = 0xFF;
    for (;;) {}
}
