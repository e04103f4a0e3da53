/* Every message the board sends (grbl's report.c plays the same part): each
 * is built from core_state and the configuration in force and queued in the
 * send buffer, or dropped and counted when it does not fit. */
#ifndef REPORT_H
#define REPORT_H

#include <stdint.h>
#include "core_config.h"
#include "protocol_gen.h"

/* Firmware identity reported in INFO; the build may override with -D. */
#ifndef FW_VERSION_MAJOR
#define FW_VERSION_MAJOR 0
#endif
#ifndef FW_VERSION_MINOR
#define FW_VERSION_MINOR 1
#endif
#ifndef FW_VERSION_PATCH
#define FW_VERSION_PATCH 0
#endif
#ifndef FW_BUILD_ID
#define FW_BUILD_ID 0UL
#endif
#ifndef FW_BUILD_DATE
#define FW_BUILD_DATE 0UL        /* the built commit's date, YYYYMMDD */
#endif

/* Replies to the request of seq and type. */
void report_ack(uint16_t seq, uint8_t type);
void report_nak(uint16_t seq, uint8_t type, uint8_t status, uint8_t joint);
void report_info(uint16_t seq);
void report_param(uint16_t seq, uint8_t id, uint8_t joint, real_t v);
void report_stats(const proto_stats_t *m);
/* INFO's fields from the configuration in force. */
void report_build_info(proto_info_t *m, uint16_t req_seq);

/* An event: kind (enum event_kind in the protocol table) and a detail; a
 * fault's carries core_state's fault joint, value and bound. */
void report_event(uint8_t kind, uint16_t detail);

/* One telemetry frame from core_state (dropped when the buffer lacks room
 * for it and one reply). */
void report_telemetry(void);
/* While the board works on a request (a tick run in its yields), and until
 * the frames held then are sent: the frame is packed now, from this tick,
 * and held. report_release_one seals the oldest held frame into the send
 * buffer (1 if there was one); the core does so once the reply is out of
 * the buffer, one a call, so no long stretch goes to it. Beyond
 * REPORT_HELD_FRAMES one is dropped (its seq skipped, counted in
 * tx_dropped). report_init forgets them. */
#define REPORT_HELD_FRAMES 3
void report_telemetry_held(void);
uint8_t report_held(void);
uint8_t report_release_one(void);
void report_init(void);
/* TELEMETRY's payload at p (PROTO_FIX_TELEMETRY + PROTO_PJ_TELEMETRY *
 * CORE_JOINTS bytes): wire codes from the tick's integers. */
void report_pack_telemetry(uint8_t *p);

#endif
