/* Every message the board sends: replies to requests, INFO, STATS,
 * parameter values, events and telemetry, each packed straight into the send
 * buffer (txbuf.c) from core_state and the configuration in force. */
#include <string.h>
#include "report.h"
#include "core_state.h"
#include "events.h"
#include "fixed.h"
#include "fixed_product.h"
#include "frame.h"
#include "joint_fx.h"
#include "joint_config.h"
#include "params.h"
#include "planner.h"
#include "settings.h"
#include "txbuf.h"

/* Telemetry leaves room for one event and one INFO, the largest reply. */
#define TELEMETRY_KEEP_FREE (FRAME_WIRE_LEN(PROTO_FIX_EVENT) + \
                             FRAME_WIRE_LEN(PROTO_FIX_INFO + PROTO_PJ_INFO * CORE_JOINTS))

void report_ack(uint16_t seq, uint8_t type)
{
    proto_ack_t m = {seq, type, (uint8_t)(planner_capacity() - planner_depth())};
    uint8_t *p = txbuf_begin(PROTO_FIX_ACK, 0);
    if (p) {
        proto_pack_ack(&m, p);
        txbuf_commit(MSG_ACK, PROTO_FIX_ACK);
    }
}

void report_nak(uint16_t seq, uint8_t type, uint8_t status, uint8_t joint)
{
    proto_nak_t m = {seq, type, status, joint};
    uint8_t *p = txbuf_begin(PROTO_FIX_NAK, 0);
    if (p) {
        proto_pack_nak(&m, p);
        txbuf_commit(MSG_NAK, PROTO_FIX_NAK);
    }
}

void report_build_info(proto_info_t *m, uint16_t req_seq)
{
    memset(m, 0, sizeof *m);
    m->req_seq = req_seq;
    m->protocol = PROTO_VERSION;
    m->fw_major = FW_VERSION_MAJOR;
    m->fw_minor = FW_VERSION_MINOR;
    m->fw_patch = FW_VERSION_PATCH;
    m->build_id = FW_BUILD_ID;
    m->build_date = FW_BUILD_DATE;
    m->joints = CORE_JOINTS;
    m->loadcells = CORE_LOADCELLS;
    m->queue_capacity = planner_capacity();
    m->max_payload = PROTO_MAX_PAYLOAD;
    m->tick_hz = settings.tick_hz;
    m->telemetry_hz = settings.telemetry_hz;
    m->reset_cause = core_state.reset_cause;
    m->params_source = params_source();
    m->stack_peak = core_state.stack_peak;
    m->cells_present = core_state.cells_alive;
    for (uint8_t j = 0; j < CORE_JOINTS; j++) {
        m->actuator[j] = joint_cfg[j].actuator;
        m->q_min[j] = joint_cfg[j].q_min;
        m->q_max[j] = joint_cfg[j].q_max;
        m->v_max[j] = joint_cfg[j].v_max;
    }
}

void report_info(uint16_t seq)
{
    proto_info_t m;
    uint16_t n = PROTO_FIX_INFO + PROTO_PJ_INFO * CORE_JOINTS;
    report_build_info(&m, seq);
    uint8_t *p = txbuf_begin(n, 0);
    if (p) {
        proto_pack_info(&m, p);
        txbuf_commit(MSG_INFO, n);
    }
}

/* Wire codes: round(x * k2 / 2^25) half away from zero, saturated to
 * +-32767, for a fixed-point x and k2 twice the code's scale (fixed.h). From
 * t = |x * k2| / 2^24 towards zero as the products of fixed.h give it (so
 * with their rounding), in 16 bits once t is below saturation. */
static inline int16_t code_of(uint32_t t, uint8_t neg)
{
    const uint16_t c = t >= 0xFFFFu ? 32767u : (uint16_t)((uint16_t)t + 1u) >> 1;
    return (int16_t)(neg ? -c : c);
}

static void put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

/* The codes of n values x[] to p, for 0 <= k2 < 65536 (the angles' 20000):
 * fx_mul_u16's 32x16-bit product, inline. A loop of its own, apart from
 * codes' fx_mul call, so that it keeps its registers and saves none; not
 * inlined, or codes gets a second copy (200 B). */
static __attribute__((noinline)) void codes_narrow(uint8_t *p, const int32_t *x, uint8_t n, uint16_t k2)
{
    for (; n; n--, p += 2) {
        const uint32_t v = (uint32_t)*x++;
        const uint8_t neg = (uint8_t)(v >> 24) >= 0x80;   /* a byte: v itself need not be kept */
        put16(p, (uint16_t)code_of(fx_product_16(neg ? 0u - v : v, k2) >> (FX_BITS - 16), neg));
    }
}

/* Any k2: fx_mul's product, by its cheaper form when both factors fit 24
 * bits (24-bit load-cell readings do, and k2 while |cell_scale| < 0.05 N a
 * count). fx_mul's
 * saturated results (INT32_MAX, INT32_MIN) keep their sign here: t is far
 * above code_of's saturation. */
static void codes(uint8_t *p, const int32_t *x, uint8_t n, int32_t k2)
{
    if (k2 >= 0 && k2 < 65536) {
        codes_narrow(p, x, n, (uint16_t)k2);
        return;
    }
    const uint32_t ub = k2 < 0 ? 0u - (uint32_t)k2 : (uint32_t)k2;
    for (; n; n--, p += 2) {
        const int32_t v = *x++;
        const uint32_t ua = v < 0 ? 0u - (uint32_t)v : (uint32_t)v;
        uint32_t t;
        uint8_t neg;
        if ((uint8_t)((ua | ub) >> 24) == 0) {
            t = fx_product_24(ua, ub);
            neg = (uint8_t)(((uint32_t)v ^ (uint32_t)k2) >> 24) >= 0x80;
        } else {
            const int32_t r = fx_mul(v, k2);
            neg = r < 0;
            t = neg ? 0u - (uint32_t)r : (uint32_t)r;
        }
        put16(p, (uint16_t)code_of(t, neg));
    }
}

typedef char report_check_angle_k2[2L * PROTO_SCALE_TELEMETRY_Q_MEAS < 65536 &&
                                     2L * PROTO_SCALE_TELEMETRY_Q_REF < 65536 ? 1 : -1];
/* force is the last field: a new one would need its line below */
typedef char report_check_telemetry[PROTO_AT_TELEMETRY_FORCE + 2 * CORE_LOADCELLS ==
                                      PROTO_FIX_TELEMETRY + PROTO_PJ_TELEMETRY * CORE_JOINTS ? 1 : -1];

/* Straight into the frame: a struct of the codes, packed after, took ~550 B
 * of flash and, inlined in the tick, pushed the tick's whole stack frame
 * past the offsets of the short loads (a few hundred cycles a tick). */
void report_pack_telemetry(uint8_t *p)
{
    put16(p + PROTO_AT_TELEMETRY_T_US, (uint16_t)core_state.now_us);
    put16(p + PROTO_AT_TELEMETRY_T_US + 2, (uint16_t)(core_state.now_us >> 16));
    p[PROTO_AT_TELEMETRY_STATE] = core_state.state;
    put16(p + PROTO_AT_TELEMETRY_FAULTS, core_state.faults);
    p[PROTO_AT_TELEMETRY_QUEUE_DEPTH] = planner_depth();
    put16(p + PROTO_AT_TELEMETRY_OVERRUNS, core_state.overruns);
    codes_narrow(p + PROTO_AT_TELEMETRY_Q_MEAS, core_state.q_meas_fx, CORE_JOINTS,
                 (uint16_t)(2L * PROTO_SCALE_TELEMETRY_Q_MEAS));
    codes_narrow(p + PROTO_AT_TELEMETRY_Q_REF, core_state.q_ref_fx, CORE_JOINTS,
                 (uint16_t)(2L * PROTO_SCALE_TELEMETRY_Q_REF));
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        put16(p + PROTO_AT_TELEMETRY_U + 2 * j, (uint16_t)core_state.u[j]);   /* scale 1: the code itself */
    codes(p + PROTO_AT_TELEMETRY_FORCE, core_state.cell_raw, CORE_LOADCELLS, settings_fx.force_code_k2);
    for (uint8_t i = 0; i < CORE_LOADCELLS; i++)
        if (!core_cell_alive(i))
            put16(p + PROTO_AT_TELEMETRY_FORCE + 2 * i, 0x8000u);   /* stale: not a number */
}

void report_event(uint8_t kind, uint16_t detail)
{
    proto_event_t m = {0};
    m.t_us = core_state.now_us;
    m.kind = kind;
    m.state = core_state.state;
    m.detail = detail;
    m.faults = core_state.faults;
    m.joint = PROTO_NO_JOINT;
    if (kind == EV_FAULT) {
        m.joint = core_state.fault_joint;
        m.value = core_state.fault_value;
        m.bound = core_state.fault_bound;
    }
    uint8_t *p = txbuf_begin(PROTO_FIX_EVENT, 0);
    if (p) {
        proto_pack_event(&m, p);
        txbuf_commit(MSG_EVENT, PROTO_FIX_EVENT);
    }
}

void report_stats(const proto_stats_t *m)
{
    uint8_t *p = txbuf_begin(PROTO_FIX_STATS, 0);
    if (p) {
        proto_pack_stats(m, p);
        txbuf_commit(MSG_STATS, PROTO_FIX_STATS);
    }
}

void report_param(uint16_t seq, uint8_t id, uint8_t joint, real_t v)
{
    proto_param_value_t m = {seq, id, joint, v};
    uint8_t *p = txbuf_begin(PROTO_FIX_PARAM_VALUE, 0);
    if (p) {
        proto_pack_param_value(&m, p);
        txbuf_commit(MSG_PARAM_VALUE, PROTO_FIX_PARAM_VALUE);
    }
}

#define TELEMETRY_LEN (PROTO_FIX_TELEMETRY + PROTO_PJ_TELEMETRY * CORE_JOINTS)

static uint8_t held[REPORT_HELD_FRAMES][TELEMETRY_LEN];   /* payloads, sealed when released */
static uint8_t held_count;

void report_init(void)
{
    held_count = 0;
}

void report_telemetry(void)
{
    uint8_t *p = txbuf_begin(TELEMETRY_LEN, TELEMETRY_KEEP_FREE);
    if (p) {
        report_pack_telemetry(p);
        txbuf_commit(MSG_TELEMETRY, TELEMETRY_LEN);
    }
}

void report_telemetry_held(void)
{
    if (held_count < REPORT_HELD_FRAMES)
        report_pack_telemetry(held[held_count++]);
    else
        txbuf_skip();
}

uint8_t report_held(void)
{
    return held_count;
}

uint8_t report_release_one(void)
{
    if (held_count == 0)
        return 0;
    uint8_t *p = txbuf_begin(TELEMETRY_LEN, TELEMETRY_KEEP_FREE);
    if (p) {
        memcpy(p, held[0], TELEMETRY_LEN);
        txbuf_commit(MSG_TELEMETRY, TELEMETRY_LEN);
    }
    held_count--;
    memmove(held[0], held[1], (size_t)held_count * TELEMETRY_LEN);
    return 1;
}
