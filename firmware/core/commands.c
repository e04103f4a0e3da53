/* What each request does. Every request is either done and ACKed, or refused
 * with a NAK naming the reason and nothing changed. A retried request (same
 * seq, type and CRC as the last one done) gets the same ACK again without
 * being done twice, so a lost ACK never appends a segment twice. */
#include <stddef.h>
#include <string.h>
#include "commands.h"
#include "comms.h"
#include "core_state.h"
#include "params.h"
#include "planner.h"
#include "real.h"
#include "report.h"
#include "safety.h"
#include "status.h"
#include "txbuf.h"

static uint8_t have_last;        /* last_* describe the last request done (ACKed) */
static uint16_t last_seq, last_crc;
static uint8_t last_type;
static uint16_t n_bad_version, n_unknown_type, n_bad_length, n_duplicate;

void commands_init(void)
{
    have_last = 0;
    n_bad_version = n_unknown_type = n_bad_length = n_duplicate = 0;
}

/* STATS gathers the counters of every layer the frames pass. */
static void answer_stats(uint16_t seq)
{
    proto_stats_t m;
    memset(&m, 0, sizeof m);
    m.req_seq = seq;
    comms_fill_stats(&m);
    txbuf_fill_stats(&m);
    m.rx_bad_version = n_bad_version;
    m.rx_unknown_type = n_unknown_type;
    m.rx_bad_length = n_bad_length;
    m.rx_duplicate = n_duplicate;
    report_stats(&m);
}

/* At rest: nothing running, held or queued (parameters that shape motion may change). */
static uint8_t at_rest(void)
{
    return planner_mode() == PLAN_IDLE && planner_depth() == 0 && core_state.state != ARM_MOVING &&
           core_state.state != ARM_STOPPING && core_state.state != ARM_HOLDING;
}

static uint8_t do_move(const uint8_t *payload, uint16_t len, uint8_t *joint)
{
    proto_move_t m;
    uint8_t st = proto_unpack_move(&m, payload, len);
    if (st != ST_OK)
        return st;
    if ((st = safety_motion_allowed()) != ST_OK)
        return st;
    if (!real_is_finite(m.duration))
        return ST_NOT_FINITE;
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        if (!real_is_finite(m.q[j])) {
            *joint = j;
            return ST_NOT_FINITE;
        }
    return planner_move_to(m.q, m.duration, joint);
}

static uint8_t do_segment(const uint8_t *payload, uint16_t len, uint8_t *joint)
{
    /* unpack straight into a segment_t: same layout by construction */
    proto_segment_t m;
    uint8_t st = proto_unpack_segment(&m, payload, len);
    if (st != ST_OK)
        return st;
    if ((st = safety_motion_allowed()) != ST_OK)
        return st;
    /* the planner refuses numbers that are not (NOT_FINITE, with the joint) */
    segment_t s;
    s.duration = m.duration;
    for (uint8_t j = 0; j < CORE_JOINTS; j++)
        for (uint8_t k = 0; k < 6; k++)
            s.c[j][k] = m.c[j][k];
    return planner_append(&s, joint);
}

/* A REPLACE's duration and coefficients are laid out as a segment_t (do_replace). */
typedef char replace_is_a_segment[(offsetof(proto_replace_t, c) - offsetof(proto_replace_t, duration) ==
                                   offsetof(segment_t, c) &&
                                   sizeof(proto_replace_t) - offsetof(proto_replace_t, duration) >=
                                   sizeof(segment_t)) ? 1 : -1];

/* REPLACE: the instant in board time (as TELEMETRY.t_us) becomes the time
 * after the last tick, which the planner counts on its own clock. */
static uint8_t do_replace(const uint8_t *payload, uint16_t len, uint8_t *joint)
{
    /* the segment is moved down over the message it came in: one buffer on
     * the stack, not two (the check runs ticks on top of it) */
    union {
        proto_replace_t m;
        segment_t s;
    } u;
    uint8_t st = proto_unpack_replace(&u.m, payload, len);
    if (st != ST_OK)
        return st;
    if ((st = safety_motion_allowed()) != ST_OK)
        return st;
    const int32_t ahead_us = (int32_t)(u.m.t_us - core_state.now_us);
    memmove(&u.s, &u.m.duration, sizeof u.s);   /* duration, c: the same layout in both */
    return planner_replace(ahead_us, &u.s, joint);
}

/* Requests answered by ACK/NAK: do it, return the status. */
static uint8_t execute(uint8_t type, const uint8_t *payload, uint16_t len, uint8_t *joint)
{
    uint8_t st;
    switch (type) {
    case MSG_PARAM_SET: {
        proto_param_set_t m;
        if ((st = proto_unpack_param_set(&m, payload, len)) != ST_OK)
            return st;
        st = params_set(m.param, m.joint, m.value, at_rest());
        if (st != ST_OK && m.joint < CORE_JOINTS)
            *joint = m.joint;
        return st;
    }
    case MSG_PARAM_SAVE:
        return at_rest() ? params_save() : ST_BAD_STATE;
    case MSG_PARAM_DEFAULTS:
        if (!at_rest())
            return ST_BAD_STATE;
        params_defaults();
        return ST_OK;
    case MSG_MOVE:
        return do_move(payload, len, joint);
    case MSG_SEGMENT:
        return do_segment(payload, len, joint);
    case MSG_REPLACE:
        return do_replace(payload, len, joint);
    case MSG_START:
        if ((st = safety_motion_allowed()) != ST_OK)
            return st;
        return planner_start();
    case MSG_STOP:
        planner_stop();             /* always: stopping is the safe direction */
        return ST_OK;
    case MSG_HOLD:
        planner_hold();
        return ST_OK;
    case MSG_RESUME:
        if ((st = safety_motion_allowed()) != ST_OK)
            return st;
        return planner_resume();
    case MSG_CLEAR:
        return safety_clear();
    default:
        return ST_UNKNOWN_TYPE;
    }
}

void commands_dispatch(uint8_t version, uint8_t type, uint16_t seq, const uint8_t *payload,
                       uint16_t len, uint16_t crc, uint32_t now_us)
{
    if (version != PROTO_VERSION) {
        n_bad_version++;
        /* INFO tells a host of another version which side to update */
        if (type == MSG_HELLO)
            report_info(seq);
        else
            report_nak(seq, type, ST_VERSION, PROTO_NO_JOINT);
        return;
    }
    core_state.last_rx_us = now_us;  /* a valid frame of our version: the host is alive */
    if (!proto_is_request(type)) {
        n_unknown_type++;           /* of our version: another's counts in n_bad_version only */
        report_nak(seq, type, ST_UNKNOWN_TYPE, PROTO_NO_JOINT);
        return;
    }
    if ((int16_t)len != proto_payload_len(type)) {
        n_bad_length++;
        report_nak(seq, type, ST_BAD_LENGTH, PROTO_NO_JOINT);
        return;
    }
    uint8_t joint = PROTO_NO_JOINT;
    switch (type) {
    case MSG_HEARTBEAT:
        return;
    case MSG_HELLO:
        have_last = 0;              /* a new session: seqs start afresh */
        safety_hello();
        report_info(seq);
        return;
    case MSG_GET_STATS:
        answer_stats(seq);
        return;
    case MSG_PARAM_GET: {
        proto_param_get_t m;
        real_t v = 0;
        proto_unpack_param_get(&m, payload, len);
        uint8_t st = params_get(m.param, m.joint, &v);
        if (st == ST_OK)
            report_param(seq, m.param, m.joint, v);
        else
            report_nak(seq, type, st, m.joint < CORE_JOINTS ? m.joint : PROTO_NO_JOINT);
        return;
    }
    default:
        break;
    }
    if (have_last && seq == last_seq && type == last_type && crc == last_crc) {
        n_duplicate++;              /* our ACK was lost: say it again, do not do it again */
        report_ack(seq, type);
        return;
    }
    uint8_t st = execute(type, payload, len, &joint);
    if (st == ST_OK) {
        have_last = 1;
        last_seq = seq;
        last_type = type;
        last_crc = crc;
        report_ack(seq, type);
    } else {
        /* refused requests changed nothing, so a retry may simply run again */
        report_nak(seq, type, st, joint);
    }
}
