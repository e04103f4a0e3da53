/* Requests from the host, dispatched into the planner, safety and
 * parameters; replies, INFO, telemetry and events built from core_state.
 * comms.c owns the bytes (decoder, send buffer); this file owns the meaning. */
#ifndef COMMANDS_H
#define COMMANDS_H

#include <stdint.h>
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

void commands_init(void);

/* One received frame with a good CRC (comms.c calls this). crc identifies a
 * retried request: same seq, type and CRC as the last executed one. */
void commands_dispatch(uint8_t version, uint8_t type, uint16_t seq, const uint8_t *payload,
                       uint16_t len, uint16_t crc, uint32_t now_us);

/* Write TELEMETRY's payload from core_state at p (PROTO_FIX_TELEMETRY +
 * PROTO_PJ_TELEMETRY * CORE_JOINTS bytes): wire codes from its integers. */
void commands_pack_telemetry(uint8_t *p);
/* Fill INFO from the configuration in force. */
void commands_build_info(proto_info_t *m, uint16_t req_seq);

/* Services of comms.c used here. Begin a frame of payload_len bytes in the
 * send buffer, leaving keep_free bytes free after it; returns where to pack
 * the payload, or 0 when it does not fit (counted as dropped, its seq skipped). */
uint8_t *comms_frame_begin(uint16_t payload_len, uint16_t keep_free);
/* Seal the frame begun last. */
void comms_frame_commit(uint8_t type, uint16_t payload_len);
/* Receive and send counters kept by comms.c. */
void comms_fill_stats(proto_stats_t *m);
/* Dispatch-level counters kept here, added to STATS. */
void commands_fill_stats(proto_stats_t *m);

#endif
