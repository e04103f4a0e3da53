/* Built-in joint defaults. Seed 000 (3-DOF exoskeleton), Table II:
 *   q1 shoulder rotation   (-70, 60) deg,  5.0 deg/s, hobby servo
 *   q2 shoulder elevation  ( 10, 70) deg,  1.3 deg/s, linear actuator + cable
 *   q3 elbow flexion       (  0,110) deg,  3.6 deg/s, linear actuator
 * Builds with more than 3 joints get the seed-001 five-DOF arm instead, in
 * that model's angles (HumanArm5): limits inside the normal human range of
 * motion, speeds for passive rehabilitation; docs/human5.md gives the
 * sources and the reasons, and is the one place they are explained. */
#include "joint_config.h"
#include "rom.h"

#define DEG ((real_t)0.017453292519943295)

/* Encoder: 10-bit ADC over an ENC_SPAN_DEG potentiometer-style rotary encoder,
 * raw 512 at the row's mid_deg (0 but where a range is off-centre). Servo:
 * 1500 us at mid_deg, 1000 us per 180 degrees. */
#if CORE_JOINTS <= 3
#define ENC_SPAN_DEG 300.0f
#else
/* the 5-DOF arm: encoders geared to 200 degrees, so a count (0.2 deg) moves
 * the wrist of a 0.57 m arm by under 2 mm */
#define ENC_SPAN_DEG 200.0f
#endif
#define ENC_SCALE (ENC_SPAN_DEG * DEG / 1023.0f)
#define COUNTS_PER_DEG (1023.0f / ENC_SPAN_DEG)
#define RAW_MID_DEG (512.0f * ENC_SPAN_DEG / 1023.0f)   /* from raw 0 to raw 512, deg */
/* Linear-actuator position gain, 1/s. The actuator's duty deadband leaves a
 * standing error of deadband/1000 * v_max / kp: the 5-DOF arm's faster joints
 * need the higher gain to stop within about a tenth of a degree. */
#if CORE_JOINTS <= 3
#define LINEAR_KP 2.0f
#define LINEAR_DEADBAND_DEG 0.2f
#else
#define LINEAR_KP 12.0f
/* half an encoder count: the controller stops on the count of the target */
#define LINEAR_DEADBAND_DEG 0.1f
#endif
#define SERVO_US_PER_RAD (1000.0f / (180.0f * DEG))

typedef struct {
    uint8_t actuator;    /* enum actuator_kind */
    float   lo_deg;      /* lower limit, deg */
    float   hi_deg;      /* upper limit, deg */
    float   vmax_deg;    /* maximum speed, deg/s */
    float   mid_deg;     /* angle at the middle of the encoder (raw 512) and servo (1500 us), deg */
} joint_row_t;

#if CORE_JOINTS <= 3
static const CORE_ROM joint_row_t rows[CORE_JOINTS] = {
    {ACTUATOR_SERVO, -70.0f, 60.0f, 5.0f, 0.0f},
    {ACTUATOR_LINEAR, 10.0f, 70.0f, 1.3f, 0.0f},
    {ACTUATOR_LINEAR, 0.0f, 110.0f, 3.6f, 0.0f},
};
#else
static const CORE_ROM joint_row_t rows[CORE_JOINTS] = {
    {ACTUATOR_SERVO, -110.0f, 40.0f, 20.0f, -35.0f},   /* A1: upper arm azimuth, about the vertical */
    {ACTUATOR_LINEAR, -85.0f, 80.0f, 25.0f, -2.5f},     /* A2: upper arm elevation */
    {ACTUATOR_LINEAR, -180.0f, -40.0f, 25.0f, -110.0f},  /* A3: rotation about the upper arm */
    {ACTUATOR_LINEAR, 10.0f, 140.0f, 30.0f, 75.0f},     /* A4: elbow flexion (bent: swivel defined) */
#if CORE_JOINTS > 4
    {ACTUATOR_SERVO, -80.0f, 80.0f, 20.0f, 0.0f},      /* A5: forearm pronation-supination */
#endif
};
#endif

joint_config_t joint_cfg[CORE_JOINTS];

/* The fields every joint shares; each joint's row fills in the rest. */
static const CORE_ROM joint_config_t common = {
    .enc_scale = ENC_SCALE,
    .servo_us_per_rad = SERVO_US_PER_RAD,
    .servo_min_us = 1000,
    .servo_max_us = 2000,
    .kp = LINEAR_KP,
    .deadband = LINEAR_DEADBAND_DEG * DEG,
    .path_tol = 3.0f * DEG,
    .goal_tol = 1.0f * DEG,
};

void joint_config_default(uint8_t j, joint_config_t *out)
{
    const CORE_ROM joint_row_t *r = &rows[j < CORE_JOINTS ? j : 0];
    *out = common;
    out->actuator = r->actuator;
    out->q_min = r->lo_deg * DEG;
    out->q_max = r->hi_deg * DEG;
    out->v_max = r->vmax_deg * DEG;
    const real_t mid = r->mid_deg;
    out->enc_offset = (mid - RAW_MID_DEG) * DEG;   /* the angle at raw 0 */
    /* plausible readings: the joint range plus 10 degrees either side */
    out->enc_raw_min = (uint16_t)((r->lo_deg - mid + (RAW_MID_DEG - 10.0f)) * COUNTS_PER_DEG);
    out->enc_raw_max = (uint16_t)((r->hi_deg - mid + (RAW_MID_DEG + 10.0f)) * COUNTS_PER_DEG);
    out->servo_center_us = 1500.0f - (1000.0f / 180.0f) * mid;
}

void joint_config_reset(void)
{
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        joint_config_default(j, &joint_cfg[j]);
}
