/* Whole-segment bounds of a quintic and its derivative.
 *
 * The polynomial is sampled at SAMPLES points with its first derivative;
 * between two samples it differs from the cubic Hermite interpolant of those
 * values by at most h^4/384 * max|f''''|, and the Hermite cubic's extremes are
 * found exactly (roots of a quadratic). For the position f = q, f'''' is
 * linear in tau; for the velocity f = q', f'''' = 120 c5 is constant. So the
 * bound is rigorous; where it is inconclusive (a trajectory touching a limit)
 * the span is bisected, which shrinks the pad 16-fold each time. */
#include <math.h>
#include "segment_check.h"
#include "status.h"
#include "quintic.h"
#include "yield.h"

#define SAMPLES 9          /* 8 spans of 1/8 */
#define MAX_DEPTH 4        /* bisections of a span whose bound is inconclusive */
#define EPS_Q 2e-6f        /* rad: slack for a trajectory ending exactly on a limit, */
#define EPS_Q_REL 1.2e-7f  /* plus float rounding relative to the coefficients' size */
#define EPS_V 1e-5f        /* relative slack for a speed touching its maximum */
#define COEFF_MAX 1.0e4f   /* rad: anything larger is garbage, not a trajectory */

typedef struct {
    real_t q, d, s;   /* value, first and second derivative in tau at one point */
} sample_t;

typedef struct {
    const real_t *c;            /* coefficients */
    real_t q_min, q_max;        /* position limits with the rounding slack, rad */
    real_t vlim;                /* v_max * duration: the speed limit in d/dtau units */
} job_t;

static int finite(real_t x)
{
    return x == x && x < 1e30f && x > -1e30f;
}

/* Range of the cubic Hermite interpolant on one span of width h. */
static void hermite_range(real_t f0, real_t f1, real_t d0, real_t d1, real_t h,
                          real_t *lo, real_t *hi)
{
    const real_t b = h * d0;
    const real_t c = 3 * (f1 - f0) - 2 * h * d0 - h * d1;
    const real_t d = 2 * (f0 - f1) + h * d0 + h * d1;
    real_t mn = f0 < f1 ? f0 : f1, mx = f0 < f1 ? f1 : f0;
    real_t roots[2];
    int n = 0;
    /* H'(s) = b + 2c s + 3d s^2; roots by the cancellation-free formula */
    const real_t A = 3 * d, B = 2 * c;
    if (REAL_ABS(A) > 1e-20f) {
        real_t disc = B * B - 4 * A * b;
        if (disc >= 0) {
            real_t sq = REAL_SQRT(disc);
            real_t qq = -(B + (B < 0 ? -sq : sq)) / 2;
            roots[n++] = qq / A;
            if (REAL_ABS(qq) > 1e-30f)
                roots[n++] = b / qq;
        }
    } else if (REAL_ABS(B) > 1e-30f) {
        roots[n++] = -b / B;
    }
    for (int i = 0; i < n; i++) {
        real_t s = roots[i];
        if (s > 0 && s < 1) {
            real_t v = f0 + s * (b + s * (c + s * d));
            if (v < mn) mn = v;
            if (v > mx) mx = v;
        }
    }
    *lo = mn;
    *hi = mx;
}

static void sample_at(const real_t c[6], real_t t, sample_t *o)
{
    quintic_eval_tau(c, t, &o->q, &o->d, &o->s);
}

/* A sampled value itself outside the bounds: definitely invalid. */
static uint8_t sample_verdict(const job_t *j, const sample_t *x)
{
    if (x->q < j->q_min || x->q > j->q_max)
        return ST_LIMIT;
    if (x->d > j->vlim * (1 + EPS_V) || x->d < -j->vlim * (1 + EPS_V))
        return ST_SPEED;
    return ST_OK;
}

/* Bound the span [a, b]; bisect (up to MAX_DEPTH) where the bound is inconclusive. */
static uint8_t check_span(const job_t *j, real_t a, const sample_t *sa, real_t b, const sample_t *sb,
                          uint8_t depth)
{
    /* a span's bounds take ~1.2 ms on the AVR (simavr): a due tick runs
     * before each of its three parts, so even a 1 kHz tick is not late */
    core_yield();
    const real_t *c = j->c;
    const real_t h = b - a;
    const real_t h4 = h * h * h * h / 384;
    /* the fourth derivative of q is linear in tau: its largest size is at an end */
    const real_t m4a = REAL_ABS(24 * c[4] + 120 * c[5] * a), m4b = REAL_ABS(24 * c[4] + 120 * c[5] * b);
    const real_t pos_pad = h4 * (m4a > m4b ? m4a : m4b);
    const real_t vel_pad = h4 * REAL_ABS(120 * c[5]);
    real_t lo, hi;
    uint8_t verdict = ST_OK;
    hermite_range(sa->q, sb->q, sa->d, sb->d, h, &lo, &hi);
    if (lo - pos_pad < j->q_min || hi + pos_pad > j->q_max)
        verdict = ST_LIMIT;
    if (verdict == ST_OK) {
        core_yield();
        hermite_range(sa->d, sb->d, sa->s, sb->s, h, &lo, &hi);
        if (lo - vel_pad < -j->vlim * (1 + EPS_V) || hi + vel_pad > j->vlim * (1 + EPS_V))
            verdict = ST_SPEED;
    }
    if (verdict == ST_OK || depth >= MAX_DEPTH)
        return verdict;
    sample_t sm;
    const real_t m = (a + b) / 2;
    core_yield();
    sample_at(c, m, &sm);
    verdict = sample_verdict(j, &sm);
    if (verdict != ST_OK)
        return verdict;
    verdict = check_span(j, a, sa, m, &sm, (uint8_t)(depth + 1));
    if (verdict != ST_OK)
        return verdict;
    return check_span(j, m, &sm, b, sb, (uint8_t)(depth + 1));
}

uint8_t segment_check_joint(const real_t c[6], real_t duration,
                            real_t q_min, real_t q_max, real_t v_max)
{
    for (int k = 0; k < 6; k++)
        if (!finite(c[k]) || c[k] > COEFF_MAX || c[k] < -COEFF_MAX)
            return ST_NOT_FINITE;
    if (!finite(duration))
        return ST_NOT_FINITE;
    if (!(duration > 0))
        return ST_BAD_DURATION;
    real_t size = 0;
    for (int k = 0; k < 6; k++)
        size += REAL_ABS(c[k]);
    const real_t slack = EPS_Q + EPS_Q_REL * size;   /* the core clamps the reference anyway */
    const job_t job = {c, q_min - slack, q_max + slack, v_max * duration};
    sample_t prev, cur;
    const real_t h = 1.0f / (SAMPLES - 1);
    for (int i = 0; i < SAMPLES; i++) {
        core_yield();
        sample_at(c, i * h, &cur);
        uint8_t v = sample_verdict(&job, &cur);
        if (v == ST_OK && i > 0) {
            v = check_span(&job, (i - 1) * h, &prev, i * h, &cur, 0);
        }
        if (v != ST_OK)
            return v;
        prev = cur;
    }
    return ST_OK;
}
