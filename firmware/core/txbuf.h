/* The send buffer: sealed frames queued for the board to drain. A frame is
 * packed and sealed in place, so no other copy exists. It knows frames, not
 * messages (report.c builds those). */
#ifndef TXBUF_H
#define TXBUF_H

#include <stddef.h>
#include <stdint.h>
#include "protocol_gen.h"

void txbuf_init(void);
/* Begin a frame of payload_len bytes, leaving keep_free bytes free after it;
 * returns where to pack the payload, or 0 when it does not fit (counted as
 * dropped, its seq skipped so the host sees the gap). */
uint8_t *txbuf_begin(uint16_t payload_len, uint16_t keep_free);
/* A frame dropped before it was begun: counted, its seq skipped. */
void txbuf_skip(void);
/* Seal the frame begun last. */
void txbuf_commit(uint8_t type, uint16_t payload_len);
/* Copy up to max queued bytes into buf; returns the count. */
size_t txbuf_take(uint8_t *buf, size_t max);
/* The send counters into STATS. */
void txbuf_fill_stats(proto_stats_t *m);

#endif
