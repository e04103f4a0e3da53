/* The 32x32-bit product at the heart of fixed.h, inline for the loops that
 * need it fast (the trajectory's Horner steps). Not part of the public API. */
#ifndef FIXED_PRODUCT_H
#define FIXED_PRODUCT_H

#include <stdint.h>

/* Bytes 2..7 of the unsigned product a * b: the high word returned, bytes 2
 * and 3 in *mid. On the AVR in assembly, from 13 of the 16 byte products
 * (the three lowest add under 2^25: byte 3 may come out up to 2 low, the
 * high word 1 low), ~110 cycles where avr-gcc's 64-bit product takes ~500;
 * bench/avr/mulhi_check.c compares the two on the simulated chip. */
static inline __attribute__((always_inline)) uint32_t fx_product_high(uint32_t a, uint32_t b, uint16_t *mid_out)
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

/* fx_product_high's bits 24..55 (the high word << 8 | mid >> 8, what fx_mul
 * takes) for a and b below 2^24: the six of its products left when both top
 * bytes are zero, ~35 cycles against ~110. For the load-cell codes (24-bit
 * readings); bench/avr/mulhi_check.c compares the two. */
static inline __attribute__((always_inline)) uint32_t fx_product_24(uint32_t a, uint32_t b)
{
#ifdef __AVR__
    uint32_t r;
    uint8_t low, zero;   /* the product's byte 2: carries only */
    __asm__(
        "clr %B[r]\n\t"
        "clr %C[r]\n\t"
        "clr %D[r]\n\t"
        "clr %[z]\n\t"
        "mul %A[a], %C[b]\n\t"
        "mov %[m], r0\n\t"
        "mov %A[r], r1\n\t"
        "mul %B[a], %B[b]\n\t"
        "add %[m], r0\n\t"
        "adc %A[r], r1\n\t"
        "adc %B[r], %[z]\n\t"
        "mul %C[a], %A[b]\n\t"
        "add %[m], r0\n\t"
        "adc %A[r], r1\n\t"
        "adc %B[r], %[z]\n\t"
        "mul %B[a], %C[b]\n\t"
        "add %A[r], r0\n\t"
        "adc %B[r], r1\n\t"
        "adc %C[r], %[z]\n\t"
        "mul %C[a], %B[b]\n\t"
        "add %A[r], r0\n\t"
        "adc %B[r], r1\n\t"
        "adc %C[r], %[z]\n\t"
        "mul %C[a], %C[b]\n\t"
        "add %B[r], r0\n\t"
        "adc %C[r], r1\n\t"
        "clr __zero_reg__"
        : [r] "=&r"(r), [m] "=&r"(low), [z] "=&r"(zero)
        : [a] "r"(a), [b] "r"(b)
        : "r0");
    (void)low;
    return r;
#else
    return (uint32_t)(((uint64_t)a * b) >> 24);
#endif
}

/* (a * b) / 2^16 for a 16-bit b, from 7 of the 8 byte products (the lowest
 * adds under one unit: the result may come out one low): ~45 cycles. For the
 * velocity's Horner steps, where 16 bits of tau are plenty. */
static inline __attribute__((always_inline)) uint32_t fx_product_16(uint32_t a, uint16_t b)
{
#ifdef __AVR__
    uint32_t r;
    uint8_t low, zero;   /* the product's byte 1: carries only */
    __asm__(
        "clr %A[r]\n\t"
        "clr %B[r]\n\t"
        "clr %C[r]\n\t"
        "clr %D[r]\n\t"
        "clr %A[mid]\n\t"
        "clr %[z]\n\t"
        "mul %A[a], %B[b]\n\t"
        "add %A[mid], r0\n\t"
        "adc %A[r], r1\n\t"
        "adc %B[r], %[z]\n\t"
        "adc %C[r], %[z]\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %B[a], %A[b]\n\t"
        "add %A[mid], r0\n\t"
        "adc %A[r], r1\n\t"
        "adc %B[r], %[z]\n\t"
        "adc %C[r], %[z]\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %B[a], %B[b]\n\t"
        "add %A[r], r0\n\t"
        "adc %B[r], r1\n\t"
        "adc %C[r], %[z]\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %C[a], %A[b]\n\t"
        "add %A[r], r0\n\t"
        "adc %B[r], r1\n\t"
        "adc %C[r], %[z]\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %C[a], %B[b]\n\t"
        "add %B[r], r0\n\t"
        "adc %C[r], r1\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %D[a], %A[b]\n\t"
        "add %B[r], r0\n\t"
        "adc %C[r], r1\n\t"
        "adc %D[r], %[z]\n\t"
        "mul %D[a], %B[b]\n\t"
        "add %C[r], r0\n\t"
        "adc %D[r], r1\n\t"
        "clr __zero_reg__"
        : [r] "=&r"(r), [mid] "=&r"(low), [z] "=&r"(zero)
        : [a] "r"(a), [b] "r"(b)
        : "r0");
    (void)low;
    return r;
#else
    return (uint32_t)(((uint64_t)a * b) >> 16);
#endif
}

/* Signed p by an unsigned fraction t: (p * t) / 2^32 to nearest (2^16 for
 * fx_times_16, rounded down). The unsigned product of p's two's complement
 * bits is p * t + 2^32 * t for a negative p, so one subtraction of t
 * corrects it (cheaper than negating p before and the product after). The
 * nearest: the trajectory's Horner steps then round without a bias. */
static inline __attribute__((always_inline)) int32_t fx_times(int32_t p, uint32_t t)
{
    uint16_t mid;
    uint32_t r = fx_product_high((uint32_t)p, t, &mid);
    if (mid & 0x8000u)
        r++;
    return (int32_t)(p < 0 ? r - t : r);
}

static inline __attribute__((always_inline)) int32_t fx_times_16(int32_t p, uint16_t t)
{
    const uint32_t r = fx_product_16((uint32_t)p, t);
    return (int32_t)(p < 0 ? r - ((uint32_t)t << 16) : r);
}

/* 3 x and 5 x by shifts and adds (avr-gcc calls a library for the product) */
static inline int32_t fx_times3(int32_t x) { return (int32_t)((uint32_t)x << 1) + x; }
static inline int32_t fx_times5(int32_t x) { return (int32_t)((uint32_t)x << 2) + x; }

#endif
