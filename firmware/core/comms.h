/* Bytes in: the frame decoder the serial driver feeds. What a frame means is
 * commands.c's; what goes out is report.c's. */
#ifndef COMMS_H
#define COMMS_H

#include <stdint.h>
#include "frame.h"
#include "protocol_gen.h"

void comms_init(void);
/* One received byte; returns the decoder when the byte completed a frame with
 * a good CRC (its accessors in frame.h are valid until the next byte), else 0. */
const frame_decoder_t *comms_rx_byte(uint8_t b);
/* The chunk being received lost bytes on the way in: drop it uncounted. */
void comms_rx_discard(void);
/* Frames the board lost before they reached the decoder, so far. */
void comms_note_rx_lost(uint16_t frames);
/* The receive counters into STATS. */
void comms_fill_stats(proto_stats_t *m);

#endif
