/* CRC-16/IBM-3740, a byte at a time without a table (frames are short, so a
 * 512-byte table is not worth its flash); the step is in crc16_byte.h. */
#include "crc16.h"
#include "crc16_byte.h"

uint16_t crc16_update(uint16_t crc, uint8_t byte)
{
    uint8_t hi = (uint8_t)(crc >> 8), lo = (uint8_t)crc;
    crc16_byte(&hi, &lo, byte);
    return (uint16_t)((uint16_t)hi << 8 | lo);
}

uint16_t crc16(uint16_t crc, const uint8_t *data, size_t len)
{
    uint8_t hi = (uint8_t)(crc >> 8), lo = (uint8_t)crc;
    for (size_t i = 0; i < len; i++)
        crc16_byte(&hi, &lo, data[i]);
    return (uint16_t)((uint16_t)hi << 8 | lo);
}
