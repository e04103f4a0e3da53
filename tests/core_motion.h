/* The motion modules of the core, without the protocol side: the cdef and
 * include for tests that build only these. */
#include "core_config.h"
#include "status.h"
#include "joint_config.h"
#include "settings.h"
#include "quintic.h"
#include "segment_check.h"
#include "planner.h"
#include "filter.h"
#include "fixed.h"
#include "joint_fx.h"
#include "control.h"
#include "yield.h"
