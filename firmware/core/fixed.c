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

/* Bytes 2..7 of the unsigned product a * b: the high word returned, bytes 2
 * and 3 in *mid. On the AVR in assembly, from 13 of the 16 byte products
 * (the three lowest add under 2^25: byte 3 may come out up to 2 low, the
 * high word 1 low), ~110 cycles where avr-gcc's 64-bit product takes ~500;
 * bench/avr/mulhi_check.c compares the two on the simulated chip. */
static uint32_t product_high(uint32_t a, uint32_t b, uint16_t *mid_out)
{
#ifdef __AVR__
    uint32_t r;
    uint16_t mid;   /* the product's bytes 2 and 3 */
    uint8_t zero;
    __asm__(
        "clr %A[r]\n\t"
        "clr %B[r]\n\t"
        "clr %C[r]\n\t"
        "clr %D[r]\n\t"
        "clr %A[mid]\n\t"
        "clr %B[mid]\n\t"
        "clr %[z]\n\t"
        "mul %A[a], %C[b]\n\t"
        "add %A[mid], r0\n\t"
        "adc %B[mid], r1\n\t"
        "adc %A[r], %[z]\n\t"
        "adc %B[r], %[z]\n\t"
        "adc %C[r], %[z]\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %B[a], %B[b]\n\t"
        "add %A[mid], r0\n\t"
        "adc %B[mid], r1\n\t"
        "adc %A[r], %[z]\n\t"
        "adc %B[r], %[z]\n\t"
        "adc %C[r], %[z]\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %C[a], %A[b]\n\t"
        "add %A[mid], r0\n\t"
        "adc %B[mid], r1\n\t"
        "adc %A[r], %[z]\n\t"
        "adc %B[r], %[z]\n\t"
        "adc %C[r], %[z]\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %A[a], %D[b]\n\t"
        "add %B[mid], r0\n\t"
        "adc %A[r], r1\n\t"
        "adc %B[r], %[z]\n\t"
        "adc %C[r], %[z]\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %B[a], %C[b]\n\t"
        "add %B[mid], r0\n\t"
        "adc %A[r], r1\n\t"
        "adc %B[r], %[z]\n\t"
        "adc %C[r], %[z]\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %C[a], %B[b]\n\t"
        "add %B[mid], r0\n\t"
        "adc %A[r], r1\n\t"
        "adc %B[r], %[z]\n\t"
        "adc %C[r], %[z]\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %D[a], %A[b]\n\t"
        "add %B[mid], r0\n\t"
        "adc %A[r], r1\n\t"
        "adc %B[r], %[z]\n\t"
        "adc %C[r], %[z]\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %B[a], %D[b]\n\t"
        "add %A[r], r0\n\t"
        "adc %B[r], r1\n\t"
        "adc %C[r], %[z]\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %C[a], %C[b]\n\t"
        "add %A[r], r0\n\t"
        "adc %B[r], r1\n\t"
        "adc %C[r], %[z]\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %D[a], %B[b]\n\t"
        "add %A[r], r0\n\t"
        "adc %B[r], r1\n\t"
        "adc %C[r], %[z]\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %C[a], %D[b]\n\t"
        "add %B[r], r0\n\t"
        "adc %C[r], r1\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %D[a], %C[b]\n\t"
        "add %B[r], r0\n\t"
        "adc %C[r], r1\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %D[a], %D[b]\n\t"
        "add %C[r], r0\n\t"
        "adc %D[r], r1\n\t"
        "clr __zero_reg__"
        : [r] "=&r"(r), [mid] "=&r"(mid), [z] "=&r"(zero)
        : [a] "r"(a), [b] "r"(b)
        : "r0");
    *mid_out = mid;
    return r;
#else
    const uint64_t p = (uint64_t)a * b;
    *mid_out = (uint16_t)(p >> 16);
    return (uint32_t)(p >> 32);
#endif
}

uint32_t fx_mulhi_u(uint32_t a, uint32_t b)
{
    uint16_t mid;
    return product_high(a, b, &mid);
}

int32_t fx_mul(int32_t a, int32_t b)
{
    const uint32_t ua = a < 0 ? 0u - (uint32_t)a : (uint32_t)a, ub = b < 0 ? 0u - (uint32_t)b : (uint32_t)b;
    uint16_t mid;
    const uint32_t hi = product_high(ua, ub, &mid);
    if (hi >= (1UL << 23))              /* |a * b| / 2^24 >= 2^31 (a compare: avr-gcc shifts bit by bit) */
        return (a ^ b) < 0 ? INT32_MIN : INT32_MAX;
    const int32_t r = (int32_t)(hi << 8 | mid >> 8);
    return (a ^ b) < 0 ? -r : r;
}

int32_t fx_mulhi(int32_t p, uint32_t t)
{
    uint16_t mid;
    const uint32_t r = product_high(p < 0 ? 0u - (uint32_t)p : (uint32_t)p, t, &mid);
    return p < 0 ? -(int32_t)r : (int32_t)r;
}
