#include <math.h>
#include "fixed.h"
#include "fixed_product.h"

#define FX_LIMIT 2147483520.0f   /* the largest float below 2^31 */

int32_t fx_from_real(real_t x)
{
    const real_t y = x * (real_t)FX_ONE;   /* a power of two: exact */
    if (!(y > -FX_LIMIT))
        return INT32_MIN;
    if (y >= FX_LIMIT)
        return INT32_MAX;
    return (int32_t)(y >= 0 ? y + (real_t)0.5 : y - (real_t)0.5);
}

real_t fx_to_real(int32_t v)
{
    return (real_t)v * ((real_t)1 / (real_t)FX_ONE);
}

uint32_t fx_mul_u16(uint32_t a, uint16_t b)
{
    return fx_product_16(a, b);
}

uint32_t fx_mulhi_u(uint32_t a, uint32_t b)
{
    uint16_t mid;
    return fx_product_high(a, b, &mid);
}

int32_t fx_mul(int32_t a, int32_t b)
{
    /* the sign as a byte first: keeping a and b to the end cost avr-gcc a
     * stack frame and ten more registers saved */
    const uint8_t neg = (uint8_t)(((uint32_t)a ^ (uint32_t)b) >> 24) >= 0x80;
    uint16_t mid;
    const uint32_t hi = fx_product_high(a < 0 ? 0u - (uint32_t)a : (uint32_t)a,
                                        b < 0 ? 0u - (uint32_t)b : (uint32_t)b, &mid);
    if (hi >= (1UL << 23))              /* |a * b| / 2^24 >= 2^31 (a compare: avr-gcc shifts bit by bit) */
        return neg ? INT32_MIN : INT32_MAX;
    const int32_t r = (int32_t)(hi << 8 | mid >> 8);
    return neg ? -r : r;
}

int32_t fx_mulhi(int32_t p, uint32_t t)
{
    return fx_times(p, t);
}

int8_t fx_mantissas(const real_t c[6], int32_t m[6])
{
    real_t sum = 0;
    for (uint8_t k = 0; k < 6; k++)
        sum += REAL_ABS(c[k]);
    int e = 0;
    frexp(sum, &e);   /* sum < 2^e */
    /* finer than 2^-48 rad buys nothing; checked segments stay far below 2^20 */
    e = e < -20 ? -20 : e > 20 ? 20 : e;
    for (uint8_t k = 0; k < 6; k++) {
        m[k] = (int32_t)lrint(ldexp(c[k], 28 - e));   /* to nearest: below 2^28 */
    }
    return (int8_t)e;
}

uint8_t fx_bit_length(uint32_t x)
{
    /* a byte at a time: variable shifts are loops on the AVR */
    uint8_t n = 0;
    while (x >> 8) {
        x >>= 8;
        n += 8;
    }
    for (uint8_t b = (uint8_t)x; b; b >>= 1)
        n++;
    return n;
}
