/* Tests on the core's floating type (core_config.h's real_t). */
#ifndef REAL_H
#define REAL_H

#include <stdint.h>
#include "core_config.h"

/* A number, neither NaN nor beyond +-1e30 (no quantity of the arm is). In
 * float, one integer comparison instead of three float ones (library calls
 * on the AVR): without its sign, a float's bits grow with its size, NaN's
 * and the infinities' above every number's. */
static inline int real_is_finite(real_t x)
{
    if (sizeof(real_t) == sizeof(uint32_t)) {
        const union {
            real_t x;
            uint32_t bits;
        } u = {x};
        return (u.bits & 0x7FFFFFFFUL) < 0x7149F2CAUL;   /* the bits of 1e30f */
    }
    return x == x && x < (real_t)1e30 && x > (real_t)-1e30;
}

#endif
