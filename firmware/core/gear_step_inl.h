/*
 * gear_step_inl.h: the step paths of the core as static inline functions (internal header, not
 * part of the contract in gear_ctrl.h).
 *
 * Why a header: gear_ctrl_step is the only step the application calls, and the unconstrained
 * GPC and the SMC are a few multiply-adds each; a call into another translation unit and the
 * flag translation after it cost more than the law itself. Included by gear_gpc.c / gear_smc.c
 * (for their public step functions) and by gear_ctrl.c (which inlines them into gear_ctrl_step),
 * so there is one copy of every law in the source. The constrained GPC (the QP) stays a call.
 *
 * Every law here is split the same way: a hot part that computes the candidate output and tests
 * it once (|u| <= u_max; false for NaN, so in float the same test catches a non-finite result),
 * and a cold part (clamp, flags, fault) that only runs when the test fails. State is written
 * only after the test, so a rejected input leaves the memory untouched.
 */
#ifndef GEAR_STEP_INL_H
#define GEAR_STEP_INL_H

#include "gear_gpc.h"
#include "gear_smc.h"

#define GEAR_STEP_FLAG_SATURATED 0x01U  /* = GEAR_FLAG_SATURATED */
#define GEAR_STEP_FLAG_FAULT 0x02U      /* = GEAR_FLAG_FAULT */
#define GEAR_STEP_FLAG_QP_CAPPED 0x04U  /* = GEAR_FLAG_QP_CAPPED */
#define GEAR_STEP_FLAG_QP_ACTIVE 0x08U  /* = GEAR_FLAG_QP_ACTIVE */
#define GEAR_STEP_FLAG_INFEASIBLE 0x10U /* = GEAR_FLAG_INFEASIBLE */

/* GEAR_SIZE_FN: compiled for size on ARMv6-M, whose application image must fit 32 KiB of flash
 * (init-time code and the paths that are not the fast ones). */
#if defined(__ARM_ARCH_6M__) && defined(__GNUC__)
#define GEAR_SIZE_FN __attribute__((optimize("Os")))
#else
#define GEAR_SIZE_FN
#endif

#if defined(__GNUC__)
#define GEAR_ALWAYS_INLINE inline __attribute__((always_inline))
#define GEAR_COLD __attribute__((noinline, cold))
#define GEAR_NOINLINE __attribute__((noinline))
/* A function GCC's interprocedural passes leave alone (no clone with changed arguments): the
 * step's paths are tail-called with gear_ctrl_step's arguments as they arrive. */
#define GEAR_PATH_FN __attribute__((noinline, noipa))
#define GEAR_LIKELY(x) __builtin_expect(!!(x), 1)
#else
#define GEAR_ALWAYS_INLINE inline
#define GEAR_COLD
#define GEAR_NOINLINE
#define GEAR_PATH_FN
#define GEAR_LIKELY(x) (x)
#endif

/* ---------------------------------------------------------------- common */

static GEAR_ALWAYS_INLINE gear_real_t gpc_clamp(gear_real_t v, gear_real_t lim)
{
    return (v > lim) ? lim : ((v < -lim) ? -lim : v);
}

/* The one range test of a hot path: |v| <= lim. False for NaN (float). */
static GEAR_ALWAYS_INLINE bool gear_in_range(gear_real_t v, gear_real_t lim)
{
#if GEAR_FIXED_POINT
    return (v <= lim) && (v >= -lim);
#elif GEAR_REAL_DOUBLE
    return fabs(v) <= lim;
#else
    return fabsf(v) <= lim;
#endif
}

/* Float: v is NaN or +-Inf. Fixed: never. */
static GEAR_ALWAYS_INLINE bool gear_nonfinite(gear_real_t v)
{
#if GEAR_FIXED_POINT
    (void)v;
    return false;
#else
    return !gear_num_is_finite(v);
#endif
}

#if GEAR_FIXED_POINT
/* v >> sh (arithmetic) for 1 <= sh <= 31, from the 32-bit halves: on a 32-bit core this is four
 * instructions where the general 64-bit shift by a variable amount is about ten. Bit-identical
 * to v >> sh (same implementation-defined shifts as gear_num.h). */
static GEAR_ALWAYS_INLINE int64_t gpc_asr_lt32(int64_t v, unsigned sh)
{
#if !defined(__arm__)
    return v >> sh; /* a 64-bit core shifts a 64-bit value in one instruction */
#else
    const uint32_t lo = (uint32_t)v;
    const int32_t hi = (int32_t)(v >> 32);
    const uint32_t qlo = (lo >> sh) | ((uint32_t)hi << (32U - sh));
    const int32_t qhi = hi >> sh;
    return (int64_t)(((uint64_t)(uint32_t)qhi << 32) | qlo);
#endif
}

/* v >> sh (arithmetic) for any 0 <= sh < 64: the 32-bit-halves form where it applies. */
static GEAR_ALWAYS_INLINE int64_t gpc_asr(int64_t v, unsigned sh)
{
#if defined(__arm__)
    if ((sh >= 1U) && (sh < 32U)) {
        return gpc_asr_lt32(v, sh);
    }
#endif
    return v >> sh;
}
#endif

/* ---------------------------------------------------------------- GPC */

/* The signals of the direct-form law, in the layout of a gain row: [w - y, x, dy(t),
 * dy(t-1).., da(t), da(t-1)..]. Fixed: differences saturated to int32 (+-16 units). */
static GEAR_ALWAYS_INLINE unsigned gpc_signals(const gear_gpc_t *g, gear_real_t x, gear_real_t y, gear_real_t w,
                                               gear_real_t u_applied, gear_real_t y_prev, gear_real_t u_prev,
                                               gear_real_t *sig)
{
    unsigned n = 0U;
#if GEAR_FIXED_POINT
    sig[n++] = gear_sub_sat(w, y);
    sig[n++] = x;
    sig[n++] = gear_sub_sat(y, y_prev);
#else
    sig[n++] = w - y;
    sig[n++] = x;
    sig[n++] = y - y_prev;
#endif
    for (unsigned k = 1U; k < g->na; k++) {
        sig[n++] = g->dyh[k - 1U];
    }
    if (g->ndu > 0U) {
#if GEAR_FIXED_POINT
        sig[n++] = gear_sub_sat(u_applied, u_prev);
#else
        sig[n++] = u_applied - u_prev;
#endif
        for (unsigned m = 1U; m < g->ndu; m++) {
            sig[n++] = g->dah[m - 1U];
        }
    }
    return n;
}

/* Row i of the law on the signal vector (n entries). Fixed: the products summed exactly in
 * int64 (each < 2^59, at most 13 of them, gear_num.h) and rounded once; float: a chain of fused
 * multiply-adds in the order of the gain row (the fast path below uses the same order). */
static GEAR_ALWAYS_INLINE gear_real_t gpc_row(const gear_gpc_t *g, unsigned i, const gear_real_t *sig, unsigned n)
{
    const gear_real_t *k = g->k[i];
#if GEAR_FIXED_POINT
    const unsigned sh = g->shift[i];
    int64_t acc = (int64_t)1 << (sh - 1U);
    for (unsigned j = 0U; j < n; j++) {
        acc = gear_mla64(acc, k[j], sig[j]);
    }
    return gear_sat32(gpc_asr(acc, sh));
#else
    gear_real_t acc = k[0] * sig[0];
    for (unsigned j = 1U; j < n; j++) {
        acc = GEAR_FMA(k[j], sig[j], acc);
    }
    return acc;
#endif
}

/* Shifts the differences into the history after a committed step. */
static GEAR_ALWAYS_INLINE void gpc_commit(gear_gpc_t *g, gear_real_t y, gear_real_t u_applied, const gear_real_t *sig)
{
    for (unsigned k = (unsigned)g->na - 1U; k > 0U; k--) {
        g->dyh[k] = g->dyh[k - 1U];
    }
    g->dyh[0] = sig[2];
    if (g->ndu > 0U) {
        const unsigned ida = 2U + g->na;
        for (unsigned m = (unsigned)g->ndu - 1U; m > 0U; m--) {
            g->dah[m] = g->dah[m - 1U];
        }
        g->dah[0] = sig[ida];
    }
    g->y_prev = y;
    g->u_prev = u_applied;
}

/* g->fast: primed, unconstrained, na = 2 and nb + d = 1 (the paper's model with d = 0), so
 * gpc_step_fast_inl applies. Kept in step with primed and nc by every writer of them. */
static GEAR_ALWAYS_INLINE void gpc_update_fast(gear_gpc_t *g)
{
#if GEAR_FIXED_POINT
    const bool shift_ok = (g->shift0 >= 1U) && (g->shift0 <= 28U); /* gpc_fast_acc's bound */
#else
    const bool shift_ok = true;
#endif
    g->fast = (uint8_t)(((g->primed != 0U) && (g->nc == 0U) && (g->na == 2U) && (g->ndu == 1U) && shift_ok) ? 1U
                                                                                                               : 0U);
}

/* The constrained rest of a step (gear_gpc.c): the other rows, the QP, the clips; returns u and
 * leaves its flags and working-set changes in g->qp_flags and g->qp_iterations. */
gear_real_t gear_gpc_step_qp_(gear_gpc_t *g, gear_real_t du_unc, const gear_real_t *sig, unsigned n,
                              gear_real_t u_applied);

/* The general step's first part (gear_gpc.c): signals, row 0 and, when u_applied + du is finite,
 * the history committed; returns du (row 0), *n the signals' count. A function of its own,
 * returning before the QP is called: its frame is not on the stack under the QP's. */
gear_real_t gear_gpc_step_row0_(gear_gpc_t *g, gear_real_t x, gear_real_t y, gear_real_t w, gear_real_t u_applied,
                                unsigned *n);

/* One GPC step, general path (gear_gpc_step's contract). Returns the new u; *flags gets
 * GEAR_STEP_FLAG_* (GEAR_STEP_FLAG_FAULT, float only: the result is not finite; nothing was
 * written), *iterations the QP's working-set changes, *du_unc the unconstrained first move. */
static GEAR_ALWAYS_INLINE gear_real_t gpc_step_inl(gear_gpc_t *g, gear_real_t x, gear_real_t y, gear_real_t w,
                                                   gear_real_t u_applied, uint16_t *flags, uint16_t *iterations,
                                                   gear_real_t *du_unc)
{
    unsigned n = 0U;
    const gear_real_t du = gear_gpc_step_row0_(g, x, y, w, u_applied, &n);
    *du_unc = du;
    *iterations = 0U;
#if GEAR_FIXED_POINT
    const gear_real_t uu = gear_add_sat(u_applied, du);
#else
    const gear_real_t uu = u_applied + du;
    if (gear_nonfinite(uu)) {
        *flags = GEAR_STEP_FLAG_FAULT;
        return uu;
    }
#endif
    if (g->nc != 0U) {
        const gear_real_t uq = gear_gpc_step_qp_(g, du, g->qw.sig, n, u_applied);
        *flags = g->qp_flags;
        *iterations = g->qp_iterations;
        return uq;
    }
    if (gear_in_range(uu, g->u_max)) {
        *flags = 0U;
        return uu;
    }
    *flags = GEAR_STEP_FLAG_SATURATED;
    return gpc_clamp(uu, g->u_max);
}

#if GEAR_FIXED_POINT
/* The fast step's accumulator (g->fast != 0: the law of row 0 with na = 2 and nb + d = 1
 * written out, gear_gpc_t.fast_bias): acc = 2^shift0 (u + u_max) + r, 0 <= r < 2^shift0, for the
 * exact u = u_applied + du, du rounded once as gpc_row rounds it. Six products below 2^59 each
 * (gains and m_ua below 2^28, signals int32) and the bias below 2^58.1: |acc| < 2^62. */
static GEAR_ALWAYS_INLINE int64_t gpc_fast_acc(const gear_gpc_t *g, int32_t x, int32_t y, int32_t w, int32_t u_applied,
                                               int32_t *dy_out)
{
    const int32_t *k = g->k[0];
    const int32_t dy = gear_sub_sat(y, g->y_prev);
    int64_t acc = g->fast_bias;
    acc = gear_mla64(acc, k[0], gear_sub_sat(w, y));
    acc = gear_mla64(acc, k[1], x);
    acc = gear_mla64(acc, k[2], dy);
    acc = gear_mla64(acc, k[3], g->dyh[0]);
    acc = gear_mla64(acc, k[4], gear_sub_sat(u_applied, g->u_prev));
#if defined(__ARM_ARCH_6M__)
    /* fast_mua = 2^shift0: on ARMv6-M the shift (its 32-bit halves) is a fifth of a MAC */
    const unsigned sh = g->shift0; /* 1..28 */
    const uint32_t ulo = (uint32_t)u_applied << sh;
    const int32_t uhi = u_applied >> (32U - sh);
    acc += (int64_t)(((uint64_t)(uint32_t)uhi << 32) | ulo);
#else
    acc = gear_mla64(acc, g->fast_mua, u_applied);
#endif
    *dy_out = dy;
    return acc;
}

/* |u| <= u_max for the fast step's accumulator. */
static GEAR_ALWAYS_INLINE bool gpc_fast_in_range(const gear_gpc_t *g, int64_t acc) { return (uint64_t)acc < g->fast_lim; }

/* u of an accumulator in range (its value fits 31 bits). */
static GEAR_ALWAYS_INLINE int32_t gpc_fast_u(const gear_gpc_t *g, int64_t acc)
{
    return (int32_t)(uint32_t)gpc_asr_lt32(acc, g->shift0) - g->u_max;
}
#else
/* The unconstrained move of the fast path (g->fast != 0): the law of row 0 with na = 2 and
 * nb + d = 1 written out; the same arithmetic, in the same order, as gpc_row. Writes nothing. */
static GEAR_ALWAYS_INLINE gear_real_t gpc_fast_du(const gear_gpc_t *g, gear_real_t x, gear_real_t y, gear_real_t w,
                                                  gear_real_t u_applied, gear_real_t *dy_out)
{
    const gear_real_t *k = g->k[0];
    const gear_real_t dy = y - g->y_prev;
    gear_real_t acc = k[0] * (w - y);
    acc = GEAR_FMA(k[1], x, acc);
    acc = GEAR_FMA(k[2], dy, acc);
    acc = GEAR_FMA(k[3], g->dyh[0], acc);
    acc = GEAR_FMA(k[4], u_applied - g->u_prev, acc);
    *dy_out = dy;
    return acc;
}
#endif

/* ---------------------------------------------------------------- SMC */

#if GEAR_FIXED_POINT
#define GEAR_SMC_Q1 ((int64_t)1 << GEAR_Q_SIG)

/* v / 2^sh rounded to nearest, ties up (gear_rshift_round_hu with a constant shift). */
#define GEAR_RSH(v, sh) (((v) + ((int64_t)1 << ((sh) - 1))) >> (sh))

/* Switching function of v = s/phi in Q27 (|v| may exceed 1); result in [-1, 1] (Q27). */
GEAR_NOINLINE static int32_t smc_switch_other(gear_smc_law_t law, int64_t v)
{
    if (law == GEAR_SMC_SIGN) {
        return (v > 0) ? (int32_t)GEAR_SMC_Q1 : ((v < 0) ? -(int32_t)GEAR_SMC_Q1 : 0);
    }
    /* GEAR_SMC_TANH */
    if (v >= 3 * GEAR_SMC_Q1) {
        return (int32_t)GEAR_SMC_Q1;
    }
    if (v <= -3 * GEAR_SMC_Q1) {
        return -(int32_t)GEAR_SMC_Q1;
    }
    const int64_t v2 = GEAR_RSH(v * v, GEAR_Q_SIG);  /* <= 9 * 2^27 */
    const int64_t num = v * (27 * GEAR_SMC_Q1 + v2); /* Q54, < 2^60.8 */
    const int64_t den = 27 * GEAR_SMC_Q1 + 9 * v2;   /* Q27, > 0 */
    /* rounded to nearest, ties away from zero; unsigned division (one libgcc helper on ARMv6-M) */
    const uint64_t mag = (uint64_t)((num >= 0) ? num : -num) + (uint64_t)den / 2U;
    const int32_t q = (int32_t)(mag / (uint64_t)den);
    return (num >= 0) ? q : -q;
}

/* The SMC's u = c_y*y - k*sw + k3*(x^3 - x) as a biased accumulator (gear_smc_t.bias):
 * acc = 2^27 (u + u_max) + r, 0 <= r < 2^27 (Q54), for u rounded once from its Q54 sum. The
 * cubic needs two intermediate roundings: x^2 - 1 (exact in Q54) to Q25 and x*(x^2 - 1) to Q23
 * (|x^3 - x| <= 210 with |x| clamped to 6, beyond the CAN frame's 5.24); k3 <= 1 is kept in
 * Q31, so k3*(x^3 - x) is in Q54. v = s/phi in Q27 from y*(1/phi) and x*(lambda/phi), both
 * exact in Q47 (< 2^61.1 together), rounded once (for the switching function only). Bounds of
 * the sum: |c_y*y| < 10*16*2^54 = 2^61.3, |k*sw| <= 10*2^54 = 2^57.3, |k3*cub| < 2^31*1.76e9
 * = 2^61.7, bias < 2^57.1: < 2^62.7. */
/* v clamped to [lo, hi] (int32): one SSAT on ARM when [lo, hi] = [-2^n, 2^n - 1]. */
static GEAR_ALWAYS_INLINE int32_t smc_clamp32(int32_t v, int32_t lo, int32_t hi)
{
    return (v < lo) ? lo : ((v > hi) ? hi : v);
}

/* The saturation law's clamp of s/phi (sv, Q47; |sv| < 2^63 - 2^32, a sum of two int32 products)
 * to Q27: clamp(round(sv / 2^20), -2^27, 2^27 - 1), without a 64-bit clamp: the high word of
 * the rounded sum clamped to [-2^16, 2^16) first (beyond that |s/phi| >= 1 and the low bits do
 * not matter: the combination below is then beyond the final clamp on the same side), then the
 * 32-bit value (exact where |s/phi| < 2^8) clamped: two SSATs on ARM. The upper end is
 * 1 - 2^-27, not 1 (SSAT's range is [-2^n, 2^n - 1]): the law's u there is k 2^-27 (7.5e-9 k)
 * from the exact clamp's, far below the output's resolution. */
static GEAR_ALWAYS_INLINE int32_t smc_sat_q27(int64_t sv)
{
    const int64_t r = sv + ((int64_t)1 << 19); /* no overflow: |sv| < 2^63 - 2^32 */
    const int32_t hi = smc_clamp32((int32_t)(r >> 32), -((int32_t)1 << 16), ((int32_t)1 << 16) - 1);
    const int32_t v = (int32_t)(((uint32_t)hi << 12) | ((uint32_t)r >> 20));
    return smc_clamp32(v, -((int32_t)1 << 27), ((int32_t)1 << 27) - 1);
}

static GEAR_ALWAYS_INLINE int64_t smc_acc_inl(const gear_smc_t *s, gear_real_t x, gear_real_t y, bool sat_only)
{
    const int32_t xc = gear_clamp_sym32(x, (int32_t)(6 * GEAR_SMC_Q1));
    const int64_t x2m1 = gear_sqr64(xc) - ((int64_t)1 << 54); /* Q54, exact, |.| < 2^59.2 */
    const int32_t x2 = gear_rsh_to32(x2m1, 29);                   /* Q25, < 2^30.2 */
    const int32_t cub = gear_rsh_to32(gear_mul64(xc, x2), 29);    /* x^3 - x, Q23, < 2^30.8 */
    const int64_t sv = gear_mla64(gear_mul64(y, s->inv_phi), x, s->lphi); /* s/phi in Q47 */
    int32_t sw;
    if (sat_only || GEAR_LIKELY(s->law == GEAR_SMC_SAT)) {
        sw = smc_sat_q27(sv);
    } else {
        sw = smc_switch_other(s->law, GEAR_RSH(sv, 20));
    }
    return gear_mla64(gear_mla64(gear_mla64(s->bias, s->c_y, y), -s->k, sw), s->k3, cub);
}

/* |u| <= u_max for the SMC's accumulator. */
static GEAR_ALWAYS_INLINE bool smc_in_range(const gear_smc_t *s, int64_t acc) { return (uint64_t)acc < s->lim; }

/* u of an accumulator in range (|u| <= u_max), or clamped to +-u_max by its sign. */
static GEAR_ALWAYS_INLINE int32_t smc_u_of(const gear_smc_t *s, int64_t acc)
{
    if (smc_in_range(s, acc)) {
        return (int32_t)(acc >> GEAR_Q_SIG) - s->u_max;
    }
    return (acc < 0) ? -s->u_max : s->u_max;
}

#else /* floating point */

GEAR_NOINLINE static gear_real_t smc_switch_other(gear_smc_law_t law, gear_real_t v)
{
    const gear_real_t one = (gear_real_t)1;
    if (law == GEAR_SMC_SIGN) {
        return (v > (gear_real_t)0) ? one : ((v < (gear_real_t)0) ? -one : (gear_real_t)0);
    }
    /* GEAR_SMC_TANH: the same rational approximation as the fixed build (gear_smc.h), not
     * tanhf, so that both builds agree; |error| <= 0.0236. */
    if (v >= (gear_real_t)3) {
        return one;
    }
    if (v <= (gear_real_t)-3) {
        return -one;
    }
    const gear_real_t v2 = v * v;
    return v * ((gear_real_t)27 + v2) / ((gear_real_t)27 + (gear_real_t)9 * v2);
}

/* The SMC's unclamped u: c_y*y - k*sw + k3*(x*(x*x - 1)), as fused multiply-adds. NaN/Inf in x
 * or y gives a non-finite u (every term multiplies x or y, and 0*Inf is NaN). sat_only: the
 * caller knows the law is GEAR_SMC_SAT. */
/* The saturation law's clamp of v to [-1, 1]. On a single-precision FPU (Cortex-M4F) two
 * instructions and no branch: VCVT to signed fixed point with 31 fraction bits saturates to
 * [-1, 1 - 2^-31] (rounding towards zero), and back to float (2^31 - 1 rounds to 1): v within
 * 2^-31 + half an ulp, +-1 exact beyond. NaN gives 0 there (-1 elsewhere); u is NaN either way,
 * since v is NaN only when x or y is, and so is the cubic or the y term. */
static GEAR_ALWAYS_INLINE gear_real_t smc_sat1(gear_real_t v)
{
#if defined(__GNUC__) && defined(__arm__) && defined(__ARM_FP) && ((__ARM_FP & 4) != 0) && !GEAR_REAL_DOUBLE
    __asm__("vcvt.s32.f32 %0, %0, #31\n\tvcvt.f32.s32 %0, %0, #31" : "+t"(v));
    return v;
#else
    const gear_real_t one = (gear_real_t)1;
    return gear_in_range(v, one) ? v : ((v > (gear_real_t)0) ? one : -one); /* NaN: -1 */
#endif
}

static GEAR_ALWAYS_INLINE gear_real_t smc_u_inl(const gear_smc_t *s, gear_real_t x, gear_real_t y, bool sat_only)
{
    const gear_real_t one = (gear_real_t)1;
    const gear_real_t v = GEAR_FMA(s->lphi, x, y * s->inv_phi);
    gear_real_t sw;
    if (sat_only || GEAR_LIKELY(s->law == GEAR_SMC_SAT)) {
        sw = smc_sat1(v);
    } else {
        sw = smc_switch_other(s->law, v);
    }
    const gear_real_t cub = x * GEAR_FMA(x, x, -one);
    return GEAR_FMA(s->k3, cub, GEAR_FMA(s->c_y, y, -(s->k * sw)));
}

#endif /* GEAR_FIXED_POINT */

#endif /* GEAR_STEP_INL_H */
