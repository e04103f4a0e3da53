/* The trajectory in fixed point: a queued segment as the tick evaluates it
 * (slot_t), made once when the segment is queued, and its evaluation, in
 * integers for the tick and in floats for the slow paths (the board's own
 * planning). Pure functions of their arguments: the planner's state is
 * plan.h's. Private to the planner's files. */
#ifndef TRAJECTORY_H
#define TRAJECTORY_H

#include <stdint.h>
#include "planner.h"

/* Position, velocity and acceleration of every joint (rad, rad/s, rad/s^2). */
typedef struct {
    real_t q[CORE_JOINTS], v[CORE_JOINTS], a[CORE_JOINTS];
} joint_state_t;

/* A queued segment as the tick evaluates it: per joint the coefficients as
 * mantissas m = c * 2^(28 - e) with 2^e > sum |c|, so no Horner sum (nor its
 * derivative's, 5x) overflows; position = p * 2^(e - 4) (fixed.h), velocity
 * = p' * vk / 2^32 * 2^(vz + e). The position's Horner steps multiply 32x32
 * bits, the velocity's take 16 bits of tau. Position error: a few units of
 * 2^(e - 28), below a float evaluation's 2^(e - 24); velocity: tau to 2^-17,
 * i.e. |dv/dtau| * 8e-6 more. The slow paths get the floats back
 * (trajectory_coeffs), within 2^(e - 29) of the queued ones. */
typedef struct {
    int32_t m[CORE_JOINTS][6];
    real_t duration, inv_us;   /* s; 1 / duration in us (the slow paths' tau) */
    uint32_t dur_us;           /* duration in us, rounded */
    uint32_t vk;               /* 2^28 / duration in s = vk * 2^vz, vk in [2^31, 2^32) */
    uint32_t tk;               /* (2^63 - 1) / (dur_us << tb): the tick's tau in integers */
    uint8_t tb;                /* dur_us << tb has its top bit set */
    int8_t e[CORE_JOINTS], vz;
    uint8_t rest_end;          /* ends at rest (speed and acceleration) */
} slot_t;

/* Whether t seconds is a duration the queue takes: at least one control
 * period (tick_us) and at most PLANNER_MAX_DURATION. */
uint8_t trajectory_duration_ok(real_t t, uint32_t tick_us);

/* The slot's integer time base (tk, tb) for a segment of us microseconds. */
void trajectory_time_base(slot_t *d, uint32_t us);
/* The slot's whole time base for a segment of duration seconds; marks it as
 * ending at rest until a joint says otherwise. */
void trajectory_convert_time(slot_t *d, real_t duration);
/* Joint j of s into d (whose time is converted) and its end state into end.
 * at_rest: s ends at rest by construction (the board's own segments), which
 * skips the float rule a host segment's end is judged by. */
void trajectory_convert_joint(slot_t *d, joint_state_t *end, const segment_t *s, uint8_t j, uint8_t at_rest);
/* All of s into d and its end state into end. yields: let due ticks run
 * between joints (d and end must then be private to the caller). */
void trajectory_convert(slot_t *d, joint_state_t *end, const segment_t *s, uint8_t at_rest, uint8_t yields);

/* Finite numbers and a duration the queue takes; *bad_joint (may be NULL)
 * names the joint of a coefficient that is not. */
uint8_t trajectory_check_numbers(const segment_t *s, uint32_t tick_us, uint8_t *bad_joint);
/* The whole-segment check of joint j of a converted slot (segment_check.h). */
uint8_t trajectory_check_joint(const slot_t *d, uint8_t j);
/* Numbers, conversion (into d and end) and the whole-segment check of s,
 * with due ticks run between joints. */
uint8_t trajectory_check(const segment_t *s, uint32_t tick_us, slot_t *d, joint_state_t *end, uint8_t at_rest,
                         uint8_t *bad_joint);

/* The floats of joint j in a slot. */
void trajectory_coeffs(const slot_t *s, uint8_t j, real_t c[6]);
/* The state at us into slot s, in floats; due ticks run between joints where
 * the caller allows it (s and us must be the caller's). Any output may be
 * NULL. */
void trajectory_state(const slot_t *s, uint32_t us, real_t q[], real_t v[], real_t a[]);

/* The acceleration (rad/s^2) of every joint at us into slot s, from the
 * integers (us from its duration on: the end). */
void trajectory_accel(const slot_t *s, uint32_t us, real_t a[]);
/* (d^2q/dtau^2) / 8 of joint j of slot s at t (tau * 2^16), in its mantissa
 * units (2^(e - 28) rad): Horner on k (k - 1) m[k] / 8. */
int32_t trajectory_second_derivative(const slot_t *s, uint8_t j, uint16_t t);

/* tau * 2^32 at us into slot s (us below its duration). */
uint32_t trajectory_tau(const slot_t *s, uint32_t us);
/* Position and velocity of joint j at t (tau * 2^32), fixed.h units. */
void trajectory_eval(const slot_t *s, uint8_t j, uint32_t t, int32_t *q, int32_t *v);
/* Joint j's position at the slot's end, q(1), in rad (the float the slow
 * paths take as a converted segment's end). */
real_t trajectory_end_position(const slot_t *s, uint8_t j);
/* Joint j's position at the slot's end, q(1), fixed.h units. */
int32_t trajectory_end_q(const slot_t *s, uint8_t j);

#endif
