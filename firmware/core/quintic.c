#include "quintic.h"

void quintic_eval_tau(const real_t c[6], real_t tau, real_t *q, real_t *d, real_t *s)
{
    /* Horner for the value and both derivatives in one pass (the slow paths'
     * evaluation: the tick has its own, in integers, in trajectory.c) */
    real_t p = c[5], p1 = 0, p2 = 0;
    for (int k = 4; k >= 0; k--) {
        p2 = p2 * tau + p1;
        p1 = p1 * tau + p;
        p = p * tau + c[k];
    }
    if (q)
        *q = p;
    if (d)
        *d = p1;
    if (s)
        *s = 2 * p2;
}

void quintic_eval(const real_t c[6], real_t duration, real_t tau,
                  real_t *q, real_t *v, real_t *a)
{
    real_t d, s;
    const real_t rate = 1 / duration;   /* d/dt = rate * d/dtau */
    quintic_eval_tau(c, tau, q, &d, &s);
    if (v)
        *v = d * rate;
    if (a)
        *a = s * rate * rate;
}

void quintic_from_boundary(real_t q0, real_t v0, real_t a0,
                           real_t q1, real_t v1, real_t a1,
                           real_t duration, real_t c[6])
{
    /* Boundary derivatives in normalised time: d/dtau = T d/dt. */
    const real_t h = q1 - q0;
    const real_t V0 = v0 * duration, V1 = v1 * duration;
    const real_t A0 = a0 * duration * duration, A1 = a1 * duration * duration;
    c[0] = q0;
    c[1] = V0;
    c[2] = A0 / 2;
    c[3] = 10 * h - 6 * V0 - 4 * V1 - (3 * A0 - A1) / 2;
    c[4] = -15 * h + 8 * V0 + 7 * V1 + (3 * A0 - 2 * A1) / 2;
    c[5] = 6 * h - 3 * V0 - 3 * V1 - (A0 - A1) / 2;
}
