/*
 * gear_num.h: the numeric layer of the control core (one compile-time switch).
 *
 *   GEAR_FIXED_POINT = 0 (default): gear_real_t is float (single precision, for FPU targets);
 *                                    with GEAR_REAL_DOUBLE = 1 it is double (host reference only).
 *   GEAR_FIXED_POINT = 1:           gear_real_t is int32_t in Q4.27 (GEAR_Q_SIG = 27): range
 *                                    [-16, 16), LSB 2^-27 = 7.45e-9. No floating point is
 *                                    used in any step function; init/design may use double.
 *
 * Q formats (fixed build) and why they cannot overflow:
 *   signals x, y, w, u, du (Q4.27): on the chaotic attractor |x| < 2 and |y| < 0.5 (checked in
 *     tests/test_core_closed_loop.py); the CAN frames carry at most +-5.24288 (20-bit, 1e-5) and
 *     the torque frame +-4, so the format has a factor 3 of headroom over the frames' range and
 *     8 over the attractor. Why 27 fraction bits and not 24: the GPC's y-difference gains are
 *     large (sum |kdy| ~ 387 with the defaults, see gear_gpc.h), so the rounding of a CAN count
 *     (1e-5, not a dyadic number) to the format reaches the torque as 387 * LSB/2 * 2; at Q7.24
 *     that is 2.3e-5 > one torque LSB (1e-5), at Q4.27 2.9e-6. Every sum and product is formed
 *     in int64 and saturated back with gear_sat32() - never wrapped.
 *   GPC law (gear_step_inl.h): direct form, gains as int32 mantissas below 2^28 with a per-row
 *     shift chosen at init, signals int32: each product < 2^59, the 2 + na + nb + d <= 13
 *     products of a row and the rounding term < 2^62.8; rounded once per move.
 *   QP (gear_gpc.c): every stored QP quantity is clamped to +-2^30 (a clamp flags the step
 *     GEAR_FLAG_QP_CAPPED), matrix mantissas are below 2^30 by the shifts init chooses, so a
 *     product is below 2^60 and a dot product of at most GEAR_GPC_NU_MAX = 8 terms below 2^63.
 *   SMC (gear_step_inl.h): 1/phi in Q11.20, |x| clamped to 6, terms summed in Q54 (< 2^62.6).
 *
 * Conversions to and from the CAN raw counts (1e-5 per count, int32) are integer-only in the
 * fixed build, so the application layer needs no floating point there.
 */
#ifndef GEAR_NUM_H
#define GEAR_NUM_H

#include <float.h>
#include <stdbool.h>
#include <stdint.h>

#include "gear_limits.h"

#ifndef GEAR_FIXED_POINT
#define GEAR_FIXED_POINT 0
#endif
#ifndef GEAR_REAL_DOUBLE
#define GEAR_REAL_DOUBLE 0
#endif
#if (GEAR_FIXED_POINT != 0) && (GEAR_FIXED_POINT != 1)
#error "GEAR_FIXED_POINT must be 0 or 1"
#endif
#if (GEAR_REAL_DOUBLE != 0) && (GEAR_REAL_DOUBLE != 1)
#error "GEAR_REAL_DOUBLE must be 0 or 1"
#endif
#if GEAR_FIXED_POINT && GEAR_REAL_DOUBLE
#error "GEAR_REAL_DOUBLE applies to the floating-point build only"
#endif

#ifdef __cplusplus
extern "C" {
#endif

/* Preconditions of the step functions (non-NULL pointers): checked in debug builds only
 * (NDEBUG unset), as in libcanard; release builds trust the caller. */
#ifdef NDEBUG
#define GEAR_ASSERT(x) ((void)0)
#else
#include <assert.h>
#define GEAR_ASSERT(x) assert(x)
#endif

/* Floating-point contraction, chosen explicitly: the core is compiled with -std=c11 (no implicit
 * contraction), and every multiply-add that should be fused is written GEAR_FMA(a, b, c) =
 * a*b + c rounded once. On the Cortex-M4F it is one VFMA.F32; on the host a call of the
 * correctly rounded fmaf/fma of libm. So host and target give the same bits. */
#if !GEAR_FIXED_POINT
#include <math.h>
#if GEAR_REAL_DOUBLE
#define GEAR_FMA(a, b, c) fma((a), (b), (c))
#else
#define GEAR_FMA(a, b, c) fmaf((a), (b), (c))
#endif
#endif

/* Error codes: functions return 0 or the NEGATED value of one of these (e.g. -GEAR_EINVAL). */
typedef enum {
    GEAR_OK = 0,
    GEAR_EINVAL = 1,     /* argument or configuration out of range (state untouched) */
    GEAR_ESINGULAR = 2,  /* the design's matrix is singular / ill-conditioned */
    GEAR_ENONFINITE = 3, /* a non-finite input was rejected; the last good output is held */
    GEAR_ERANGE = 4      /* a designed gain does not fit the fixed-point format */
} gear_err_t;

/* Which configuration parameter init refuses, and its allowed range: filled by
 * gear_ctrl_cfg_check() (gear_ctrl.h) so that a port can print it. */
typedef struct {
    const char *param; /* e.g. "gpc.lambda" (the field of gear_ctrl_cfg_t); NULL when accepted */
    double value;      /* the value given (for a count: the count) */
    double min, max;   /* the allowed range, inclusive, given the other parameters */
    const char *why;   /* one line: what the range protects */
    int code;          /* the code init returns for it: -GEAR_EINVAL, -GEAR_ERANGE, ... */
} gear_cfg_issue_t;

/* One CAN count of x, y, w and u is 1e-5 physical units (the signals' scale in can_dbc/gear.dbc). */
#define GEAR_RAW_PER_UNIT 100000

#if GEAR_FIXED_POINT
typedef int32_t gear_real_t; /* Q4.27 */
#define GEAR_Q_SIG 27
#define GEAR_REAL_MAX INT32_MAX
#define GEAR_REAL_MIN INT32_MIN
#else
#if GEAR_REAL_DOUBLE
typedef double gear_real_t;
#else
typedef float gear_real_t;
#endif
#endif

/* ---- saturating integer helpers (used by the fixed build; valid in both) ---- */

/* int64 -> int32, clamped. */
static inline int32_t gear_sat32(int64_t v)
{
    if (v > (int64_t)INT32_MAX) {
        return INT32_MAX;
    }
    if (v < (int64_t)INT32_MIN) {
        return INT32_MIN;
    }
    return (int32_t)v;
}

/* v / 2^sh rounded to nearest, ties away from zero; no right shift of a negative value.
 * Precondition: 0 < sh < 63, |v| < 2^62. */
static inline int64_t gear_rshift_round(int64_t v, unsigned sh)
{
    const uint64_t half = (uint64_t)1 << (sh - 1U);
    if (v >= 0) {
        return (int64_t)(((uint64_t)v + half) >> sh);
    }
    return -(int64_t)(((uint64_t)(-v) + half) >> sh);
}

/* v / 2^sh rounded to nearest, ties up (towards +inf), branch-free for hot loops:
 * floor((v + 2^(sh-1)) / 2^sh). Uses the arithmetic right shift of a negative int64 that GCC and
 * Clang define (C11 6.5.7p5: implementation-defined, checked below), which is one instruction
 * pair on Cortex-M and x86; the earlier 2^62-bias form gave the same result with two more
 * 64-bit additions. Precondition: 0 < sh < 63, |v| < 2^62. */
#ifndef __cplusplus
_Static_assert((((int64_t)-5) >> 1) == (int64_t)-3, "the core needs an arithmetic right shift of int64");
_Static_assert((((int32_t)-5) >> 1) == (int32_t)-3, "the core needs an arithmetic right shift of int32");
#endif
static inline int64_t gear_rshift_round_hu(int64_t v, unsigned sh)
{
    return (v + ((int64_t)1 << (sh - 1U))) >> sh;
}

/* Saturating add and subtract of two int32 values. On a core with the DSP extension
 * (Cortex-M4) these are the single QADD / QSUB instructions (ACLE), with the same results. */
#if defined(__ARM_FEATURE_DSP) && (__ARM_FEATURE_DSP == 1)
#include <arm_acle.h>
static inline int32_t gear_add_sat(int32_t a, int32_t b) { return __qadd(a, b); }
static inline int32_t gear_sub_sat(int32_t a, int32_t b) { return __qsub(a, b); }
#elif defined(__ARM_ARCH_6M__) && defined(__GNUC__)
/* ARMv6-M (Cortex-M0): the 32-bit sum and a branch on its overflow flag, the saturated value
 * formed only on overflow: two instructions on the hot path, where GCC's int64 form takes about
 * twelve and __builtin_sub_overflow about eight plus register moves. Same results. (Inline
 * assembly for Thumb-1 is assembled in divided syntax unless it says otherwise.) */
static inline int32_t gear_add_sat(int32_t a, int32_t b)
{
    int32_t r;
    int32_t t;
    __asm__(".syntax unified\n\t"
            "adds %[r], %[a], %[b]\n\t"
            "bvc 1f\n\t"
            "asrs %[r], %[b], #31\n\t" /* overflow: b < 0 -> INT32_MIN, else INT32_MAX */
            "movs %[t], #0\n\t"
            "mvns %[t], %[t]\n\t"
            "lsrs %[t], %[t], #1\n\t"
            "eors %[r], %[t]\n"
            "1:\n\t"
            ".syntax divided"
            : [r] "=&l"(r), [t] "=&l"(t)
            : [a] "l"(a), [b] "l"(b)
            : "cc");
    return r;
}
static inline int32_t gear_sub_sat(int32_t a, int32_t b)
{
    int32_t r;
    int32_t t;
    __asm__(".syntax unified\n\t"
            "subs %[r], %[a], %[b]\n\t"
            "bvc 1f\n\t"
            "asrs %[r], %[b], #31\n\t" /* overflow: b < 0 -> INT32_MAX, else INT32_MIN */
            "movs %[t], #1\n\t"
            "lsls %[t], %[t], #31\n\t"
            "eors %[r], %[t]\n"
            "1:\n\t"
            ".syntax divided"
            : [r] "=&l"(r), [t] "=&l"(t)
            : [a] "l"(a), [b] "l"(b)
            : "cc");
    return r;
}
#elif defined(__GNUC__)
/* Elsewhere (the host) the 32-bit sum and its overflow test. Same results. */
static inline int32_t gear_add_sat(int32_t a, int32_t b)
{
    int32_t r;
    if (__builtin_add_overflow(a, b, &r)) {
        return (b < 0) ? INT32_MIN : INT32_MAX;
    }
    return r;
}
static inline int32_t gear_sub_sat(int32_t a, int32_t b)
{
    int32_t r;
    if (__builtin_sub_overflow(a, b, &r)) {
        return (b < 0) ? INT32_MAX : INT32_MIN;
    }
    return r;
}
#else
static inline int32_t gear_add_sat(int32_t a, int32_t b) { return gear_sat32((int64_t)a + (int64_t)b); }
static inline int32_t gear_sub_sat(int32_t a, int32_t b) { return gear_sat32((int64_t)a - (int64_t)b); }
#endif

/* The exact 32 x 32 -> 64-bit signed product. ARMv6-M (Cortex-M0) has no long multiply, and GCC
 * turns (int64_t)a * b into a call of the 64 x 64 helper __aeabi_lmul there; this inline form
 * multiplies the 16-bit halves with four MULS instead. Same result bit for bit everywhere. */
#if defined(__ARM_ARCH_6M__) && defined(__GNUC__)
/* In assembly (the carries chained as in gear_mla64 below): 17 instructions and five low
 * registers, where GCC's code for the C form is about 25 with two high-register moves. */
static inline int64_t gear_mul64(int32_t a, int32_t b)
{
    uint32_t ua = (uint32_t)a;
    uint32_t ub = (uint32_t)b;
    uint32_t lo;
    uint32_t hi;
    uint32_t t1;
    __asm__(".syntax unified\n\t"
            "uxth %[lo], %[a]\n\t"   /* al */
            "asrs %[a], %[a], #16\n\t" /* ah */
            "uxth %[t1], %[b]\n\t"     /* bl */
            "asrs %[b], %[b], #16\n\t" /* bh */
            "mov %[hi], %[a]\n\t"
            "muls %[hi], %[b]\n\t"  /* ah bh */
            "muls %[a], %[t1]\n\t"  /* ah bl */
            "muls %[b], %[lo]\n\t"  /* al bh */
            "muls %[lo], %[t1]\n\t" /* al bl, unsigned */
            "lsls %[t1], %[a], #16\n\t"
            "asrs %[a], %[a], #16\n\t"
            "adds %[lo], %[t1]\n\t"
            "adcs %[hi], %[a]\n\t"
            "lsls %[t1], %[b], #16\n\t"
            "asrs %[b], %[b], #16\n\t"
            "adds %[lo], %[t1]\n\t"
            "adcs %[hi], %[b]\n\t"
            ".syntax divided"
            : [lo] "=&l"(lo), [hi] "=&l"(hi), [a] "+l"(ua), [b] "+l"(ub), [t1] "=&l"(t1)
            :
            : "cc");
    return (int64_t)(((uint64_t)hi << 32) | lo);
}

/* a * a, exactly: ah^2 2^32 + (al ah) 2^17 + al^2, three MULS and 10 instructions. */
static inline int64_t gear_sqr64(int32_t a)
{
    uint32_t ua = (uint32_t)a;
    uint32_t lo;
    uint32_t t0;
    uint32_t t1;
    __asm__(".syntax unified\n\t"
            "uxth %[t0], %[a]\n\t"     /* al */
            "asrs %[a], %[a], #16\n\t" /* ah */
            "mov %[lo], %[t0]\n\t"
            "muls %[lo], %[t0]\n\t" /* al al, unsigned, < 2^32 */
            "muls %[t0], %[a]\n\t"  /* al ah, |.| < 2^31 */
            "muls %[a], %[a]\n\t"   /* ah ah */
            "lsls %[t1], %[t0], #17\n\t"
            "asrs %[t0], %[t0], #15\n\t"
            "adds %[lo], %[t1]\n\t"
            "adcs %[a], %[t0]\n\t"
            ".syntax divided"
            : [lo] "=&l"(lo), [a] "+l"(ua), [t0] "=&l"(t0), [t1] "=&l"(t1)
            :
            : "cc");
    return (int64_t)(((uint64_t)ua << 32) | lo);
}

#else
static inline int64_t gear_mul64(int32_t a, int32_t b) { return (int64_t)a * (int64_t)b; }
static inline int64_t gear_sqr64(int32_t a) { return (int64_t)a * (int64_t)a; }
#endif

#if defined(__ARM_ARCH_6M__)
/* The exact 32 x 32 -> 64-bit unsigned product from the 16-bit halves (four MULS). */
static inline uint64_t gear_umul64(uint32_t a, uint32_t b)
{
    const uint32_t al = a & 0xFFFFU;
    const uint32_t bl = b & 0xFFFFU;
    const uint32_t ah = a >> 16;
    const uint32_t bh = b >> 16;
    const uint32_t m1 = ah * bl;
    const uint32_t m2 = al * bh;
    uint32_t lo = al * bl;
    uint32_t hi = ah * bh;
    uint32_t t = m1 << 16;
    lo += t;
    hi += (m1 >> 16) + (uint32_t)(lo < t);
    t = m2 << 16;
    lo += t;
    hi += (m2 >> 16) + (uint32_t)(lo < t);
    return ((uint64_t)hi << 32) | lo;
}
#else
static inline uint64_t gear_umul64(uint32_t a, uint32_t b) { return (uint64_t)a * (uint64_t)b; }
#endif

/* acc + a * b, exactly (the caller bounds the sum). On ARMv6-M, whose MULS gives only the low
 * 32 bits, GCC's code for the 64-bit form moves every partial product through the high
 * registers (about 35 instructions per product, measured in the QEMU self-test); this is the
 * same four 16 x 16 multiplies with the carries chained into acc directly: 19 instructions and
 * seven low registers. Bit-identical to acc + (int64_t)a * b (tests/test_arm_qemu.py compares
 * the Cortex-M0 image with the host bit for bit). */
static inline int64_t gear_mla64(int64_t acc, int32_t a, int32_t b)
{
#if defined(__ARM_ARCH_6M__) && defined(__GNUC__)
    uint32_t lo = (uint32_t)acc;
    uint32_t hi = (uint32_t)((uint64_t)acc >> 32);
    uint32_t ua = (uint32_t)a;
    uint32_t ub = (uint32_t)b;
    uint32_t t0;
    uint32_t t1;
    uint32_t t2;
    /* GCC assumes divided syntax for Thumb-1 inline assembly (-masm-syntax-unified is off): the
     * block switches to unified syntax and back. */
    __asm__(".syntax unified\n\t"
            "uxth %[t0], %[a]\n\t"   /* al */
            "asrs %[a], %[a], #16\n\t" /* ah */
            "uxth %[t1], %[b]\n\t"     /* bl */
            "asrs %[b], %[b], #16\n\t" /* bh */
            "mov %[t2], %[a]\n\t"
            "muls %[t2], %[b]\n\t" /* ah bh */
            "muls %[a], %[t1]\n\t" /* ah bl */
            "muls %[b], %[t0]\n\t" /* al bh */
            "muls %[t0], %[t1]\n\t" /* al bl, unsigned */
            "adds %[lo], %[t0]\n\t"
            "adcs %[hi], %[t2]\n\t"
            "lsls %[t1], %[a], #16\n\t"
            "asrs %[a], %[a], #16\n\t"
            "adds %[lo], %[t1]\n\t"
            "adcs %[hi], %[a]\n\t"
            "lsls %[t1], %[b], #16\n\t"
            "asrs %[b], %[b], #16\n\t"
            "adds %[lo], %[t1]\n\t"
            "adcs %[hi], %[b]\n\t"
            ".syntax divided"
            : [lo] "+l"(lo), [hi] "+l"(hi), [a] "+l"(ua), [b] "+l"(ub), [t0] "=&l"(t0), [t1] "=&l"(t1), [t2] "=&l"(t2)
            :
            : "cc");
    return (int64_t)(((uint64_t)hi << 32) | lo);
#else
    return acc + (int64_t)a * (int64_t)b;
#endif
}

/* v / 2^sh rounded (ties up) as an int32, for 1 <= sh <= 31 and a result that fits int32
 * (the caller's bound): from the 32-bit halves, so that GCC knows the result is a 32-bit value
 * (a product of it is then one SMULL, not a 64 x 64 multiply). Bit-identical to
 * (int32_t)((v + 2^(sh-1)) >> sh). */
static inline int32_t gear_rsh_to32(int64_t v, unsigned sh)
{
    const uint64_t r = (uint64_t)v + ((uint64_t)1 << (sh - 1U));
    return (int32_t)(((uint32_t)r >> sh) | ((uint32_t)(r >> 32) << (32U - sh)));
}

/* (a * b) / 2^sh, rounded and saturated: a product of two Q numbers back to a Q format. */
static inline int32_t gear_mul_q(int32_t a, int32_t b, unsigned sh)
{
    return gear_sat32(gear_rshift_round((int64_t)a * (int64_t)b, sh));
}

/* Clamp v to [-lim, lim] (lim >= 0). */
static inline int32_t gear_clamp_sym32(int32_t v, int32_t lim)
{
    if (v > lim) {
        return lim;
    }
    if (v < -lim) {
        return -lim;
    }
    return v;
}

/* ---- conversions between CAN raw counts (1e-5 per count) and gear_real_t ---- */

#if GEAR_FIXED_POINT
/* raw * 2^27 / 1e5, rounded to nearest (ties away from zero); exact in int64 for any int32 raw,
 * saturated to the Q4.27 range (|raw| >= 1,600,000 counts = 16 units). Integer only. */
static inline gear_real_t gear_num_from_raw(int32_t raw)
{
    const int64_t num = (int64_t)raw * ((int64_t)1 << GEAR_Q_SIG);
    /* the magnitude divided unsigned (one libgcc helper on ARMv6-M), the sign put back */
    const uint64_t mag = (uint64_t)((num >= 0) ? num : -num) + (uint64_t)(GEAR_RAW_PER_UNIT / 2);
    const int64_t qm = (int64_t)(mag / (uint64_t)GEAR_RAW_PER_UNIT);
    const int64_t q = (num >= 0) ? qm : -qm;
    return gear_sat32(q);
}

/* q * 1e5 / 2^27, rounded to nearest (ties away from zero). Cannot overflow: |result| <= 1.6e6.
 * Integer only. */
static inline int32_t gear_num_to_raw(gear_real_t v)
{
    return (int32_t)gear_rshift_round((int64_t)v * GEAR_RAW_PER_UNIT, GEAR_Q_SIG);
}

/* Always true in the fixed build: every bit pattern is a valid Q4.27 number. */
static inline bool gear_num_is_finite(gear_real_t v)
{
    (void)v;
    return true;
}

/* Host/init helpers (floating point: not for the step path). Saturating, NaN -> 0, +-Inf -> the format limits.
 * On ARMv6-M one out-of-line copy (gear_ctrl.c; soft double is long code there, and the image
 * must fit 32 KiB), elsewhere inline. */
#if defined(__ARM_ARCH_6M__)
gear_real_t gear_num_from_double(double v);
#define GEAR_NUM_FROM_DOUBLE_BODY 0
#else
#define GEAR_NUM_FROM_DOUBLE_BODY 1
#endif
#if GEAR_NUM_FROM_DOUBLE_BODY || defined(GEAR_NUM_DEFINE_FROM_DOUBLE)
#if GEAR_NUM_FROM_DOUBLE_BODY
static inline
#endif
gear_real_t gear_num_from_double(double v)
{
    const double s = v * (double)((int64_t)1 << GEAR_Q_SIG);
    if (!(s >= -1e300 && s <= 1e300)) { /* NaN or +-Inf */
        return (s > 0.0) ? INT32_MAX : ((s < 0.0) ? INT32_MIN : 0);
    }
    if (s >= 2147483647.0) {
        return INT32_MAX;
    }
    if (s <= -2147483648.0) {
        return INT32_MIN;
    }
    return (int32_t)((s >= 0.0) ? (s + 0.5) : (s - 0.5));
}
#endif

static inline double gear_num_to_double(gear_real_t v) { return (double)v / (double)((int64_t)1 << GEAR_Q_SIG); }

#else /* floating point */

#if GEAR_REAL_DOUBLE
#define GEAR_REAL_HUGE DBL_MAX
#else
#define GEAR_REAL_HUGE FLT_MAX
#endif

/* False for NaN and +-Inf (comparisons with NaN are false). */
static inline bool gear_num_is_finite(gear_real_t v) { return (v >= -GEAR_REAL_HUGE) && (v <= GEAR_REAL_HUGE); }

static inline gear_real_t gear_num_from_raw(int32_t raw)
{
    return (gear_real_t)raw / (gear_real_t)GEAR_RAW_PER_UNIT;
}

/* Rounded to nearest (ties away from zero), saturated to int32; NaN -> 0, +-Inf -> limits. */
static inline int32_t gear_num_to_raw(gear_real_t v)
{
    const gear_real_t s = v * (gear_real_t)GEAR_RAW_PER_UNIT;
    if (!gear_num_is_finite(s)) {
        return (s > (gear_real_t)0) ? INT32_MAX : ((s < (gear_real_t)0) ? INT32_MIN : 0);
    }
    if (s >= (gear_real_t)2147483520.0) { /* largest float below 2^31 */
        return INT32_MAX;
    }
    if (s <= (gear_real_t)-2147483648.0) {
        return INT32_MIN;
    }
    return (int32_t)((s >= (gear_real_t)0) ? (s + (gear_real_t)0.5) : (s - (gear_real_t)0.5));
}

static inline gear_real_t gear_num_from_double(double v) { return (gear_real_t)v; }
static inline double gear_num_to_double(gear_real_t v) { return (double)v; }

#endif /* GEAR_FIXED_POINT */

#ifdef __cplusplus
}
#endif

#endif /* GEAR_NUM_H */
