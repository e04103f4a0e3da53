/* Bytes in: one frame decoder for the host's stream. */
#include "comms.h"

static frame_decoder_t rx;
static uint16_t rx_lost;   /* frames lost before they reached the decoder, as the board counts them */

void comms_init(void)
{
    frame_decoder_init(&rx);
}

const frame_decoder_t *comms_rx_byte(uint8_t b)
{
    return frame_rx(&rx, b) == FRAME_READY ? &rx : 0;
}

void comms_rx_discard(void)
{
    frame_rx_discard(&rx);
}

void comms_note_rx_lost(uint16_t frames)
{
    rx_lost = frames;
}

void comms_fill_stats(proto_stats_t *m)
{
    m->rx_frames = rx.count.frames;
    m->rx_garbage = rx.count.garbage;
    m->rx_truncated = rx.count.truncated;
    m->rx_bad_crc = rx.count.bad_crc;
    m->rx_oversize = rx.count.oversize;
    m->rx_overflow = rx_lost;
}
