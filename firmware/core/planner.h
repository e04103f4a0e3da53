/* Trajectory planner: a bounded queue of multi-joint quintic segments on one
 * shared time base, minimum-angle-jerk moves computed on the board, smooth
 * stop, hold and replacement mid-motion. Every segment is validated before
 * it is queued (segment_check.h), whoever made it. */
#ifndef PLANNER_H
#define PLANNER_H

#include <stdint.h>
#include "core_config.h"

/* One segment: all joints over the same duration. */
typedef struct {
    real_t duration;               /* s */
    real_t c[CORE_JOINTS][6];      /* rad, coefficients in normalised time (quintic.h) */
} segment_t;

enum planner_mode {
    PLAN_IDLE = 0,     /* at rest, reference fixed, queue may hold segments waiting for start */
    PLAN_RUNNING = 1,  /* executing the queue */
    PLAN_STOPPING = 2, /* executing the smooth-stop segment */
    PLAN_HOLDING = 3   /* reference frozen mid-queue; resume continues */
};

/* Longest segment accepted, s (float keeps tau precise over this). */
#define PLANNER_MAX_DURATION 600.0f
/* Start-state mismatch allowed between consecutive segments. */
#define PLANNER_CONT_TOL_Q 1e-4f   /* rad */
#define PLANNER_CONT_TOL_V 1e-3f   /* rad/s */
#define PLANNER_CONT_TOL_A 1e-2f   /* rad/s^2 */

/* Reset: at rest at q0 (rad), empty queue; tick_us is the control period
 * (segments shorter than one period are refused). */
void planner_init(const real_t q0[CORE_JOINTS], uint32_t tick_us);

/* Prepare what the board's smooth stops take from the configuration (limits,
 * speeds, stop_time), so that a stop is built in integers in a few thousand
 * cycles; call between ticks after the configuration changed (lets due ticks
 * run). A stop before that is built the slower way, in float. */
void planner_prepare(void);

/* Queue a host segment; it must start where the queue ends (position,
 * velocity, acceleration). Returns a status_code; *bad_joint names the joint. */
uint8_t planner_append(const segment_t *s, uint8_t *bad_joint);

/* Replace the plan from ahead_us after the last tick on (the plan clock:
 * one period a tick) with s, which must start at the reference state there
 * (the tolerances above) and passes the checks of planner_append; what was
 * queued after that instant is dropped. At rest the arm stays until then
 * and moves without planner_start. ahead_us below one period: TOO_LATE. */
uint8_t planner_replace(int32_t ahead_us, const segment_t *s, uint8_t *bad_joint);

/* Minimum angle jerk from the current reference state to q (rad) in duration s;
 * duration <= 0 picks the shortest duration the speed limits allow. Replaces
 * whatever is queued or running; starts at once. */
uint8_t planner_move_to(const real_t q[CORE_JOINTS], real_t duration, uint8_t *bad_joint);

/* Begin executing queued segments (from IDLE). */
uint8_t planner_start(void);
/* Decelerate smoothly to rest from the current reference, drop the queue. */
void planner_stop(void);
/* Freeze the reference where it is (velocity drops to zero); keep the queue. */
void planner_hold(void);
/* Continue after hold. */
uint8_t planner_resume(void);
/* Drop everything, rest at the current reference position (used by faults). */
void planner_abort(void);
/* Re-anchor an idle planner at measured positions (after a fault the arm may have moved). */
void planner_rebase(const real_t q[CORE_JOINTS]);

/* Advance by dt_us (one control period); write the reference position (rad)
 * and velocity (rad/s) in fixed.h units (the tick's integers). */
void planner_step(uint32_t dt_us, int32_t q[CORE_JOINTS], int32_t v[CORE_JOINTS]);

/* Current reference state. Any pointer may be NULL. */
void planner_state(real_t q[CORE_JOINTS], real_t v[CORE_JOINTS], real_t a[CORE_JOINTS]);

uint8_t planner_mode(void);
uint8_t planner_depth(void);          /* segments queued, the running one included */
uint8_t planner_capacity(void);
/* 1 once after a motion ended at rest (consumed by the caller). */
uint8_t planner_take_done(void);

#endif
