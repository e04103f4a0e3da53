/* Low-level joint controllers (seed 000, III-C), in the tick's integers
 * (fixed.h; the joint's constants from joint_fx.h). */
#ifndef CONTROL_H
#define CONTROL_H

#include <stdint.h>
#include "joint_config.h"
#include "joint_fx.h"

/* Servo joint: open-loop position. Reference angle -> pulse width (us),
 * through the joint's calibration, clamped to its pulse limits. */
uint16_t control_servo_pulse(const joint_config_t *c, const joint_fx_t *f, int32_t q_ref);

/* Linear-actuator joint: velocity command = v_ref + kp * (q_ref - q_meas),
 * error inside the deadband ignored, saturated at v_max; returned as signed
 * PWM duty in per mille of full speed (-1000..1000). *v_cmd (may be NULL)
 * gets the velocity command. Angles and speeds in fixed.h units. */
int16_t control_linear_duty(const joint_fx_t *f, int32_t q_ref, int32_t v_ref, int32_t q_meas,
                            int32_t *v_cmd);

#endif
