#include <string.h>
#include "frame.h"
#include "crc16.h"
#include "crc16_byte.h"

void frame_decoder_init(frame_decoder_t *d)
{
    memset(d, 0, sizeof *d);
}

static void restart(frame_decoder_t *d)
{
    d->len = 0;
    d->left = 0;
    d->code = 0;
    d->overflow = 0;
    d->discard = 0;
}

static void append(frame_decoder_t *d, uint8_t b)
{
    if (d->len >= FRAME_MAX_RAW)
        d->overflow = 1;
    else
        d->buf[d->len++] = b;
}

void frame_rx_discard(frame_decoder_t *d)
{
    d->discard = 1;
}

/* End of a chunk at a delimiter: classify it and count. */
static uint8_t finish(frame_decoder_t *d)
{
    if (d->discard)
        return FRAME_NONE;               /* lost on the way in: counted where it was lost */
    if (d->code == 0 && !d->overflow)
        return FRAME_NONE;               /* two delimiters in a row: idle line, not an error */
    if (d->overflow) {
        d->count.oversize++;
        return FRAME_NONE;
    }
    if (d->left != 0) {
        d->count.garbage++;              /* a block was cut by the delimiter */
        return FRAME_NONE;
    }
    if (d->len < PROTO_HEADER_LEN + PROTO_CRC_LEN) {
        d->count.truncated++;
        return FRAME_NONE;
    }
    uint16_t n = (uint16_t)(d->len - PROTO_CRC_LEN);
    uint16_t got = (uint16_t)(d->buf[n] | ((uint16_t)d->buf[n + 1] << 8));
    if (crc16(CRC16_INIT, d->buf, n) != got) {
        d->count.bad_crc++;
        return FRAME_NONE;
    }
    d->count.frames++;
    return FRAME_READY;
}

uint8_t frame_rx(frame_decoder_t *d, uint8_t byte)
{
    if (byte == 0) {
        uint8_t r = finish(d);
        uint8_t keep = d->len;
        restart(d);
        d->len = r == FRAME_READY ? keep : 0; /* the accessors read buf until the next byte */
        return r;
    }
    if (d->code == 0 && d->len != 0)
        d->len = 0;                      /* first byte after a delivered frame */
    if (d->overflow)
        return FRAME_NONE;
    if (d->left == 0) {
        /* a code byte: the previous block, unless full, ended in a zero */
        if (d->code != 0 && d->code != 0xFF)
            append(d, 0);
        d->code = byte;
        d->left = (uint8_t)(byte - 1);
    } else {
        append(d, byte);
        d->left--;
    }
    return FRAME_NONE;
}

uint8_t frame_version(const frame_decoder_t *d) { return d->buf[0]; }
uint8_t frame_type(const frame_decoder_t *d) { return d->buf[1]; }
uint16_t frame_seq(const frame_decoder_t *d) { return (uint16_t)(d->buf[2] | ((uint16_t)d->buf[3] << 8)); }
const uint8_t *frame_payload(const frame_decoder_t *d) { return d->buf + PROTO_HEADER_LEN; }

uint16_t frame_payload_len(const frame_decoder_t *d)
{
    return d->len >= PROTO_HEADER_LEN + PROTO_CRC_LEN ? (uint16_t)(d->len - PROTO_HEADER_LEN - PROTO_CRC_LEN) : 0;
}

uint16_t frame_crc(const frame_decoder_t *d)
{
    uint16_t n = (uint16_t)(d->len - PROTO_CRC_LEN);
    return d->len >= PROTO_CRC_LEN ? (uint16_t)(d->buf[n] | ((uint16_t)d->buf[n + 1] << 8)) : 0;
}

/* One pass for the CRC and the COBS codes. In place and below 254 bytes
 * (frame.h), COBS moves no data byte: out[0] and each zero become the
 * distance to the next zero, or to the delimiter after the last block. */
uint16_t frame_seal(uint8_t *out, uint8_t version, uint8_t type, uint16_t seq, uint16_t payload_len)
{
    uint8_t *p = out + 1, *code = out;
    uint8_t n = (uint8_t)(PROTO_HEADER_LEN + payload_len), d = 0;   /* d: from code to the byte at hand */
    uint16_t crc = CRC16_INIT;
    p[0] = version;
    p[1] = type;
    p[2] = (uint8_t)seq;
    p[3] = (uint8_t)(seq >> 8);
#ifdef __AVR__
    /* The loop of the #else below, 25 cycles a byte where avr-gcc's takes 33.
     * The CRC step is crc16_byte's with x << 4 and x >> 3 from one swap of x
     * (x >> 3 is x >> 4 shifted left with bit 3 of x carried in). */
    uint8_t b, x, t;
    __asm__ volatile(
        "1: ld   %[b], %a[p]+\n\t"
        "eor  %B[crc], %[b]\n\t"      /* t = hi ^ byte */
        "mov  %[x], %B[crc]\n\t"
        "swap %[x]\n\t"
        "andi %[x], 0x0F\n\t"
        "eor  %[x], %B[crc]\n\t"      /* x = t ^ t >> 4 */
        "mov  %[t], %[x]\n\t"
        "swap %[t]\n\t"
        "mov  %B[crc], %[t]\n\t"
        "andi %B[crc], 0x0F\n\t"      /* x >> 4 */
        "andi %[t], 0xF0\n\t"         /* x << 4 */
        "eor  %A[crc], %[t]\n\t"
        "lsl  %[t]\n\t"               /* x << 5, bit 3 of x into carry */
        "rol  %B[crc]\n\t"            /* x >> 3 */
        "eor  %B[crc], %A[crc]\n\t"   /* hi = lo ^ x << 4 ^ x >> 3 */
        "eor  %[t], %[x]\n\t"
        "mov  %A[crc], %[t]\n\t"      /* lo = x ^ x << 5 */
        "inc  %[d]\n\t"
        "tst  %[b]\n\t"
        "brne 2f\n\t"
        "st   %a[code], %[d]\n\t"     /* a zero: its block's code, and the next block starts */
        "add  %A[code], %[d]\n\t"
        "adc  %B[code], __zero_reg__\n\t"
        "clr  %[d]\n\t"
        "2: dec  %[n]\n\t"
        "brne 1b"
        : [crc] "+d"(crc), [p] "+z"(p), [code] "+x"(code), [d] "+r"(d), [n] "+r"(n),
          [b] "=&r"(b), [x] "=&d"(x), [t] "=&d"(t)
        :
        : "memory");
#else
    uint8_t hi = (uint8_t)(crc >> 8), lo = (uint8_t)crc;
    do {
        const uint8_t b = *p++;
        crc16_byte(&hi, &lo, b);
        d++;
        if (b == 0) {
            *code = d;
            code += d;
            d = 0;
        }
    } while (--n);
    crc = (uint16_t)((uint16_t)hi << 8 | lo);
#endif
    p[0] = (uint8_t)crc;
    p[1] = (uint8_t)(crc >> 8);
    for (n = PROTO_CRC_LEN; n; n--) {
        d++;
        if (*p++ == 0) {
            *code = d;
            code += d;
            d = 0;
        }
    }
    *code = (uint8_t)(d + 1);
    *p = 0;
    return (uint16_t)(p + 1 - out);
}
