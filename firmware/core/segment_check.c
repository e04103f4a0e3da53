/* Whole-segment bounds of a quintic and its speed, by Bernstein coefficients.
 *
 * On tau in [0, 1] a polynomial lies inside the convex hull of its Bernstein
 * coefficients: the quintic's position within the range of its six b[i], its
 * derivative (a quartic with coefficients 5 (b[i+1] - b[i])) within the range
 * of those five. b[0] and b[5] are the values at the ends (and the first and
 * last differences the speeds there), so a segment whose end leaves a bound
 * is refused at once. Where the hull crosses a bound but the ends do not,
 * de Casteljau's construction at tau = 1/2 gives the coefficients of each
 * half, whose hulls are tighter (the gap shrinks about fourfold a split); a
 * half is split again where it is still inconclusive, down to MAX_DEPTH,
 * where an inconclusive piece counts as a violation.
 *
 * All of it is 32-bit integer arithmetic on the mantissas the tick evaluates
 * (fx_mantissas): what is checked is the polynomial that runs. With m = 2 h
 * + r (r the low bit), 10 b[i] = 2 H[i] + rho[i] where H are the Bernstein
 * coefficients of h times 10 (below 10 * 2^27: no overflow) and rho those of
 * r, in [0, 10]. A split averages H rounding down, so a piece at depth d
 * knows its H and that rho lies in [0, 10 + 5 d]: every comparison is made on
 * H with that interval, the safe way. The limits' conversion rounds towards
 * refusal too. A piece is split only where its hull is inconclusive, so a
 * segment well inside its bounds costs one hull. */
#include <math.h>
#include "segment_check.h"
#include "fixed.h"
#include "fixed_product.h"
#include "real.h"
#include "status.h"
#include "yield.h"

#define MAX_DEPTH 10       /* halvings of tau's interval */
#define EPS_Q 2e-6f        /* rad: slack for a trajectory ending exactly on a limit, */
#define EPS_Q_REL_SHIFT 24 /* plus 2^-24 of the coefficients' size: the float segment's rounding */
#define EPS_V 1e-5f        /* relative slack for a speed touching its maximum */
/* mantissa units beyond any value a quintic of mantissas below 2^28 reaches
 * (a Bernstein coefficient is at most sum |m[k]|), with 5 x this below 2^31 */
#define UNITS_FAR 335544320L   /* 2^28 + 2^26 */

typedef struct {
    int32_t lo5, hi5;      /* 5 x the position limits with the slack, mantissa units */
    uint32_t v12;          /* 12 x the speed limit (v_max T) in the speed pieces' scale */
    uint8_t v_err;         /* the speed pieces' rounding interval at depth 0 */
} bounds_t;

enum { CHECK_POSITION, CHECK_SPEED };

static int32_t clamped(int32_t u)
{
    return u > UNITS_FAR ? UNITS_FAR : u < -UNITS_FAR ? -UNITS_FAR : u;
}

/* x rad in mantissa units of exponent e, rounded down (up: rounded up),
 * clamped at 2 UNITS_FAR: beyond any reachable value and beyond the slack
 * (below 2^30 units: e >= -20), so a clamped limit plus the slack is still out. */
static int32_t units(real_t x, int8_t e, uint8_t up)
{
    const real_t far = 2 * (real_t)UNITS_FAR;
    real_t u = ldexp(x, 28 - e);   /* a power of two: exact */
    if (u > far)
        u = far;
    if (u < -far)
        u = -far;
    return (int32_t)(up ? ceil(u) : floor(u));
}

static uint32_t magnitude(int32_t x)
{
    return x < 0 ? 0u - (uint32_t)x : (uint32_t)x;
}

/* The position pieces: 10 x the Bernstein coefficients of sum h[k] tau^k,
 * 10 b[i] = sum_k 10 C(i,k) / C(5,k) h[k]. */
static void position_bernstein(const int32_t h[6], int32_t b[6])
{
    const int32_t h0 = 10 * h[0], h1 = 2 * h[1];
    b[0] = h0;
    b[1] = h0 + h1;
    b[2] = h0 + 2 * h1 + h[2];
    b[3] = h0 + 3 * h1 + 3 * h[2] + h[3];
    b[4] = h0 + 4 * h1 + 6 * h[2] + 4 * h[3] + 2 * h[4];
    b[5] = 10 * (h[0] + h[1] + h[2] + h[3] + h[4] + h[5]);
}

/* The speed pieces: 12 x the Bernstein coefficients of the quartic sum n[j] tau^j
 * (dq/dtau), 12 beta[i] = sum_j 12 C(i,j) / C(4,j) n[j]. */
static void speed_bernstein(const int32_t n[5], int32_t b[5])
{
    const int32_t n0 = 12 * n[0];
    b[0] = n0;
    b[1] = n0 + 3 * n[1];
    b[2] = n0 + 6 * n[1] + 2 * n[2];
    b[3] = n0 + 9 * n[1] + 6 * n[2] + 3 * n[3];
    b[4] = 12 * (n[0] + n[1] + n[2] + n[3] + n[4]);
}

/* The hull's verdict on one piece at depth: ST_OK (proven inside), ST_LIMIT or
 * ST_SPEED, with *sure set when a point of the curve itself is outside (an end
 * value or an end speed), not only the hull. */
static uint8_t hull(const int32_t b[6], uint8_t depth, uint8_t what, const bounds_t *lim, uint8_t *sure)
{
    uint8_t out = 0, end = 0;
    if (what == CHECK_POSITION) {
        /* 10 x the true coefficient is 2 b + rho, 0 <= rho <= err */
        const uint8_t err = (uint8_t)(10 + 5 * depth);
        const int32_t top = lim->hi5 - (err + 1) / 2, bottom = lim->lo5 - (err + 1) / 2;
        for (uint8_t i = 0; i < 6; i++) {
            /* inside: 10 lo <= 2 b and 2 b + err <= 10 hi; outside: 2 b > 10 hi or 2 b + err < 10 lo */
            out |= b[i] > top || b[i] < lim->lo5;
            if (i == 0 || i == 5)
                end |= b[i] > lim->hi5 || b[i] < bottom;
        }
        *sure = end;
        return out ? ST_LIMIT : ST_OK;
    }
    /* 12 x the true coefficient is b + rho, 0 <= rho <= err */
    const uint8_t err = (uint8_t)(lim->v_err + 2 * depth);
    for (uint8_t i = 0; i < 5; i++) {
        const uint32_t size = magnitude(b[i]);
        out |= size + err > lim->v12;
        if (i == 0 || i == 4)
            end |= size > lim->v12 + err;
    }
    *sure = end;
    return out ? ST_SPEED : ST_OK;
}

/* floor((a + b) / 2) without overflow */
static int32_t mean_down(int32_t a, int32_t b)
{
    return (a >> 1) + (b >> 1) + (a & b & 1);
}

/* De Casteljau at 1/2 on the n coefficients b, each average rounded down,
 * in place: the left half's into left, and b, whose entry i was last
 * averaged in row n - 1 - i, ends as the right half's. */
static void split(int32_t b[6], uint8_t n, int32_t left[6])
{
    left[0] = b[0];
    for (uint8_t k = 1; k < n; k++) {
        for (uint8_t i = 0; i + k < n; i++)
            b[i] = mean_down(b[i], b[i + 1]);
        left[k] = b[0];
    }
}

/* The piece b at depth: proven, refused, or split and each half tried (b
 * itself becomes the right half). */
static uint8_t check_piece(int32_t b[6], uint8_t depth, uint8_t what, const bounds_t *lim)
{
    uint8_t sure;
    const uint8_t verdict = hull(b, depth, what, lim, &sure);
    if (verdict == ST_OK || sure || depth >= MAX_DEPTH)
        return verdict;
    int32_t left[6];
    core_yield();
    split(b, what == CHECK_POSITION ? 6 : 5, left);
    const uint8_t st = check_piece(left, (uint8_t)(depth + 1), what, lim);
    if (st != ST_OK)
        return st;
    core_yield();
    return check_piece(b, (uint8_t)(depth + 1), what, lim);
}

/* The speed pieces' coefficients and the bound in their scale: dq/dtau =
 * sum n[j] tau^j with n[j] = (j + 1) m[j + 1] (below 5 * 2^28), scaled by 2^t
 * so that sum |n| is about 2^26 and below 2^27 (12 x that fits 31 bits),
 * whatever the position offset m[0]: the speed keeps its own resolution.
 * Scaling down rounds down, which the interval v_err carries. */
static void speed_pieces(const int32_t m[6], real_t vt, int32_t b[5], bounds_t *lim)
{
    int32_t n[5];
    uint32_t x = 4;   /* sum |n| / 4 + 4 >= sum |n| / 4, below 2^31 */
    /* (j + 1) m[j + 1] by shifts and adds (a product is a library call on the AVR) */
    n[0] = m[1];
    n[1] = (int32_t)((uint32_t)m[2] << 1);
    n[2] = fx_times3(m[3]);
    n[3] = (int32_t)((uint32_t)m[4] << 2);
    n[4] = fx_times5(m[5]);
    for (uint8_t j = 0; j < 5; j++)
        x += magnitude(n[j]) >> 2;
    /* x <= 2^L, the least such L (x >= 4) */
    const int8_t L = (int8_t)fx_bit_length(x - 1);
    int8_t t;
    if (x > (1UL << 24)) {
        /* down by k = -t = L - 24, the least k with x <= 2^(24 + k):
         * sum |n >> k| <= 4 x / 2^k + 5 <= 2^26 + 5 */
        t = (int8_t)(24 - L);
    } else {
        /* up by t = 25 - L (at most 23), the most with x <= 2^(25 - t):
         * sum |n| 2^t <= 4 x 2^t <= 2^27, exact */
        t = (int8_t)(25 - L);
        if (t > 23)
            t = 23;
    }
    for (uint8_t j = 0; j < 5; j++)
        n[j] = t >= 0 ? (int32_t)((uint32_t)n[j] << t) : n[j] >> -t;
    lim->v_err = t < 0 ? 12 : 0;   /* 12 x a sum of weights 12 of terms each rounded down by under 1 */
    speed_bernstein(n, b);
    real_t v = ldexp(vt, t) * 12;
    if (!(v >= 0))
        v = 0;
    lim->v12 = v < 2.0e9f ? (uint32_t)floor(v) : 2000000000UL;   /* beyond 12 x 2^27 + err */
}

uint8_t segment_check_mantissas(const int32_t m[6], int8_t e, real_t duration,
                                real_t q_min, real_t q_max, real_t v_max)
{
    if (!real_is_finite(q_min) || !real_is_finite(q_max) || !real_is_finite(v_max))
        return ST_LIMIT;   /* no configuration makes a segment safe */
    uint32_t size = 0;     /* sum |m[k]| < 2^29 */
    int32_t h[6], b[6];
    for (uint8_t k = 0; k < 6; k++) {
        size += magnitude(m[k]);
        h[k] = m[k] >> 1;   /* rounds down: m = 2 h + r for either sign */
    }
    const int32_t slack = units(EPS_Q, e, 0) + (int32_t)(size >> EPS_Q_REL_SHIFT);
    bounds_t lim;
    lim.lo5 = 5 * clamped(units(q_min, e, 1) - slack);
    lim.hi5 = 5 * clamped(units(q_max, e, 0) + slack);
    position_bernstein(h, b);
    uint8_t st = check_piece(b, 0, CHECK_POSITION, &lim);
    if (st != ST_OK)
        return st;
    core_yield();
    /* v_max T in mantissa units; the float product is at most a few units of
     * 2^-24 above the true one, well inside EPS_V */
    speed_pieces(m, ldexp(v_max * duration * (1 + EPS_V), 28 - e), b, &lim);
    return check_piece(b, 0, CHECK_SPEED, &lim);
}

uint8_t segment_check_joint(const real_t c[6], real_t duration,
                            real_t q_min, real_t q_max, real_t v_max)
{
    for (uint8_t k = 0; k < 6; k++)
        if (!real_is_finite(c[k]) || REAL_ABS(c[k]) > SEGMENT_COEFF_MAX)
            return ST_NOT_FINITE;
    if (!real_is_finite(duration))
        return ST_NOT_FINITE;
    if (!(duration > 0))
        return ST_BAD_DURATION;
    int32_t m[6];
    const int8_t e = fx_mantissas(c, m);
    return segment_check_mantissas(m, e, duration, q_min, q_max, v_max);
}
