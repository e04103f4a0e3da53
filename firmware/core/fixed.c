#include <math.h>
#include "fixed.h"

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

/* The 16x16 -> 32-bit products as functions of 16-bit arguments: given
 * halves of 32-bit numbers inline, avr-gcc falls back to its 32x32-bit
 * multiplication (~4x slower than the MUL-based widening helpers). */
__attribute__((noinline)) static int32_t mul_ss(int16_t a, int16_t b) { return (int32_t)a * b; }
__attribute__((noinline)) static int32_t mul_su(int16_t a, uint16_t b) { return (int32_t)a * (int32_t)b; }
__attribute__((noinline)) static uint32_t mul_uu(uint16_t a, uint16_t b) { return (uint32_t)a * b; }

int32_t fx_mul(int32_t a, int32_t b)
{
    const int16_t ah = (int16_t)(a >> 16), bh = (int16_t)(b >> 16);
    const uint16_t al = (uint16_t)a, bl = (uint16_t)b;
    const int32_t hh = mul_ss(ah, bh);
    /* |hh| >= 2^22 means |a * b| >= ~2^54: beyond int32 after the shift */
    if (hh >= (1L << 22) || hh < -(1L << 22))
        return (hh < 0) ? INT32_MIN : INT32_MAX;
    return (hh << 8) + (mul_su(ah, bl) >> 8) + (mul_su(bh, al) >> 8) + (int32_t)(mul_uu(al, bl) >> 24);
}

int32_t fx_mul_count(int32_t k, uint16_t n)
{
    return mul_su((int16_t)(k >> 16), n) * 64 + (int32_t)(mul_uu((uint16_t)k, n) >> 10);
}
