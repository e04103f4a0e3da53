/* Arm state machine and run-time hazard checks.
 *
 * Reactions by fault class:
 *   e-stop                                  all actuators off in the same tick
 *   encoder rail/range/frozen/jump, limit,
 *   over-speed (joint j)                    joint j off, the others hold where measured
 *   tracking, goal, force, stale load cell,
 *   tick overruns                           hold at the measured position
 *   host silent                             smooth stop, then hold
 * Faults latch; safety_clear leaves FAULT only when no cause persists. */
#include "safety.h"
#include "core_state.h"
#include "events.h"
#include "fixed.h"
#include "joint_config.h"
#include "joint_fx.h"
#include "planner.h"
#include "report.h"
#include "settings.h"
#include "status.h"

#define RAIL_LO 2              /* counts: at or below, the wire is open or shorted */
#define RAIL_HI 1021
#define LIMIT_MARGIN_FX ((int32_t)(SAFETY_LIMIT_MARGIN * FX_ONE + 0.5f))
#define SPEED_WINDOW_US 250000u/* window of the measured-speed estimate */
#define SPEED_FACTOR 1.5f      /* measured speed above this times v_max is over-speed */
#define OVERRUN_BURST 4        /* periods missed at once (a 20 ms stall at 200 Hz): FAULT_OVERRUN */
#define OVERRUN_WINDOW 200     /* ticks over which late ticks are counted */
#define OVERRUN_PER_WINDOW 20  /* more late ticks than this in a window: FAULT_OVERRUN */

#define OFF_JOINT_FAULTS (FAULT_ENC_RAIL | FAULT_ENC_RANGE | FAULT_ENC_FROZEN | FAULT_ENC_JUMP | \
                          FAULT_LIMIT | FAULT_OVERSPEED)

static uint8_t hello_pending;       /* hello received, enable once sensors are plausible */
static uint8_t off_mask;            /* joints switched off by a fault */
static uint8_t estop_latched;
/* Per-joint state of the checks, one struct a joint: the tick walks it with
 * one pointer (indexing five arrays costs more on the AVR). */
typedef struct {
    uint16_t raw;          /* last encoder reading, counts (jump check, causes on clear) */
    uint16_t anchor;       /* reading when the frozen watch last restarted, counts */
    uint32_t since;        /* frozen_clock then, us */
    int32_t travel;        /* sum of |v_ref| since then: travel / dt (fixed.h) */
    int32_t speed_q;       /* q_meas at the start of the speed window (fixed.h) */
} watch_t;
static watch_t watch[CORE_JOINTS];
static uint32_t frozen_clock;        /* tick_us summed over the encoder checks, us: frozen_clock -
                                      * since is the time a reading stood (no sum per joint) */
static uint8_t have_prev;
static uint8_t touched;              /* the planner was changed this tick */
static uint32_t speed_us;            /* time into the speed window */
static uint8_t goal_pending;
static uint32_t goal_us;
static uint8_t filled;               /* ticks seen, saturating at the filter window */
static uint16_t overruns_seen;       /* core_state.overruns at the last tick */
static uint16_t overruns_window;     /* ... at the start of the window */
static uint8_t window_ticks;
static uint32_t boot_us;             /* control time spent disabled, us (saturates) */
static uint32_t rx_seen;             /* core_state.last_rx_us at the last tick */
static uint32_t quiet_us;            /* control time since last_rx_us last changed, us (saturates) */

static void set_state(uint8_t s)
{
    if (core_state.state != s) {
        core_state.state = s;
        report_event(EV_STATE, s);
    }
}

void safety_init(uint16_t boot_faults)
{
    hello_pending = 0;
    off_mask = 0;
    estop_latched = 0;
    have_prev = 0;
    goal_pending = 0;
    overruns_seen = overruns_window = core_state.overruns;
    window_ticks = 0;
    boot_us = 0;
    rx_seen = core_state.last_rx_us;
    quiet_us = 0;
    speed_us = 0;
    filled = 0;
    frozen_clock = 0;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        watch[j].since = 0;
        watch[j].travel = 0;
    }
    core_state.state = ARM_DISABLED;
    core_state.faults = boot_faults;     /* informational (watchdog), not latched */
    core_state.fault_joint = 0xFF;
}

/* Hold at the measured position (as joint_trajectory_controller does): a
 * reference frozen ahead of a seized joint would drive it on by itself once
 * it frees, while the arm is latched. Joints switched off keep theirs. */
static void hold_where_measured(void)
{
    real_t hold[CORE_JOINTS];
    planner_state(hold, 0, 0);
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        if (!(off_mask & (1u << j)))
            hold[j] = core_q_meas(j);
    planner_abort();
    planner_rebase(hold);
}

/* The planner rests where the encoders read. */
static void rebase_measured(void)
{
    real_t q[CORE_JOINTS];
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        q[j] = core_q_meas(j);
    planner_rebase(q);
}

void safety_raise(uint16_t fault, uint8_t joint, real_t value, real_t bound)
{
    if (core_state.faults & fault) {
        /* already latched: the first cause keeps the report, but the same
         * fault on another joint still switches that joint off (it was left
         * driven towards whatever its broken sensor read on the next hold) */
        if ((fault & OFF_JOINT_FAULTS) && joint < CORE_JOINTS)
            off_mask |= (uint8_t)(1u << joint);
        return;
    }
    int first = core_state.state != ARM_FAULT;
    touched = 1;
    core_state.faults |= fault;
    /* the event reports this fault; core_state keeps the first cause afterwards */
    uint8_t first_joint = core_state.fault_joint;
    real_t first_value = core_state.fault_value, first_bound = core_state.fault_bound;
    core_state.fault_joint = joint;
    core_state.fault_value = value;
    core_state.fault_bound = bound;
    if (fault & FAULT_ESTOP)
        estop_latched = 1;
    if ((fault & OFF_JOINT_FAULTS) && joint < CORE_JOINTS)
        off_mask |= (uint8_t)(1u << joint);
    if (fault & FAULT_HOST_SILENT)
        planner_stop();                   /* smooth, then it rests (holds) */
    else if (first || planner_mode() != PLAN_IDLE)
        hold_where_measured();            /* once: a held arm is not re-anchored by a later cause */
    goal_pending = 0;
    report_event(EV_FAULT, fault);
    if (!first) {
        core_state.fault_joint = first_joint;
        core_state.fault_value = first_value;
        core_state.fault_bound = first_bound;
    }
    set_state(ARM_FAULT);
}

/* Encoder plausibility that persists (checked again on clear). Always inline:
 * the tick's copy then needs no call and no reload of the joint's config. */
static inline __attribute__((always_inline)) uint16_t encoder_condition(const joint_config_t *c, uint16_t raw)
{
    if ((uint16_t)(raw - (RAIL_LO + 1)) > RAIL_HI - RAIL_LO - 2)   /* raw <= RAIL_LO || raw >= RAIL_HI */
        return FAULT_ENC_RAIL;
    if (raw < c->enc_raw_min || raw > c->enc_raw_max)
        return FAULT_ENC_RANGE;
    return 0;
}

static inline int outside_limits(const joint_fx_t *f, int32_t q)
{
    return q < f->q_min - LIMIT_MARGIN_FX || q > f->q_max + LIMIT_MARGIN_FX;
}

static inline int force_over(int32_t r, int32_t limit)
{
    return r > limit || r < -limit;
}

static uint8_t last_estop;

/* Fault reports, out of line (this one and raise_fx): inlined, their float
 * conversions would take the registers of the tick's loops that call them.
 * Here the value and the bound are counts (readings, ticks). */
static void __attribute__((noinline)) raise_counts(uint16_t fault, uint8_t j, uint16_t value, uint16_t bound)
{
    safety_raise(fault, j, value, bound);
}

/* The load cells' causes now: a required cell that is not alive
 * (FAULT_CELL_STALE), a live cell over the force limit (FAULT_FORCE). A
 * stale reading is never checked against the limit: it would keep the check
 * satisfied with a value from the past. raise: latch them too, each with its
 * report (a stale cell: its age and the bound, in ticks). */
static uint16_t cell_causes(uint16_t raise)
{
    uint16_t c = 0;
    uint8_t bit = 1;
    for (uint8_t i = 0; i < CORE_LOADCELLS; i++, bit <<= 1) {
        uint16_t k;
        if (!(core_state.cells_alive & bit))
            k = (settings.cells_required & bit) ? FAULT_CELL_STALE : 0;
        else
            k = force_over(core_state.cell_raw[i], settings_fx.cell_limit) ? FAULT_FORCE : 0;
        if (k & ~c & raise) {   /* raise is 0 or 0xFFFF: the first cell of each kind reports */
            if (k == FAULT_FORCE)
                safety_raise(FAULT_FORCE, 0xFF, core_force(i), settings.force_limit);
            else
                raise_counts(FAULT_CELL_STALE, i, core_state.cell_age[i], settings_fx.cell_timeout_ticks);
        }
        c |= k;
    }
    return c;
}

/* Causes that are still present now (each joint's last reading, where it
 * is); *first: the first joint with one, 0xFF if none. */
static uint16_t persistent_causes(uint8_t *first)
{
    uint16_t c = 0;
    if (last_estop)
        c |= FAULT_ESTOP;
    *first = 0xFF;
    const joint_config_t *jc = joint_cfg;
    const joint_fx_t *f = joint_fx;
    const watch_t *w = watch;
    const int32_t *q = core_state.q_meas_fx;
    for (uint8_t j = 0; j < CORE_JOINTS; j++, jc++, f++, w++, q++) {
        uint16_t k = encoder_condition(jc, w->raw);
        if (outside_limits(f, *q))
            k |= FAULT_LIMIT;
        if (k && *first == 0xFF)
            *first = j;
        c |= k;
    }
    return c | cell_causes(0);
}

void safety_hello(void)
{
    if (core_state.state == ARM_DISABLED)
        hello_pending = 1;
}

uint8_t safety_clear(void)
{
    if (core_state.state != ARM_FAULT)
        return ST_OK;
    core_config_derive();   /* a parameter set since the last tick counts already */
    uint8_t first;
    if (persistent_causes(&first))
        return ST_FAULT_ACTIVE;
    uint16_t was = core_state.faults;
    planner_abort();
    rebase_measured();                   /* reference = where the arm is: nothing jumps */
    core_state.faults = 0;
    core_state.fault_joint = 0xFF;
    off_mask = 0;
    estop_latched = 0;
    speed_us = 0;                        /* what a joint did while off is no speed */
    frozen_clock = 0;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        watch[j].since = 0;
        watch[j].travel = 0;
        watch[j].speed_q = core_state.q_meas_fx[j];
    }
    report_event(EV_CLEARED, was);
    set_state(ARM_IDLE);
    return ST_OK;
}

uint8_t safety_motion_allowed(void)
{
    uint8_t s = core_state.state;
    return (s == ARM_IDLE || s == ARM_MOVING || s == ARM_HOLDING || s == ARM_STOPPING) ? ST_OK
                                                                                       : ST_BAD_STATE;
}

uint8_t safety_drive_mask(void)
{
    if (core_state.state == ARM_DISABLED || estop_latched)
        return 0;
    return (uint8_t)(((1u << CORE_JOINTS) - 1) & ~off_mask);
}

void safety_recalibrated(void)
{
    if (planner_mode() == PLAN_IDLE && core_state.state != ARM_DISABLED)
        rebase_measured();
    speed_us = 0;
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        watch[j].speed_q = core_state.q_meas_fx[j];
}

void safety_motion_done(void)
{
    goal_pending = 1;
    goal_us = 0;
}

/* A fault report whose value is in fixed.h units. */
static void __attribute__((noinline)) raise_fx(uint16_t fault, uint8_t j, int32_t value, real_t bound)
{
    safety_raise(fault, j, fx_to_real(value), bound);
}

/* The reference travelled far enough with the reading standing: frozen once
 * that lasted frozen_ms. The report: travel * dt and bound * dt in rad
 * (dt * 2^-48 scales both sums, fixed.h units twice: a power of two, as exact
 * as two fx_to_real). */
static void __attribute__((noinline)) frozen_long(uint8_t j, const watch_t *w, int32_t bound)
{
    if (settings_fx.frozen_us && frozen_clock - w->since > settings_fx.frozen_us) {
        const real_t k = (real_t)(int32_t)settings_fx.dt * ((real_t)1 / FX_ONE / FX_ONE);
        safety_raise(FAULT_ENC_FROZEN, j, (real_t)w->travel * k, (real_t)bound * k);
    }
}

static void check_encoders(const core_inputs_t *in)
{
    const uint16_t *r = in->enc_raw;
    const int32_t *v = core_state.v_ref_fx;
    const joint_config_t *c = joint_cfg;
    const joint_fx_t *f = joint_fx;
    watch_t *w = watch;
    uint8_t bit = 1;
    frozen_clock += settings_fx.tick_us;
    for (uint8_t j = 0; j < CORE_JOINTS; j++, r++, v++, c++, f++, w++, bit <<= 1) {
        const uint16_t raw = *r;
        const uint16_t cond = encoder_condition(c, raw);
        if (cond)
            raise_counts(cond, j, raw, cond == FAULT_ENC_RAIL ? (raw <= RAIL_LO ? RAIL_LO : RAIL_HI)
                                                              : (raw < c->enc_raw_min ? c->enc_raw_min : c->enc_raw_max));
        if (raw != w->raw) {           /* no step, no jump */
            if (have_prev) {
                /* f->jump: the counts jump_speed allows in one tick, plus noise (joint_fx.c) */
                const uint16_t step = raw > w->raw ? raw - w->raw : w->raw - raw;
                if (step > f->jump)
                    raise_counts(FAULT_ENC_JUMP, j, step, f->jump);
            }
            w->raw = raw;
        }
        /* frozen: the reference travelled several counts (for at least frozen_ms)
         * and the reading never changed (any change proves the encoder alive).
         * A stalled joint looks the same. */
        if (raw != w->anchor || (off_mask & bit)) {
            w->anchor = raw;
            w->since = frozen_clock;
            w->travel = 0;
        } else {
            /* travel = dt * sum |v|: the sum is compared, no product per tick; it
             * stops growing once over the bound (|v| <= v_max: no overflow) */
            int32_t t = w->travel;
            const int32_t bound = f->travel;
            if (t <= bound) {
                t += *v < 0 ? -*v : *v;
                w->travel = t;
            }
            if (t > bound)
                frozen_long(j, w, bound);
        }
    }
    have_prev = 1;
}

static inline int32_t distance(int32_t a, int32_t b)
{
    const uint32_t d = (uint32_t)a - (uint32_t)b;   /* a > b ? a - b : b - a, one subtraction */
    return (int32_t)(a > b ? d : 0u - d);
}

static void check_motion(uint32_t dt_us)
{
    const uint8_t s = core_state.state;
    const int32_t *qm = core_state.q_meas_fx, *qr = core_state.q_ref_fx;
    const joint_fx_t *f = joint_fx;
    for (uint8_t j = 0; j < CORE_JOINTS; j++, qm++, qr++, f++) {
        if (outside_limits(f, *qm)) {
            const joint_config_t *c = &joint_cfg[j];
            raise_fx(FAULT_LIMIT, j, *qm, *qm < f->q_min ? c->q_min - SAFETY_LIMIT_MARGIN : c->q_max + SAFETY_LIMIT_MARGIN);
        }
        /* tracking, at rest too: a cable slipping slowly under a held arm */
        if (s != ARM_FAULT) {
            const int32_t err = distance(*qr, *qm);
            if (err > f->path_tol)
                raise_fx(FAULT_TRACKING, j, err, joint_cfg[j].path_tol);
        }
    }
    /* measured speed over a window long enough to average out quantisation */
    speed_us += dt_us;
    if (speed_us >= SPEED_WINDOW_US) {
        const joint_config_t *c = joint_cfg;
        qm = core_state.q_meas_fx;
        f = joint_fx;
        watch_t *m = watch;
        for (uint8_t j = 0; j < CORE_JOINTS; j++, qm++, c++, f++, m++) {
            const int32_t d = distance(*qm, m->speed_q);
            /* the window is at least 0.25 s, so the bound is over SPEED_FACTOR *
             * v_max * 0.25 s = 3/8 v_max of travel; 95/256 of v_max is below that
             * by more than the float rounding: up to there it cannot trip */
            if (d > (f->v_max >> 8) * 95) {
                const real_t w = (real_t)speed_us * 1e-6f;
                const real_t v = fx_to_real(d) / w;
                const real_t bound = SPEED_FACTOR * c->v_max + 2 * REAL_ABS(c->enc_scale) / w;
                if (v > bound && !(off_mask & (1u << j)))
                    safety_raise(FAULT_OVERSPEED, j, v, bound);
            }
            m->speed_q = *qm;
        }
        speed_us = 0;
    }
    if (goal_pending) {
        goal_us += dt_us;
        uint8_t reached = 1;
        uint8_t worst = 0;
        int32_t worst_over = INT32_MIN;
        qm = core_state.q_meas_fx;
        qr = core_state.q_ref_fx;
        f = joint_fx;
        for (uint8_t j = 0; j < CORE_JOINTS; j++, qm++, qr++, f++) {
            const int32_t over = distance(*qr, *qm) - f->goal_tol;
            if (over > 0)
                reached = 0;
            if (over > worst_over) {
                worst = j;
                worst_over = over;
            }
        }
        if (reached)
            goal_pending = 0;
        else if (goal_us > settings_fx.goal_us)
            raise_fx(FAULT_GOAL, worst, worst_over + joint_fx[worst].goal_tol, joint_cfg[worst].goal_tol);
    }
}

uint8_t safety_tick(const core_inputs_t *in, uint32_t dt_us)
{
    touched = 0;
    last_estop = in->estop;
    if (filled < CORE_FILTER_WINDOW)
        filled++;
    if (in->estop)
        safety_raise(FAULT_ESTOP, 0xFF, 1, 0);
    if (core_state.state == ARM_DISABLED) {
        /* no motion checks while nothing is driven; enable once the filter is full */
        for (uint8_t j = 0; j < CORE_JOINTS; j++) {
            watch[j].raw = in->enc_raw[j];
            watch[j].speed_q = core_state.q_meas_fx[j];
        }
        have_prev = 1;
        overruns_seen = overruns_window = core_state.overruns;
        if (boot_us < SAFETY_CELL_BOOT_US)
            boot_us += dt_us;
        /* the required cells have spoken, or had their chance (a missing one then faults) */
        const uint8_t cells_ready = !(settings.cells_required & ~core_state.cells_alive) ||
                                    boot_us >= SAFETY_CELL_BOOT_US;
        if (hello_pending && filled >= CORE_FILTER_WINDOW && cells_ready) {
            hello_pending = 0;
            report_event(EV_BOOT, core_state.reset_cause);
            uint8_t j0;                 /* the first joint with a cause (watch[j].raw is in->enc_raw[j]) */
            uint16_t causes = persistent_causes(&j0);
            rebase_measured();
            touched = 1;
            set_state(ARM_IDLE);
            if (causes & ~(FAULT_CELL_STALE | FAULT_FORCE))
                safety_raise(causes, j0, j0 < CORE_JOINTS ? core_q_meas(j0) : 0, 0);
            cell_causes(0xFFFF);             /* names the cell, its age and the bound */
        }
        return touched;
    }
    check_encoders(in);
    /* the cells: a quick look inline, the reports out of line */
    {
        const uint8_t alive = core_state.cells_alive;
        uint8_t bad = (uint8_t)(settings.cells_required & ~alive & ((1u << CORE_LOADCELLS) - 1u));
        const int32_t *r = core_state.cell_raw;
        for (uint8_t bit = 1; bit < (1u << CORE_LOADCELLS); bit <<= 1, r++)
            if ((alive & bit) && force_over(*r, settings_fx.cell_limit))
                bad = 1;
        if (bad)
            cell_causes(0xFFFF);
    }
    /* host silence by the board clock, and by the ticks that ran: a board
     * clock that stopped (frames stamped with the same time) must not keep
     * the check satisfied; the tick count allows for the stamp's tick */
    if (core_state.last_rx_us != rx_seen) {
        rx_seen = core_state.last_rx_us;
        quiet_us = 0;
    } else if (quiet_us < 0x80000000u) {
        quiet_us += dt_us;
    }
    const uint32_t silent = (uint32_t)(core_state.now_us - core_state.last_rx_us);
    if (core_state.state == ARM_MOVING && settings_fx.host_timeout_us &&
        (silent > settings_fx.host_timeout_us || quiet_us > settings_fx.host_timeout_us + 2 * dt_us))
        safety_raise(FAULT_HOST_SILENT, 0xFF, (real_t)(silent > quiet_us ? silent : quiet_us) * 1e-3f,
                     (real_t)settings.host_timeout_ms);
    check_motion(dt_us);
    /* late ticks: the control loop is not keeping its rate */
    uint16_t burst = (uint16_t)(core_state.overruns - overruns_seen);
    overruns_seen = core_state.overruns;
    if (burst >= OVERRUN_BURST)
        raise_counts(FAULT_OVERRUN, 0xFF, burst, OVERRUN_BURST);
    if (++window_ticks >= OVERRUN_WINDOW) {
        uint16_t late = (uint16_t)(core_state.overruns - overruns_window);
        if (late > OVERRUN_PER_WINDOW)
            raise_counts(FAULT_OVERRUN, 0xFF, late, OVERRUN_PER_WINDOW);
        overruns_window = core_state.overruns;
        window_ticks = 0;
    }
    if (core_state.state != ARM_FAULT) {
        static const uint8_t from_mode[4] = {ARM_IDLE, ARM_MOVING, ARM_STOPPING, ARM_HOLDING};
        set_state(from_mode[planner_mode() & 3]);
    }
    return touched;
}
