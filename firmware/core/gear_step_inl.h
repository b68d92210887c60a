/*
 * gear_step_inl.h: the step paths of the core as static inline functions (internal header, not
 * part of the contract in gear_ctrl.h).
 *
 * Why a header: gear_ctrl_step is the only step the application calls, and the unconstrained
 * GPC and the SMC are a few multiply-adds each; a call into another translation unit, the
 * gear_gpc_info_t it fills and the flag translation after it cost more than the law itself
 * (host: 66 of 123 instructions). Included by gear_gpc.c / gear_smc.c (for their public step
 * functions) and by gear_ctrl.c (which inlines them into gear_ctrl_step), so there is one copy
 * of every law in the source. The constrained GPC (the QP) stays a real call.
 */
#ifndef GEAR_STEP_INL_H
#define GEAR_STEP_INL_H

#include "gear_gpc.h"
#include "gear_smc.h"

#define GEAR_STEP_FLAG_SATURATED 0x01U /* = GEAR_FLAG_SATURATED */
#define GEAR_STEP_FLAG_QP_CAPPED 0x04U /* = GEAR_FLAG_QP_CAPPED */
#define GEAR_STEP_FLAG_QP_ACTIVE 0x08U /* = GEAR_FLAG_QP_ACTIVE */

#if defined(__GNUC__)
#define GEAR_ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define GEAR_ALWAYS_INLINE inline
#endif

/* ---------------------------------------------------------------- GPC */

#if GEAR_FIXED_POINT
/* The signals entering a gain product (e, dy, da) are saturated to int32 (+-16 units): with
 * mantissas below 2^28 a product is below 2^59 and the three of a row update below 2^60.6.
 * gpc_clamp_sig (+-2^30) bounds the QP's multipliers. */
#define GEAR_GPC_SIG_CLAMP ((int32_t)1 << 30)

static GEAR_ALWAYS_INLINE int32_t gpc_clamp_sig(int64_t v)
{
    return (int32_t)((v > GEAR_GPC_SIG_CLAMP) ? GEAR_GPC_SIG_CLAMP
                                              : ((v < -GEAR_GPC_SIG_CLAMP) ? -GEAR_GPC_SIG_CLAMP : v));
}

/* Row i of the transposed-form law; advances the row's states. One rounding shift per output
 * (the three products of a row are summed exactly in int64 first). */
static GEAR_ALWAYS_INLINE int32_t gpc_row(gear_gpc_t *g, unsigned i, int32_t e, int32_t dy, int32_t da)
{
    const int32_t *k = g->k[i];
    int32_t *st = g->st[i];
    const unsigned sh = g->shift[i];
    const int64_t half = (int64_t)1 << (sh - 1U);
    const unsigned ns = (unsigned)g->nlag - 1U;
    const int64_t acc = (int64_t)k[0] * e + (int64_t)k[1] * dy + (int64_t)k[2] * da + half;
    const int64_t du = (acc >> sh) + st[0]; /* st[0] = 0 when ns = 0; >> : see gear_num.h */
    if (ns == 1U) {
        /* the default model's one state: no loop */
        st[0] = gear_sat32(((int64_t)k[3] * dy + (int64_t)k[4] * da + half) >> sh);
    } else {
        const int32_t *kj = &k[3];
        for (unsigned j = 0U; j < ns; j++, kj += 2) {
            const int64_t t = (int64_t)kj[0] * dy + (int64_t)kj[1] * da + half;
            st[j] = gear_sat32((t >> sh) + st[j + 1U]); /* st[ns] = 0 */
        }
    }
    return gear_sat32(du);
}
#else
static GEAR_ALWAYS_INLINE gear_real_t gpc_row(gear_gpc_t *g, unsigned i, gear_real_t e, gear_real_t dy,
                                              gear_real_t da)
{
    const gear_real_t *k = g->k[i];
    gear_real_t *st = g->st[i];
    const unsigned ns = (unsigned)g->nlag - 1U;
    const gear_real_t du = k[0] * e + k[1] * dy + k[2] * da + st[0]; /* st[0] = 0 when ns = 0 */
    if (ns == 1U) {
        st[0] = k[3] * dy + k[4] * da; /* the default model's one state: no loop */
    } else {
        const gear_real_t *kj = &k[3];
        for (unsigned j = 0U; j < ns; j++, kj += 2) {
            st[j] = kj[0] * dy + kj[1] * da + st[j + 1U]; /* st[ns] = 0: the sentinel */
        }
    }
    return du;
}
#endif

static GEAR_ALWAYS_INLINE gear_real_t gpc_clamp(gear_real_t v, gear_real_t lim)
{
    return (v > lim) ? lim : ((v < -lim) ? -lim : v);
}

/* Clamp v to [-lim, lim] and return GEAR_STEP_FLAG_SATURATED in *flags when it was clipped
 * (the flag falls out of the clamp's own comparisons). */
static GEAR_ALWAYS_INLINE gear_real_t gear_clamp_flag(gear_real_t v, gear_real_t lim, uint16_t *flags)
{
    if (v > lim) {
        *flags = GEAR_STEP_FLAG_SATURATED;
        return lim;
    }
    if (v < -lim) {
        *flags = GEAR_STEP_FLAG_SATURATED;
        return -lim;
    }
    *flags = 0U;
    return v;
}

#if GEAR_FIXED_POINT
/* v >> sh (arithmetic) for 1 <= sh <= 31 with shc = 32 - sh, from the 32-bit halves: on a
 * 32-bit core this is four instructions where the general 64-bit shift by a variable amount
 * is about ten. Bit-identical to v >> sh (same implementation-defined shifts as gear_num.h). */
static GEAR_ALWAYS_INLINE int64_t gpc_asr_lt32(int64_t v, unsigned sh, unsigned shc)
{
#if !defined(__arm__)
    (void)shc;
    return v >> sh; /* a 64-bit core shifts a 64-bit value in one instruction */
#else
    const uint32_t lo = (uint32_t)v;
    const int32_t hi = (int32_t)(v >> 32);
    const uint32_t qlo = (lo >> sh) | ((uint32_t)hi << shc);
    const int32_t qhi = hi >> sh;
    return (int64_t)(((uint64_t)(uint32_t)qhi << 32) | qlo);
#endif
}
#endif

#if GEAR_FIXED_POINT
/* v >> sh (arithmetic) for any 0 < sh < 64: the 32-bit-halves form where it applies. */
static GEAR_ALWAYS_INLINE int64_t gpc_asr(int64_t v, unsigned sh)
{
#if defined(__arm__)
    if (sh < 32U) {
        return gpc_asr_lt32(v, sh, 32U - sh);
    }
#endif
    return v >> sh;
}
#endif

/* g->fast: primed, unconstrained and max(na, nb + d) = 2 (the paper's model with d <= 1), so
 * gpc_step_fast_inl applies. Kept in step with primed, nc and nlag by every writer of them. */
static GEAR_ALWAYS_INLINE void gpc_update_fast(gear_gpc_t *g)
{
#if GEAR_FIXED_POINT
    const bool shift_ok = (g->shift[0] >= 1U) && (g->shift[0] <= 31U); /* gpc_asr_lt32 */
#else
    const bool shift_ok = true;
#endif
    g->fast = (uint8_t)(((g->primed != 0U) && (g->nc == 0U) && (g->nlag == 2U) && shift_ok) ? 1U : 0U);
}

/* The constrained rest of a step (gear_gpc.c): the other rows, the QP, the clips; leaves its
 * flags and sweep count in g->qp_flags and g->qp_iterations (no pointers to the caller's
 * locals, so the unconstrained path keeps everything in registers). */
gear_real_t gear_gpc_step_qp_(gear_gpc_t *g, gear_real_t du_unc, gear_real_t e, gear_real_t dy, gear_real_t da,
                              gear_real_t u_applied);

/* One GPC step (gear_gpc_step's contract); *flags gets GEAR_STEP_FLAG_*, *iterations the QP
 * sweeps, *du_unc the unconstrained first move. */
static GEAR_ALWAYS_INLINE gear_real_t gpc_step_inl(gear_gpc_t *g, gear_real_t x, gear_real_t y, gear_real_t w,
                                                   gear_real_t u_applied, uint16_t *flags, uint16_t *iterations,
                                                   gear_real_t *du_unc)
{
    if (g->primed == 0U) {
        /* First step after reset: no history; start from the applied u (bumpless). */
        g->y_prev = y;
        g->u_prev = u_applied;
        g->primed = 1U;
        gpc_update_fast(g);
    }
#if GEAR_FIXED_POINT
    const int32_t xg = gear_sat32(((int64_t)g->x_gain * x + ((int64_t)1 << (GEAR_Q_SIG - 1))) >> GEAR_Q_SIG);
    const int32_t e = gear_sub_sat(gear_sub_sat(w, y), xg);
    const int32_t dy = gear_sub_sat(y, g->y_prev);
    const int32_t da = gear_sub_sat(u_applied, g->u_prev);
#else
    const gear_real_t e = w - g->x_gain * x - y;
    const gear_real_t dy = y - g->y_prev;
    const gear_real_t da = u_applied - g->u_prev;
#endif
    g->y_prev = y;
    g->u_prev = u_applied;
    const gear_real_t du = gpc_row(g, 0U, e, dy, da);
    *du_unc = du;
    if (g->nc != 0U) {
        const gear_real_t uq = gear_gpc_step_qp_(g, du, e, dy, da, u_applied);
        *flags = g->qp_flags;
        *iterations = g->qp_iterations;
        return uq;
    }
    /* the short path: the unconstrained law and the output clip */
#if GEAR_FIXED_POINT
    const int32_t uu = gear_add_sat(u_applied, du);
#else
    const gear_real_t uu = u_applied + du;
#endif
    const gear_real_t uc = gpc_clamp(uu, g->u_max);
    *flags = (uint16_t)(((uc > uu) || (uc < uu)) ? GEAR_STEP_FLAG_SATURATED : 0U);
    *iterations = 0U;
    return uc;
}

/* gpc_step_inl for g->fast != 0, with its tests and loops resolved: the unconstrained law of
 * one row with one transposed-form state, and the output clip. The same arithmetic, in the same
 * order, as the general path, so both give identical results. */
static GEAR_ALWAYS_INLINE gear_real_t gpc_step_fast_inl(gear_gpc_t *g, gear_real_t x, gear_real_t y,
                                                        gear_real_t w, gear_real_t u_applied, uint16_t *flags)
{
    const gear_real_t *k = g->k[0];
#if GEAR_FIXED_POINT
    const int32_t xg = gear_sat32(((int64_t)g->x_gain * x + ((int64_t)1 << (GEAR_Q_SIG - 1))) >> GEAR_Q_SIG);
    const int32_t e = gear_sub_sat(gear_sub_sat(w, y), xg);
    const int32_t dy = gear_sub_sat(y, g->y_prev);
    const int32_t da = gear_sub_sat(u_applied, g->u_prev);
    const unsigned sh = g->shift[0]; /* 1..31 (gpc_update_fast) */
    const unsigned shc = g->shc0;
    const int64_t half = (int64_t)g->half0;
    const int64_t acc = half + (int64_t)k[0] * e + (int64_t)k[1] * dy + (int64_t)k[2] * da;
    const int32_t du = gear_sat32(gpc_asr_lt32(acc, sh, shc) + g->st[0][0]);
    g->st[0][0] = gear_sat32(gpc_asr_lt32(half + (int64_t)k[3] * dy + (int64_t)k[4] * da, sh, shc));
    const int32_t uu = gear_add_sat(u_applied, du);
#else
    const gear_real_t e = w - g->x_gain * x - y;
    const gear_real_t dy = y - g->y_prev;
    const gear_real_t da = u_applied - g->u_prev;
    const gear_real_t du = k[0] * e + k[1] * dy + k[2] * da + g->st[0][0];
    g->st[0][0] = k[3] * dy + k[4] * da;
    const gear_real_t uu = u_applied + du;
#endif
    g->y_prev = y;
    g->u_prev = u_applied;
    return gear_clamp_flag(uu, g->u_max, flags);
}

/* ---------------------------------------------------------------- SMC */

#if GEAR_FIXED_POINT
#define GEAR_SMC_Q1 ((int64_t)1 << GEAR_Q_SIG)

/* v / 2^sh rounded to nearest, ties up (gear_rshift_round_hu with a constant shift). */
#define GEAR_RSH(v, sh) (((v) + ((int64_t)1 << ((sh) - 1))) >> (sh))

/* Switching function of v = s/phi in Q27 (|v| may exceed 1); result in [-1, 1] (Q27). */
static inline int32_t smc_switch_other(gear_smc_law_t law, int64_t v)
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
    const int64_t half = den / 2;
    return (int32_t)((num >= 0) ? (num + half) / den : (num - half) / den);
}

static GEAR_ALWAYS_INLINE gear_real_t smc_step_inl(const gear_smc_t *s, gear_real_t x, gear_real_t y,
                                                   uint16_t *flags)
{
    /* u = c_y*y - k*sw + (k3*x)*(x^2 - 1), summed in Q54 and rounded once. |x| is clamped to 6
     * (beyond the CAN frame's 5.24) so that x^2 - 1 < 35 fits int32 in Q24 (< 2^29.2; its
     * rounding, 3e-8 relative to k3*x <= 6, is far below the 1e-5 torque LSB) and k3*x < 6 in
     * Q27 (< 2^29.6). Terms in Q54: |c_y*y| < 10*16*2^54 = 2^61.3, |k*sw| <= 10*2^54 = 2^57.3,
     * |(k3*x)*(x^2 - 1)| * 2^3 < 6*35*2^54 = 2^61.7: the sum stays below 2^63. */
    const int32_t xc = gear_clamp_sym32(x, (int32_t)(6 * GEAR_SMC_Q1));
    const int32_t x2m1 = (int32_t)(GEAR_RSH((int64_t)xc * xc, 30) - ((int64_t)1 << 24)); /* Q24 */
    const int32_t k3x = (int32_t)GEAR_RSH((int64_t)s->k3 * xc, GEAR_Q_SIG);              /* Q27 */
    const int32_t sv = gear_sat32((int64_t)y + GEAR_RSH((int64_t)s->lambda * x, GEAR_Q_SIG));
    const int64_t v = GEAR_RSH((int64_t)sv * s->inv_phi, 20); /* Q27, |v| < 2^38 */
    int32_t sw;
    if (s->law == GEAR_SMC_SAT) {
        sw = (int32_t)((v > GEAR_SMC_Q1) ? GEAR_SMC_Q1 : ((v < -GEAR_SMC_Q1) ? -GEAR_SMC_Q1 : v));
    } else {
        sw = smc_switch_other(s->law, v);
    }
    const int64_t acc = (int64_t)s->c_y * y - (int64_t)s->k * sw + (int64_t)k3x * x2m1 * 8;
    const int32_t u = gear_sat32(GEAR_RSH(acc, GEAR_Q_SIG));
    return gear_clamp_flag(u, s->u_max, flags);
}

#else /* floating point */

static inline gear_real_t smc_switch_other(gear_smc_law_t law, gear_real_t v)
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

static GEAR_ALWAYS_INLINE gear_real_t smc_step_inl(const gear_smc_t *s, gear_real_t x, gear_real_t y,
                                                   uint16_t *flags)
{
    const gear_real_t one = (gear_real_t)1;
    const gear_real_t v = (y + s->lambda * x) * s->inv_phi;
    gear_real_t sw;
    if (s->law == GEAR_SMC_SAT) {
        sw = (v > one) ? one : ((v < -one) ? -one : v);
    } else {
        sw = smc_switch_other(s->law, v);
    }
    /* c_y*y - k3*x + k3*x^3 - k*sw, with k3*x^3 - k3*x = (k3*x)*(x*x - 1): two products fewer */
    const gear_real_t u = s->c_y * y - s->k * sw + (s->k3 * x) * (x * x - one);
    return gear_clamp_flag(u, s->u_max, flags); /* NaN is caught by gear_ctrl_step first */
}

#endif /* GEAR_FIXED_POINT */

#endif /* GEAR_STEP_INL_H */
