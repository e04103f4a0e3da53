/* Fixed-point numbers of the control tick. An AVR float operation costs
 * 100-500 cycles, an int32 one 4-20, so the tick works on integers: angles
 * (rad) and speeds (rad/s) as int32 scaled by 2^FX_BITS (range +-128,
 * resolution 6e-8: the float's own at 1 rad). Configuration is turned into
 * these units once per change (joint_fx.h). */
#ifndef FIXED_H
#define FIXED_H

#include <stdint.h>
#include "core_config.h"

#define FX_BITS 24
#define FX_ONE (1L << FX_BITS)

/* x * 2^FX_BITS rounded; saturating; NaN gives INT32_MIN, so a clamp to
 * limits afterwards picks the lower one. */
int32_t fx_from_real(real_t x);
real_t fx_to_real(int32_t v);

/* (a * b) / 2^FX_BITS, rounded towards zero (on the AVR to within 3 units);
 * saturating. */
int32_t fx_mul(int32_t a, int32_t b);

/* (a * b) / 2^16 for a 16-bit b (on the AVR to within one unit below). */
uint32_t fx_mul_u16(uint32_t a, uint16_t b);

/* (a * b) / 2^32, unsigned, rounded down (on the AVR: to within one unit below). */
uint32_t fx_mulhi_u(uint32_t a, uint32_t b);

/* (p * t) / 2^32 for t unsigned, rounded down (on the AVR to within one
 * unit below): trajectory.c scales the velocity with it. */
int32_t fx_mulhi(int32_t p, uint32_t t);

/* A quintic's coefficients (rad, quintic.h) as the tick evaluates them:
 * mantissas m[k] = round(c[k] * 2^(28 - e)) with 2^e > sum |c[k]| (e clamped
 * to [-20, 20]), so every Horner sum and Bernstein coefficient stays below
 * 2^28 in size. Returns e. The coefficients must be finite and below 2^20. */
int8_t fx_mantissas(const real_t c[6], int32_t m[6]);

/* The number of bits of x (0 for 0). */
uint8_t fx_bit_length(uint32_t x);

#endif
