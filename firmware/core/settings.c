#include "settings.h"
#include "rom.h"

settings_t settings;

/* The defaults, in flash (rom.h). */
static const CORE_ROM settings_t defaults = {
    .tick_hz = CORE_TICK_HZ,
    .telemetry_hz = 100,
    .host_timeout_ms = 500,
    .stop_time = 0.5f,
    .force_limit = 50.0f,
    .cell_scale = 0.001f,
    .goal_time = 2.0f,
    .jump_speed = 3.0f,
    .frozen_ms = 300,
    .cells_required = (1u << CORE_LOADCELLS) - 1u,
    .cell_timeout_ms = 40,       /* 3 conversions of an HX711 at 80 Hz */
    .cell_tare = {0},
#if CORE_JOINTS == 5
    /* seed 001's arm; segment lengths of a 1.70 m adult (docs/human5.md) */
    .arm_model = KIN_MODEL_HUMAN5,
    .upper_arm = 0.32f,
    .forearm = 0.25f,
#else
    /* seed 000's exoskeleton, Table I: a2, a3 */
    .arm_model = KIN_MODEL_EXO3,
    .upper_arm = 0.27f,
    .forearm = 0.18f,
#endif
};

void settings_reset(void)
{
    settings = defaults;
}
