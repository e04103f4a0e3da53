/* The state the planner's files share (planner_queue.c, board_stop.c,
 * board_move.c): the queue of converted segments, the mode and clocks, and
 * the reference. Private to those files.
 *
 * The reference is kept twice: in the tick's integers (fx_q, fx_v, written by
 * planner_step) and in floats for the slow paths. plan_ref() gives the floats,
 * brought up to date from the integers when the tick moved them on;
 * plan_ref_set() and plan_ref_rest() write both. Nothing else touches the
 * float copy.
 *
 * The yield rule: work that lets due ticks run (yield.h) opens with
 * plan_work_begin() and closes with plan_work_end(), which says what changed
 * under it meanwhile. */
#ifndef PLAN_H
#define PLAN_H

#include <stdint.h>
#include "trajectory.h"

typedef struct {
    slot_t queue[CORE_QUEUE_LEN];
    uint8_t head, count;       /* running segment index, segments queued */
    uint8_t mode;              /* enum planner_mode */
    uint8_t held_mode;         /* the mode a hold interrupted: RESUME goes back to it */
    uint8_t done;              /* a motion ended at rest (planner_take_done) */
    uint8_t epoch;             /* bumped when the queue is dropped or replaced (a segment
                                  validated meanwhile no longer belongs to it) */
    uint32_t seg_us;           /* time into the running segment, us */
    uint32_t steps;            /* ticks stepped while moving (counts ticks run in a yield) */
    uint32_t tick_us;          /* control period, us */
    uint32_t clock_us;         /* plan clock: one period per planner_step, in any mode */
    /* End state of the segment queued last, the queue's tail: what a new host
     * segment must start from, without converting the tail back. */
    joint_state_t tail;
    segment_t scratch;         /* segment under construction (a move, a stop) */
    int32_t fx_q[CORE_JOINTS], fx_v[CORE_JOINTS];   /* the reference, fixed.h units */
    uint8_t floats_stale;      /* fx_q/fx_v moved on since the floats were made */
} plan_t;

extern plan_t plan;

/* The reference in floats (its acceleration as plan_ref_accel last made it). */
const joint_state_t *plan_ref(void);
/* Set the reference, floats and integers. */
void plan_ref_set(const joint_state_t *s);
/* At rest at q (rad). */
void plan_ref_rest(const real_t q[CORE_JOINTS]);
/* At rest where slot s ends, exactly on the integers the tick ended on. */
void plan_ref_rest_at_end(const slot_t *s);
/* The reference's acceleration from the running segment (the tick skips it). */
void plan_ref_accel(void);
/* Whether the arm is moving on the queue (running or stopping). */
uint8_t plan_moving(void);
/* The queue's slot n places after head. */
slot_t *plan_slot(uint8_t n);
/* Make d (converted, with its end state) the only segment and run it in
 * mode. end NULL: a stop, which leaves the tail as it was (nothing is
 * appended to a stop, nor replaced in one, so nothing reads it). */
void plan_run(const slot_t *d, const joint_state_t *end, uint8_t mode);
/* Make the slot at index k, a stop, the only segment and run it in mode
 * (the tail stays as it was, as for plan_run's stops). */
void plan_run_at(uint8_t k, uint8_t mode);
/* Drop everything, rest at the reference position. */
void plan_drop(void);

/* What plan_work_end reports as changed. */
enum {
    PLAN_DROPPED = 1,   /* the queue was dropped or replaced (a stop, a fault, another plan) */
    PLAN_MODE = 2,      /* the mode changed (held, or came to rest at the queue's end) */
    PLAN_MOVED_ON = 4   /* a segment finished */
};
typedef struct {
    uint8_t epoch, mode, head, count;
} plan_mark_t;
/* Open a stretch of work in which due ticks run (yield.h). */
void plan_work_begin(plan_mark_t *m);
/* Close it: what changed under it since plan_work_begin (PLAN_* bits, 0 for
 * nothing). */
uint8_t plan_work_end(const plan_mark_t *m);

/* Whether x is within tol of y. */
uint8_t plan_near(real_t x, real_t y, real_t tol);

#endif
