/* The smooth stops the board builds itself (board_stop.c). Private to the
 * planner's files; the public calls are planner_stop and planner_abort
 * (planner.h). */
#ifndef BOARD_STOP_H
#define BOARD_STOP_H

#include <stdint.h>
#include "trajectory.h"

/* Build in plan.scratch the smooth stop from the state (q0, v0, a0), the
 * longest of stop_time, stop_time / 2, ... (down to one tick) that keeps
 * every joint inside its limits and under its maximum speed. Returns 0 when
 * none fits. Due ticks run between joints where the caller allows it. */
uint8_t board_stop_build(const real_t q0[], const real_t v0[], const real_t a0[]);

/* The smooth stop in integers from queued slot s at us into it (from its
 * end where us is its duration or more), built into d (not s) as a stop
 * slot, ending at rest. 0 when none fits or the preparation is stale
 * (planner_prepare); then board_stop_build is the way. For a plan that
 * stops ahead (a MOVE's stop-then-go); due ticks run between joints where
 * the caller allows it. */
uint8_t board_stop_at(const slot_t *s, uint32_t us, slot_t *d);

/* The queue ran dry while moving (a stream that fell behind): stop smoothly
 * from the end state of slot k, the segment that just ended (the queue's
 * tail): with the stop kept ready for it where there is one, else built in
 * integers here, else in float. */
void board_stop_when_dry(uint8_t k);

/* Keep ready the stop from the end of the queue's tail, in the free slot
 * after it, so that the tick where a stream runs dry only switches to it.
 * Call after the tail changed (an append, a replacement), between ticks. */
void board_stop_ready_tail(void);

#endif
