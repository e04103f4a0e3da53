/* Floor of the tick benchmark: the cheapest exact way to step one joint's
 * quintic at a fixed tick, int64 forward differences. Position is a quintic
 * in the tick count (its table: the value and five differences, 5 additions
 * a tick), velocity a quartic (4 additions); the tick takes the high 32 bits
 * of each, as the core's fixed-point q and v. Nothing else a tick does is
 * here, so no tick can cost less than this per joint.
 *
 * The polynomials have integer coefficients, so the tables are exact and the
 * run checks itself: after the timed steps both must equal the polynomials
 * evaluated directly (GPIOR1 = 0xEF otherwise). Each step is framed by GPIOR0
 * writes (1 = start, 2 = end) that cycles.c counts; 0xFF ends the run. */
#include <avr/io.h>
#include <stdint.h>

#define STEPS 200

/* b[k] of P(n) = sum b[k] n^k: a quintic's size at 2^56 units of a radian */
static volatile int64_t pos_b[6] = {INT64_C(0x0123456789ABCDEF), 9876543210LL, -123456789LL, 4567890LL,
                                    -12345LL, 37LL};
static volatile int64_t vel_b[5] = {-INT64_C(0x00FEDCBA98765432), 123456789LL, -3456789LL, 12345LL, -21LL};
static int64_t pos_d[6], vel_d[5];   /* the tables: value and differences */
static volatile int32_t out_q, out_v;

static int64_t poly(const volatile int64_t *b, uint8_t deg, int64_t n)
{
    int64_t p = b[deg];
    for (int8_t k = (int8_t)deg - 1; k >= 0; k--)
        p = p * n + b[k];
    return p;
}

/* differences of P at 0 from its values at 0..deg (exact in integers) */
static void table(const volatile int64_t *b, uint8_t deg, int64_t *d)
{
    for (uint8_t i = 0; i <= deg; i++)
        d[i] = poly(b, deg, i);
    for (uint8_t k = 1; k <= deg; k++)
        for (uint8_t i = deg; i >= k; i--)
            d[i] -= d[i - 1];
}

/* d[k] += d[k + 1] for k < levels, d[k + 1] carried in registers from one
 * level to the next: 8 loads, 8 additions, 8 stores and 4 moves a level,
 * about 47 cycles (avr-gcc's own int64 addition costs about 100). */
static void chain(int64_t *d, uint8_t levels)
{
    int64_t *load = d, *store = d;
    __asm__ volatile(
        "ld r2, Z+\n\tld r3, Z+\n\tld r4, Z+\n\tld r5, Z+\n\t"
        "ld r6, Z+\n\tld r7, Z+\n\tld r8, Z+\n\tld r9, Z+\n"
        "1:\tld r18, Z+\n\tld r19, Z+\n\tld r20, Z+\n\tld r21, Z+\n\t"
        "ld r22, Z+\n\tld r23, Z+\n\tld r24, Z+\n\tld r25, Z+\n\t"
        "add r2, r18\n\tadc r3, r19\n\tadc r4, r20\n\tadc r5, r21\n\t"
        "adc r6, r22\n\tadc r7, r23\n\tadc r8, r24\n\tadc r9, r25\n\t"
        "st X+, r2\n\tst X+, r3\n\tst X+, r4\n\tst X+, r5\n\t"
        "st X+, r6\n\tst X+, r7\n\tst X+, r8\n\tst X+, r9\n\t"
        "movw r2, r18\n\tmovw r4, r20\n\tmovw r6, r22\n\tmovw r8, r24\n\t"
        "dec %[n]\n\tbrne 1b"
        : [n] "+r"(levels), "+z"(load), "+x"(store)
        :
        : "r2", "r3", "r4", "r5", "r6", "r7", "r8", "r9", "r18", "r19", "r20", "r21", "r22", "r23",
          "r24", "r25", "memory");
}

__attribute__((noinline)) static void step(void)
{
    chain(pos_d, 5);
    chain(vel_d, 4);
    out_q = ((const int32_t *)pos_d)[1];   /* the high word: int64 >> 32 is a call here */
    out_v = ((const int32_t *)vel_d)[1];
}

int main(void)
{
    table(pos_b, 5, pos_d);
    table(vel_b, 4, vel_d);
    for (int i = 0; i < STEPS; i++) {
        GPIOR0 = 1;
        step();
        GPIOR0 = 2;
    }
    if (pos_d[0] != poly(pos_b, 5, STEPS) || vel_d[0] != poly(vel_b, 4, STEPS))
        GPIOR1 = 0xEF;
    GPIOR0 = 0xFF;
    for (;;) {}
}
