/* The CRC-16/IBM-3740 step of crc16.h, inline for its loops (crc16.c, and
 * frame_seal's off the AVR, which has its own in assembly). Not part of the
 * public API. */
#ifndef CRC16_BYTE_H
#define CRC16_BYTE_H

#include <stdint.h>

/* Fold one byte into a CRC held as its high and low bytes. With
 * t = hi ^ byte and x = t ^ (t >> 4), the eight shift-and-xor steps of
 * poly 0x1021 come to crc << 8 ^ x << 12 ^ x << 5 ^ x; kept in bytes,
 * avr-gcc makes that ~20 cycles. */
static inline void crc16_byte(uint8_t *hi, uint8_t *lo, uint8_t byte)
{
    uint8_t x = *hi ^ byte;
    x ^= x >> 4;
    *hi = *lo ^ (uint8_t)(x << 4) ^ (x >> 3);
    *lo = x ^ (uint8_t)(x << 5);
}

#endif
