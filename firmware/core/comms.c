/* Bytes in and out: the frame decoder fed by the serial driver, and a linear
 * send buffer of sealed frames that the board drains. Frames are packed and
 * sealed in place in that buffer, so no other copy exists. */
#include <string.h>
#include "comms.h"
#include "commands.h"
#include "frame.h"
#include "status.h"

#ifndef COMMS_TX_SIZE
#define COMMS_TX_SIZE 256
#endif
/* Telemetry leaves room for one event and one INFO, the largest reply. */
#define TELEMETRY_KEEP_FREE (FRAME_WIRE_LEN(PROTO_FIX_EVENT) + \
                             FRAME_WIRE_LEN(PROTO_FIX_INFO + PROTO_PJ_INFO * CORE_JOINTS))

#if COMMS_TX_SIZE < FRAME_MAX_WIRE || COMMS_TX_SIZE > 65535
#error "COMMS_TX_SIZE must hold at least one frame of the largest payload"
#endif

static frame_decoder_t rx;
static uint8_t tx[COMMS_TX_SIZE];
static uint16_t tx_head;      /* next byte to hand to the board */
static uint16_t tx_tail;      /* end of the queued bytes */
static uint16_t tx_open;      /* start of the frame begun, valid until commit */
static uint16_t tx_seq;       /* seq of the next frame sent */
static uint16_t tx_frames, tx_dropped;

void comms_init(void)
{
    frame_decoder_init(&rx);
    tx_head = tx_tail = 0;
    tx_seq = 0;
    tx_frames = tx_dropped = 0;
    commands_init();
}

void comms_rx_byte(uint8_t b, uint32_t now_us)
{
    if (frame_rx(&rx, b) == FRAME_READY)
        commands_dispatch(frame_version(&rx), frame_type(&rx), frame_seq(&rx), frame_payload(&rx),
                          frame_payload_len(&rx), frame_crc(&rx), now_us);
}

size_t comms_tx(uint8_t *buf, size_t max)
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

uint8_t *comms_frame_begin(uint16_t payload_len, uint16_t keep_free)
{
    /* in 16 bits without overflow: wire <= FRAME_MAX_WIRE, and wire +
     * keep_free <= COMMS_TX_SIZE once the first test passed */
    const uint16_t wire = FRAME_WIRE_LEN(payload_len), room = (uint16_t)(COMMS_TX_SIZE - (tx_tail - tx_head));
    if (payload_len > PROTO_MAX_PAYLOAD || wire > room || keep_free > room - wire) {
        tx_dropped++;
        tx_seq++;             /* the host sees the gap and counts the frame as lost */
        return 0;
    }
    if (wire + keep_free > COMMS_TX_SIZE - tx_tail) {
        /* compact: the bytes not yet taken move to the front */
        memmove(tx, tx + tx_head, (size_t)(tx_tail - tx_head));
        tx_tail = (uint16_t)(tx_tail - tx_head);
        tx_head = 0;
    }
    tx_open = tx_tail;
    return tx + tx_open + FRAME_PAYLOAD_AT;
}

void comms_frame_commit(uint8_t type, uint16_t payload_len)
{
    tx_tail = (uint16_t)(tx_open + frame_seal(tx + tx_open, PROTO_VERSION, type, tx_seq, payload_len));
    tx_seq++;
    tx_frames++;
}

void comms_send_telemetry(void)
{
    uint16_t n = PROTO_FIX_TELEMETRY + PROTO_PJ_TELEMETRY * CORE_JOINTS;
    uint8_t *p = comms_frame_begin(n, TELEMETRY_KEEP_FREE);
    if (p) {
        commands_pack_telemetry(p);
        comms_frame_commit(MSG_TELEMETRY, n);
    }
}

void comms_fill_stats(proto_stats_t *m)
{
    m->rx_frames = rx.count.frames;
    m->rx_garbage = rx.count.garbage;
    m->rx_truncated = rx.count.truncated;
    m->rx_bad_crc = rx.count.bad_crc;
    m->rx_unknown_type = rx.count.unknown_type;
    m->rx_oversize = rx.count.oversize;
    m->tx_frames = tx_frames;
    m->tx_dropped = tx_dropped;
}
