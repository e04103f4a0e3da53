/* The AVR assembly products of fixed.c against avr-gcc's 64-bit ones, on the
 * simulated chip (tests/test_firmware_build.py runs it): GPIOR2 gets the
 * number of pairs (of 4096, drawn from an LCG, edge cases first) where
 * fx_mulhi_u or fx_product_16 is off by more than the documented one unit
 * below, fx_product_24 differs at all from fx_product_high's bits it stands
 * for, or fx_mul (signed, saturating) is off by more than three; 0xFF on
 * GPIOR0 ends the run. */
#include <avr/io.h>
#include "fixed.h"
#include "fixed_product.h"

static uint32_t lcg = 12345;

static uint32_t draw(void)
{
    lcg = lcg * 1664525u + 1013904223u;
    return lcg;
}

int main(void)
{
    static const uint32_t edge[] = {0, 1, 0xFFFFFFFFu, 0x80000000u, 0x7FFFFFFFu, 0xFFFF0000u, 0x0000FFFFu, 0x01010101u};
    uint16_t bad = 0;
    for (uint16_t i = 0; i < 4096; i++) {
        uint32_t a, b;
        if (i < 64) {
            a = edge[i % 8];
            b = edge[i / 8];
        } else {
            a = draw();
            b = draw() >> (i % 32);   /* small and large */
        }
        const uint32_t want = (uint32_t)(((uint64_t)a * b) >> 32);
        const uint32_t got = fx_mulhi_u(a, b);
        if (got > want || want - got > 1)
            bad++;
        /* fx_product_16: (a * b16) / 2^16, one unit below at most */
        const uint16_t b16 = (uint16_t)(b >> (i % 17));
        const uint32_t want16 = (uint32_t)(((uint64_t)a * b16) >> 16), got16 = fx_product_16(a, b16);
        if (got16 > want16 || want16 - got16 > 1)
            bad++;
        /* fx_product_24: fx_product_high's bits 24..55 exactly, for 24-bit operands */
        const uint32_t a24 = a >> 8, b24 = b >> (8 + i % 9);
        uint16_t mid;
        const uint32_t hi = fx_product_high(a24, b24, &mid);
        if (fx_product_24(a24, b24) != (hi << 8 | mid >> 8))
            bad++;
        /* fx_mul: (a * b) / 2^24 towards zero, saturated at the int32 range */
        const int32_t sa = (int32_t)a >> (i % 16), sb = (int32_t)b;
        const int64_t exact = (int64_t)sa * sb / (1L << 24);
        const int32_t m = fx_mul(sa, sb);
        if (exact > INT32_MAX || exact < INT32_MIN) {
            if (m != (exact > 0 ? INT32_MAX : INT32_MIN))
                bad++;
        } else if (exact - m > 3 || m - exact > 3) {
            bad++;
        }
    }
    GPIOR2 = bad > 255 ? 255 : (uint8_t)bad;
    GPIOR0 = 1;
    (void)fx_mulhi_u(lcg, lcg ^ 0xA5A5A5A5u);
    GPIOR0 = 2;
    GPIOR0 = 0xFF;
    for (;;) {}
}
