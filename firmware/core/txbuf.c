/* A linear buffer of sealed frames: the board drains it from the head, new
 * frames are sealed at the tail, and it compacts when the tail runs out. */
#include <string.h>
#include "txbuf.h"
#include "frame.h"

#ifndef TXBUF_SIZE
#define TXBUF_SIZE 256
#endif
#if TXBUF_SIZE < FRAME_MAX_WIRE || TXBUF_SIZE > 65535
#error "TXBUF_SIZE must hold at least one frame of the largest payload"
#endif

static uint8_t tx[TXBUF_SIZE];
static uint16_t tx_head;      /* next byte to hand to the board */
static uint16_t tx_tail;      /* end of the queued bytes */
static uint16_t tx_open;      /* start of the frame begun, valid until commit */
static uint16_t tx_seq;       /* seq of the next frame sent */
static uint16_t tx_frames, tx_dropped;

void txbuf_init(void)
{
    tx_head = tx_tail = 0;
    tx_seq = 0;
    tx_frames = tx_dropped = 0;
}

size_t txbuf_take(uint8_t *buf, size_t max)
{
    size_t n = (size_t)(tx_tail - tx_head);
    if (n > max)
        n = max;
    memcpy(buf, tx + tx_head, n);
    tx_head = (uint16_t)(tx_head + n);
    if (tx_head == tx_tail)
        tx_head = tx_tail = 0;
    return n;
}

uint8_t *txbuf_begin(uint16_t payload_len, uint16_t keep_free)
{
    /* in 16 bits without overflow: wire <= FRAME_MAX_WIRE, and wire +
     * keep_free <= TXBUF_SIZE once the first test passed */
    const uint16_t wire = FRAME_WIRE_LEN(payload_len), room = (uint16_t)(TXBUF_SIZE - (tx_tail - tx_head));
    if (payload_len > PROTO_MAX_PAYLOAD || wire > room || keep_free > room - wire) {
        txbuf_skip();
        return 0;
    }
    if (wire + keep_free > TXBUF_SIZE - tx_tail) {
        /* compact: the bytes not yet taken move to the front */
        memmove(tx, tx + tx_head, (size_t)(tx_tail - tx_head));
        tx_tail = (uint16_t)(tx_tail - tx_head);
        tx_head = 0;
    }
    tx_open = tx_tail;
    return tx + tx_open + FRAME_PAYLOAD_AT;
}

void txbuf_skip(void)
{
    tx_dropped++;
    tx_seq++;
}

void txbuf_commit(uint8_t type, uint16_t payload_len)
{
    tx_tail = (uint16_t)(tx_open + frame_seal(tx + tx_open, PROTO_VERSION, type, tx_seq, payload_len));
    tx_seq++;
    tx_frames++;
}

void txbuf_fill_stats(proto_stats_t *m)
{
    m->tx_frames = tx_frames;
    m->tx_dropped = tx_dropped;
}
