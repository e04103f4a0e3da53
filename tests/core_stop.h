/* The motion modules and the planner's private state (plan.h), for tests
 * that read the stop the board built (tests/test_core_stop.py). */
#include "core_motion.h"
#include "plan.h"
#include "board_stop.h"
