#include <string.h>
#include "control.h"

/* 1000 / v_max: per mille of full duty per rad/s. Kept per joint and
 * recomputed only when v_max changes (an AVR float division is ~500 cycles,
 * a multiplication ~150); keyed on the bits, so no float comparison either. */
static real_t duty_per_speed(real_t v_max)
{
    static real_t key[CORE_JOINTS], value[CORE_JOINTS];
    static uint8_t next;
    for (uint8_t i = 0; i < CORE_JOINTS; i++)
        if (memcmp(&key[i], &v_max, sizeof v_max) == 0)
            return value[i];
    const uint8_t i = next;
    next = (uint8_t)((next + 1) % CORE_JOINTS);
    key[i] = v_max;
    value[i] = v_max > 0 ? 1000 / v_max : 0;
    return value[i];
}

uint16_t control_servo_pulse(const joint_config_t *j, real_t q_ref)
{
    real_t us = j->servo_center_us + j->servo_us_per_rad * q_ref;
    if (!(us >= j->servo_min_us))   /* also catches NaN */
        us = j->servo_min_us;
    if (us > j->servo_max_us)
        us = j->servo_max_us;
    return (uint16_t)(us + 0.5f);
}

int16_t control_linear_duty(const joint_config_t *j, real_t q_ref, real_t v_ref,
                            real_t q_meas, real_t *v_cmd)
{
    real_t err = q_ref - q_meas;
    if (err < j->deadband && err > -j->deadband)
        err = 0;
    real_t v = v_ref + j->kp * err;
    if (!(v == v))                  /* NaN: command nothing */
        v = 0;
    if (v > j->v_max)
        v = j->v_max;
    if (v < -j->v_max)
        v = -j->v_max;
    if (v_cmd)
        *v_cmd = v;
    /* duty is the fraction of full speed: the actuator runs at v_max at full duty */
    real_t duty = v * duty_per_speed(j->v_max);
    return (int16_t)(duty >= 0 ? duty + 0.5f : duty - 0.5f);
}
