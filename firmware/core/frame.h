/* Frames on the wire: COBS(header | payload | CRC) 0x00.
 * header = protocol version u8, message type u8, sequence u16 (little-endian);
 * CRC-16/IBM-3740 over header and payload, little-endian.
 * The decoder is fed byte by byte and keeps one frame; the encoder seals a
 * frame in place in the caller's buffer, so no second copy is needed. */
#ifndef FRAME_H
#define FRAME_H

#include <stdint.h>
#include "protocol_gen.h"

#define FRAME_MAX_RAW (PROTO_HEADER_LEN + PROTO_MAX_PAYLOAD + PROTO_CRC_LEN)
/* Bytes on the wire for a payload of n bytes: raw frame, one COBS code byte
 * (frames stay below 254 bytes), the delimiter. */
#define FRAME_WIRE_LEN(n) ((n) + PROTO_HEADER_LEN + PROTO_CRC_LEN + 2)
#define FRAME_MAX_WIRE FRAME_WIRE_LEN(PROTO_MAX_PAYLOAD)
/* Where frame_seal expects the payload in its buffer. */
#define FRAME_PAYLOAD_AT (1 + PROTO_HEADER_LEN)

#if FRAME_MAX_RAW >= 254
#error "frames must stay below 254 bytes: the in-place COBS encoder relies on it"
#endif

/* Receive counters (wrap at 65536). */
typedef struct {
    uint16_t frames;        /* delivered: good CRC */
    uint16_t garbage;       /* delimited chunks that were not valid COBS */
    uint16_t truncated;     /* valid COBS but shorter than header + CRC */
    uint16_t bad_crc;       /* CRC mismatch */
    uint16_t oversize;      /* longer than FRAME_MAX_RAW: dropped up to the next delimiter */
} frame_counters_t;

typedef struct {
    uint8_t buf[FRAME_MAX_RAW];  /* decoded bytes of the frame in progress */
    uint8_t len;                 /* bytes in buf */
    uint8_t left;                /* data bytes left in the current COBS block; 0: next byte is a code */
    uint8_t code;                /* code of the current block; 0 before the first */
    uint8_t overflow;            /* 1: frame too long, skipping to the delimiter */
    uint8_t discard;             /* 1: the chunk in progress lost bytes on the way in (frame_rx_discard) */
    frame_counters_t count;
} frame_decoder_t;

enum frame_rx_result { FRAME_NONE = 0, FRAME_READY = 1 };

void frame_decoder_init(frame_decoder_t *d);

/* Feed one byte. FRAME_READY: a frame with a good CRC is in d->buf, read it
 * with the accessors below until the next call. */
uint8_t frame_rx(frame_decoder_t *d, uint8_t byte);
/* The chunk in progress lost bytes before they reached the decoder (a
 * receive buffer was full): it is dropped at its delimiter, in no counter
 * here (whoever lost the bytes counts the frames). */
void frame_rx_discard(frame_decoder_t *d);

uint8_t frame_version(const frame_decoder_t *d);
uint8_t frame_type(const frame_decoder_t *d);
uint16_t frame_seq(const frame_decoder_t *d);
uint16_t frame_crc(const frame_decoder_t *d);
const uint8_t *frame_payload(const frame_decoder_t *d);
uint16_t frame_payload_len(const frame_decoder_t *d);

/* Seal the frame whose payload (payload_len bytes) already sits at
 * out + FRAME_PAYLOAD_AT: write header and CRC, COBS-encode in place from
 * out, append the delimiter. out holds FRAME_WIRE_LEN(payload_len) bytes.
 * Returns the wire length. */
uint16_t frame_seal(uint8_t *out, uint8_t version, uint8_t type, uint16_t seq, uint16_t payload_len);

#endif
