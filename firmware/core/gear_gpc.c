/* gear_gpc.c: GPC design (double, init only) and step (float or fixed). See gear_gpc.h. */
#include "gear_gpc.h"

#include "gear_step_inl.h"

#include <stddef.h>
#include <string.h>

#define RANGE_MAX 1e6 /* magnitude limit for model coefficients and weights */

/* The Cortex-M0 application image must fit 32 KiB of flash: there the init-time code (soft
 * double) is compiled for size, and the QP's helpers stay functions instead of being inlined
 * at each call site (the 64-bit products are long sequences on ARMv6-M). Elsewhere GCC decides. */
#if defined(__ARM_ARCH_6M__) && defined(__GNUC__)
#define GPC_INIT_FN __attribute__((optimize("Os")))
#define QP_FN __attribute__((noinline, optimize("Os")))
#else
#define GPC_INIT_FN
#define QP_FN
#endif


#if defined(__ARM_ARCH_6M__) && defined(__GNUC__) && !defined(__clang__) && !defined(GEAR_LIBGCC_DOUBLE)
/* Flash, Cortex-M0 only: ARMv6-M's libgcc implements the double subtraction the init code uses
 * as a separate 1.8 KB copy of its addition. a - b is exactly a + (-b) in IEEE 754 (the same
 * rounding; the sign of an exact zero is + in both for round to nearest), and -b flips the sign
 * bit, so this definition of the run-time ABI's helper (RTABI 4.1.2), linked before libgcc's,
 * gives the same bits in 40 bytes. -DGEAR_LIBGCC_DOUBLE keeps libgcc's (this helper and the
 * comparisons below). */
extern double __aeabi_dadd(double a, double b);
double __aeabi_dsub(double a, double b);
double __aeabi_dsub(double a, double b) { return __aeabi_dadd(a, -b); }

/* Likewise the comparisons of the init code: libgcc's are a 460-byte pair (__ltdf2, __gedf2)
 * behind the ABI's boolean helpers. IEEE 754 order from the bits: NaN (magnitude above
 * infinity's) is unordered, +0 == -0, otherwise the sign-magnitude bits mapped to an unsigned
 * key (negative: all bits flipped; positive: the sign bit set) are in the order of the values.
 * The five helpers GCC calls (RTABI 4.1.2, table 5) are all defined here, so libgcc's member
 * that holds them (_arm_cmpdf2.o, with __aeabi_cdcmp*) is never linked beside them. */
__attribute__((noinline, optimize("Os"))) static int gear_dcmp(double a, double b)
{
    uint64_t x = 0U;
    uint64_t y = 0U;
    memcpy(&x, &a, sizeof x);
    memcpy(&y, &b, sizeof y);
    const uint64_t inf2 = 0xFFE0000000000000ULL; /* infinity's bits shifted left by one */
    if (((x << 1) > inf2) || ((y << 1) > inf2)) {
        return 2;
    }
    if (((x | y) << 1) == 0U) {
        return 0;
    }
    /* all ones for a negative value (0 - 1), else 0: no shift of a signed value */
    x ^= (0U - (x >> 63)) | 0x8000000000000000ULL;
    y ^= (0U - (y >> 63)) | 0x8000000000000000ULL;
    return (x < y) ? -1 : ((x > y) ? 1 : 0);
}
int __aeabi_dcmpeq(double a, double b);
int __aeabi_dcmplt(double a, double b);
int __aeabi_dcmple(double a, double b);
int __aeabi_dcmpge(double a, double b);
int __aeabi_dcmpgt(double a, double b);
int __aeabi_dcmpeq(double a, double b) { return gear_dcmp(a, b) == 0; }
int __aeabi_dcmplt(double a, double b) { return gear_dcmp(a, b) == -1; }
int __aeabi_dcmple(double a, double b) { return (unsigned)(gear_dcmp(a, b) + 1) <= 1U; }
int __aeabi_dcmpge(double a, double b) { return (unsigned)gear_dcmp(a, b) <= 1U; }
int __aeabi_dcmpgt(double a, double b) { return gear_dcmp(a, b) == 1; }
#endif

static bool gpc_in(double v, double lo, double hi) { return (v >= lo) && (v <= hi); }

static double gpc_abs(double v) { return (v < 0.0) ? -v : v; }

/* Newton square root for v > 0 (init only; keeps the core free of libm). */
GPC_INIT_FN static double gpc_sqrt(double v)
{
    double r = (v > 1.0) ? v : 1.0;
    for (unsigned i = 0U; i < 200U; i++) {
        const double n = 0.5 * (r + v / r);
        if (gpc_abs(n - r) <= 1e-17 * n) {
            r = n;
            break;
        }
        r = n;
    }
    return r;
}

GPC_INIT_FN void gear_gpc_default_cfg(gear_gpc_cfg_t *cfg)
{
    if (cfg == NULL) {
        return;
    }
    memset(cfg, 0, sizeof(*cfg));
    cfg->na = 2U;
    cfg->nb = 1U;
    /* Exact zero-order hold of eq. (27) at Ts = 0.01 (DEVELOPERS.md errata of eq. 28). */
    cfg->a[0] = 1.0;
    cfg->a[1] = -1.99821827;
    cfg->a[2] = 0.99820162;
    cfg->b[0] = 0.00999103;
    cfg->b[1] = -0.00999103;
    cfg->d = 0U;
    cfg->n1 = 0U;
    cfg->n2 = 20U;
    cfg->nu = 5U;
    /* lambda = 0.1 (the paper's alpha is not given): closed-loop spectral radius 0.86 per sample
     * (linear model, matched d), i.e. a time constant of 0.07 tau, 30x faster than the plant's
     * unstable pole 0.33/tau; peak |u| 0.57 when engaged on the attractor (inside the +-4 frame).
     * Smaller lambda: faster (radius 0.79 at 0.01) but a peak of 1.5..3 and larger gains, i.e.
     * more amplification of the 1e-5 state quantisation; lambda >= 3 would survive a one-sample
     * error in d but slows the loop to radius >= 0.96. With lambda = 0.1, d = 0 against one
     * sample of actuator delay gives radius 1.52 (unstable): d must match the delay (tests). */
    cfg->lambda = 0.1;
    cfg->x_gain = 0.2;
    cfg->u_max = 4.0;
    cfg->du_max = 4.0;
    cfg->constrained = 0U;
    cfg->qp_iter_max = 10U; /* the closed loop needs at most 9 (tests/test_core_qp_oracle.py) */
}

/* Records the first refused parameter in *issue (may be NULL) and returns code. */
GPC_INIT_FN static int gpc_refuse(gear_cfg_issue_t *issue, int code, const char *param, double value, double lo, double hi,
                      const char *why)
{
    if (issue != NULL) {
        issue->param = param;
        issue->value = value;
        issue->min = lo;
        issue->max = hi;
        issue->why = why;
        issue->code = code;
    }
    return code;
}

/* The smallest lambda of the constrained GPC: the QP's dependence threshold (normalised pivot
 * 2^-10, gear_gpc.h) stays 8x below the smallest pivot of any independent working set. */
#define GPC_QP_LAMBDA_MIN 1e-3

/* One range of a configuration parameter: its gear_ctrl_cfg_t field, bounds and what they protect. */
typedef struct {
    const char *param;
    double lo, hi;
    const char *why;
} gpc_range_t;

/* The first value outside its range (NaN is outside every range): 0, or the refusal. A table
 * and one call site instead of one call site per parameter: init code, but it is flash on the
 * Cortex-M0 image. */
GPC_INIT_FN static int gpc_check_ranges(const gpc_range_t *r, const double *v, unsigned n, gear_cfg_issue_t *issue)
{
    for (unsigned i = 0U; i < n; i++) {
        if (!gpc_in(v[i], r[i].lo, r[i].hi)) {
            return gpc_refuse(issue, -GEAR_EINVAL, r[i].param, v[i], r[i].lo, r[i].hi, r[i].why);
        }
    }
    return 0;
}

/* Validates cfg; on success *n1 is the effective first costed prediction. */
GPC_INIT_FN static int gpc_check(const gear_gpc_cfg_t *cfg, unsigned *n1, gear_cfg_issue_t *issue)
{
    const int inv = -GEAR_EINVAL;
    if (cfg == NULL) {
        return gpc_refuse(issue, inv, "gpc", 0.0, 0.0, 0.0, "no configuration");
    }
    static const gpc_range_t model[3] = {{"gpc.na", 1.0, GEAR_GPC_NA_MAX, "degree of A (GEAR_GPC_NA_MAX)"},
                                         {"gpc.nb", 0.0, GEAR_GPC_NB_MAX, "degree of B (GEAR_GPC_NB_MAX)"},
                                         {"gpc.d", 0.0, GEAR_GPC_D_MAX, "model dead time (GEAR_GPC_D_MAX)"}};
    const double vm[3] = {cfg->na, cfg->nb, cfg->d};
    int rc = gpc_check_ranges(model, vm, 3U, issue);
    if (rc != 0) {
        return rc;
    }
    if (!gpc_in(cfg->a[0], 1.0 - 1e-12, 1.0 + 1e-12)) {
        return gpc_refuse(issue, inv, "gpc.a[0]", cfg->a[0], 1.0, 1.0, "A(z^-1) is monic");
    }
    for (unsigned i = 1U; i <= cfg->na; i++) {
        if (!gpc_in(cfg->a[i], -RANGE_MAX, RANGE_MAX)) {
            return gpc_refuse(issue, inv, "gpc.a[i]", cfg->a[i], -RANGE_MAX, RANGE_MAX, "model coefficient");
        }
    }
    double bsum = 0.0;
    for (unsigned i = 0U; i <= cfg->nb; i++) {
        if (!gpc_in(cfg->b[i], -RANGE_MAX, RANGE_MAX)) {
            return gpc_refuse(issue, inv, "gpc.b[i]", cfg->b[i], -RANGE_MAX, RANGE_MAX, "model coefficient");
        }
        bsum += gpc_abs(cfg->b[i]);
    }
    if (!(bsum > 0.0)) {
        return gpc_refuse(issue, inv, "gpc.b", 0.0, 0.0, RANGE_MAX, "B = 0: no control authority");
    }
    const unsigned first = (cfg->n1 == 0U) ? (unsigned)cfg->d + 1U : (unsigned)cfg->n1;
    if ((cfg->n2 < first) || (cfg->n2 > GEAR_GPC_N2_MAX)) {
        return gpc_refuse(issue, inv, "gpc.n2", cfg->n2, first, GEAR_GPC_N2_MAX, "horizon: n1 <= n2 <= GEAR_GPC_N2_MAX");
    }
    const unsigned rows = (unsigned)cfg->n2 - first + 1U;
    const unsigned numax = (rows < GEAR_GPC_NU_MAX) ? rows : GEAR_GPC_NU_MAX;
    /* rows >= 1 (n2 >= first above): cppcheck 2.10 takes the difference as possibly wrapped. */
    /* cppcheck-suppress knownConditionTrueFalse */
    if ((cfg->nu < 1U) || (cfg->nu > numax)) {
        return gpc_refuse(issue, inv, "gpc.nu", cfg->nu, 1.0, numax, "control horizon: <= n2 - n1 + 1, GEAR_GPC_NU_MAX");
    }
    static const gpc_range_t rest[6] = {{"gpc.lambda", 1e-12, RANGE_MAX, "control weight"},
                                        {"gpc.x_gain", 0.0, 10.0, "outer x loop, 1/tau"},
                                        {"gpc.u_max", 1e-6, 8.0, "|u| limit (> 0)"},
                                        {"gpc.du_max", 1e-6, 8.0, "|du| limit per sample (> 0)"},
                                        {"gpc.constrained", 0.0, 1.0, "0 or 1"},
                                        {"gpc.qp_iter_max", 1.0, GEAR_GPC_QP_ITER_MAX,
                                         "QP working-set changes per step (GEAR_GPC_QP_ITER_MAX)"}};
    const double vr[6] = {cfg->lambda, cfg->x_gain, cfg->u_max, cfg->du_max, cfg->constrained, cfg->qp_iter_max};
    rc = gpc_check_ranges(rest, vr, 6U, issue);
    if (rc != 0) {
        return rc;
    }
    if ((cfg->constrained != 0U) && (cfg->lambda < GPC_QP_LAMBDA_MIN)) {
        return gpc_refuse(issue, -GEAR_ERANGE, "gpc.lambda", cfg->lambda, GPC_QP_LAMBDA_MIN, RANGE_MAX,
                          "constrained GPC: the QP's conditioning bound");
    }
    *n1 = first;
    return 0;
}

/* The init-time workspace, at file scope instead of on the stack: gear_gpc_init's design
 * (2.1 KB of doubles) and the Cholesky factor. Before, these sat on the stack during init, on
 * top of the design's own arrays, and dominated the images' stack bound (init runs on the main
 * stack). Consequence: gear_gpc_init and gear_gpc_design are NOT reentrant (call them from one
 * thread at a time, as the images and tests do); the step functions never touch it.
 * The factor shares the design's bytes: gear_gpc_design factors (gpc_spd_inverse) before it
 * writes any of *out, and nothing reads ds across a design, so the two are never live at once
 * (512 B of RAM on the images, which must stay within 8 KiB). */
static union {
    gear_gpc_design_t ds;                       /* gear_gpc_init, gear_gpc_cfg_check */
    double l[GEAR_GPC_NU_MAX][GEAR_GPC_NU_MAX]; /* gpc_spd_inverse, inside gear_gpc_design */
} gpc_ws;

/* Cholesky inverse of the symmetric n x n matrix h (overwritten by its inverse).
 * Returns -GEAR_ESINGULAR unless h is positive definite with a sane condition. */
GPC_INIT_FN static int gpc_spd_inverse(double h[GEAR_GPC_NU_MAX][GEAR_GPC_NU_MAX], unsigned n)
{
    double (*l)[GEAR_GPC_NU_MAX] = gpc_ws.l;
    memset(gpc_ws.l, 0, sizeof(gpc_ws.l));
    double dmax = 0.0;
    for (unsigned i = 0U; i < n; i++) {
        dmax = (h[i][i] > dmax) ? h[i][i] : dmax;
    }
    for (unsigned j = 0U; j < n; j++) {
        double s = h[j][j];
        for (unsigned k = 0U; k < j; k++) {
            s -= l[j][k] * l[j][k];
        }
        if (!(s > 1e-14 * dmax)) {
            return -GEAR_ESINGULAR;
        }
        l[j][j] = gpc_sqrt(s);
        for (unsigned i = j + 1U; i < n; i++) {
            double t = h[i][j];
            for (unsigned k = 0U; k < j; k++) {
                t -= l[i][k] * l[j][k];
            }
            l[i][j] = t / l[j][j];
        }
    }
    /* Columns of the inverse: solve L L^T x = e_c. */
    for (unsigned c = 0U; c < n; c++) {
        double z[GEAR_GPC_NU_MAX];
        for (unsigned i = 0U; i < n; i++) {
            double t = (i == c) ? 1.0 : 0.0;
            for (unsigned k = 0U; k < i; k++) {
                t -= l[i][k] * z[k];
            }
            z[i] = t / l[i][i];
        }
        for (unsigned ii = n; ii > 0U; ii--) {
            const unsigned i = ii - 1U;
            double t = z[i];
            for (unsigned k = i + 1U; k < n; k++) {
                t -= l[k][i] * z[k];
            }
            z[i] = t / l[i][i];
        }
        for (unsigned i = 0U; i < n; i++) {
            h[i][c] = z[i];
        }
    }
    return 0;
}

GPC_INIT_FN int gear_gpc_design(const gear_gpc_cfg_t *cfg, gear_gpc_design_t *out)
{
    unsigned n1 = 0U;
    const int rc = gpc_check(cfg, &n1, NULL);
    if (rc != 0) {
        return rc;
    }
    if (out == NULL) {
        return -GEAR_EINVAL;
    }
    const unsigned na = cfg->na;
    const unsigned nbp = (unsigned)cfg->d + (unsigned)cfg->nb + 1U; /* coefficients of z^-d B */
    const unsigned ndu = nbp - 1U;
    const unsigned n2 = cfg->n2;
    const unsigned nu = cfg->nu;
    const unsigned rows = n2 - n1 + 1U;

    double bp[GEAR_GPC_NDU_MAX + 1] = {0.0};
    for (unsigned i = 0U; i <= cfg->nb; i++) {
        bp[cfg->d + i] = cfg->b[i];
    }
    /* Atilde = Delta * A, degree na + 1. */
    double at[GEAR_GPC_NA_MAX + 2] = {0.0};
    at[0] = cfg->a[0];
    for (unsigned i = 1U; i <= na; i++) {
        at[i] = cfg->a[i] - cfg->a[i - 1U];
    }
    at[na + 1U] = -cfg->a[na];

    /* Pass 1: E_j coefficients (eq. 16-17: E_{j+1} = E_j + f_{j,0} z^-j) and the step response
     * g_n = first coefficients of G_j = E_j z^-d B (the same for every j > n). */
    double e[GEAR_GPC_N2_MAX];
    double f[GEAR_GPC_NA_MAX + 2];
    for (unsigned i = 0U; i <= na; i++) {
        f[i] = -at[i + 1U]; /* F_1 = z (1 - Atilde) */
    }
    f[na + 1U] = 0.0;
    e[0] = 1.0;
    for (unsigned j = 1U; j < n2; j++) {
        const double f0 = f[0];
        e[j] = f0;
        for (unsigned i = 0U; i <= na; i++) {
            f[i] = f[i + 1U] - f0 * at[i + 1U];
        }
    }
    double g[GEAR_GPC_N2_MAX];
    for (unsigned n = 0U; n < n2; n++) {
        double s = 0.0;
        for (unsigned m = 0U; m <= n; m++) {
            if (n - m < nbp) {
                s += e[m] * bp[n - m];
            }
        }
        g[n] = s;
    }

    /* H = G^T G + lambda I over the costed rows j = n1..n2; G(r, i) = g[j-1-i] (0 if j-1 < i). */
    double h[GEAR_GPC_NU_MAX][GEAR_GPC_NU_MAX];
    for (unsigned i = 0U; i < nu; i++) {
        for (unsigned k = 0U; k < nu; k++) {
            double s = (i == k) ? cfg->lambda : 0.0;
            for (unsigned j = n1; j <= n2; j++) {
                if ((j >= i + 1U) && (j >= k + 1U)) {
                    s += g[j - 1U - i] * g[j - 1U - k];
                }
            }
            h[i][k] = s;
        }
    }
    /* h becomes H^-1; out->h is rebuilt below. Nothing of *out is written before this call:
     * the factor's scratch may be *out's bytes (gpc_ws). */
    const int rs = gpc_spd_inverse(h, nu);
    if (rs != 0) {
        return rs;
    }

    memset(out, 0, sizeof(*out));
    for (unsigned i = 0U; i < nu; i++) {
        for (unsigned k = 0U; k < nu; k++) {
            double v = (i == k) ? cfg->lambda : 0.0;
            for (unsigned j = n1; j <= n2; j++) {
                if ((j >= i + 1U) && (j >= k + 1U)) {
                    v += g[j - 1U - i] * g[j - 1U - k];
                }
            }
            out->h[i][k] = v;
        }
    }
    out->rows = (uint8_t)rows;
    out->nu = (uint8_t)nu;
    out->ndy = (uint8_t)na;
    out->ndu = (uint8_t)ndu;
    for (unsigned i = 0U; i < nu; i++) {
        for (unsigned k = 0U; k < nu; k++) {
            out->hinv[i][k] = h[i][k];
        }
    }

    /* Pass 2: the free response of each costed row, folded into the gains:
     * yhat(t+j) = sum_i g[j-1-i] du(t+i) + sum_k f_{j,k} y(t-k) + sum_m G_j[j-1+m] du(t-m). */
    for (unsigned i = 0U; i <= na; i++) {
        f[i] = -at[i + 1U];
    }
    f[na + 1U] = 0.0;
    for (unsigned j = 1U; j <= n2; j++) {
        if (j >= n1) {
            const unsigned r = j - n1;
            for (unsigned i = 0U; i < nu; i++) {
                double kir = 0.0;
                for (unsigned l = 0U; l < nu; l++) {
                    if (j >= l + 1U) {
                        kir += h[i][l] * g[j - 1U - l];
                    }
                }
                if (i == 0U) {
                    out->k_row[r] = kir;
                }
                out->kw[i] += kir;
                for (unsigned k = 0U; k <= na; k++) {
                    out->ky[i][k] -= kir * f[k];
                }
                for (unsigned m = 1U; m <= ndu; m++) {
                    const unsigned idx = j - 1U + m; /* coefficient of du(t-m) in G_j */
                    double t = 0.0;
                    for (unsigned l = 0U; l < j; l++) {
                        if ((idx >= l) && (idx - l < nbp)) {
                            t += e[l] * bp[idx - l];
                        }
                    }
                    out->kdu[i][m - 1U] -= kir * t;
                }
            }
        }
        const double f0 = f[0];
        for (unsigned i = 0U; i <= na; i++) {
            f[i] = f[i + 1U] - f0 * at[i + 1U];
        }
    }
    return 0;
}

/* Row c of the QP's constraint matrix covers the moves lo..hi: the merged first move (c = 0) and
 * the du rows (c < nu) one move each, the u row of move i (c = nu - 1 + i) the moves 0..i. */
static unsigned gpc_row_lo(unsigned nu, unsigned c) { return (c < nu) ? c : 0U; }
static unsigned gpc_row_hi(unsigned nu, unsigned c) { return (c < nu) ? c : c - nu + 1U; }

/* D[c1][c2] = a_c1' H^-1 a_c2 (double, init only). */
GPC_INIT_FN static double gpc_pair(const gear_gpc_design_t *ds, unsigned nu, unsigned c1, unsigned c2)
{
    double s = 0.0;
    for (unsigned p = gpc_row_lo(nu, c1); p <= gpc_row_hi(nu, c1); p++) {
        for (unsigned q = gpc_row_lo(nu, c2); q <= gpc_row_hi(nu, c2); q++) {
            s += ds->hinv[p][q];
        }
    }
    return s;
}

/* y differences: sum_k ky[k] y(t-k) = -kw*y(t) + sum_{k=1..na} kdy[k-1]*(y(t-k+1) - y(t-k)),
 * kdy[k-1] = -sum_{l>=k} ky[l] (uses sum_k ky[k] = -kw, i.e. F_j(1) = 1). */
static double gpc_kdy(const gear_gpc_design_t *ds, unsigned i, unsigned k)
{
    double tail = 0.0;
    for (unsigned l = k + 1U; l <= ds->ndy; l++) {
        tail += ds->ky[i][l];
    }
    return -tail;
}

/* Gain j of row i in the direct-form layout [k_e, k_x, kdy_0.., kdu_0..] (gear_gpc.h). */
GPC_INIT_FN static double gpc_gain(const gear_gpc_design_t *ds, double x_gain, unsigned i, unsigned j)
{
    if (j == 0U) {
        return ds->kw[i];
    }
    if (j == 1U) {
        return -x_gain * ds->kw[i];
    }
    if (j < 2U + ds->ndy) {
        return gpc_kdy(ds, i, j - 2U);
    }
    return ds->kdu[i][j - 2U - ds->ndy];
}

#if GEAR_FIXED_POINT
/* Largest shift (<= 60) with |vmax| * 2^shift < 2^bits; 0 when even shift 1 does not fit. */
static unsigned gpc_shift_for(double vmax, unsigned bits)
{
    unsigned sh = 60U;
    double scaled = vmax * (double)((uint64_t)1 << 60);
    const double lim = (double)((uint64_t)1 << bits);
    while ((sh > 0U) && (scaled >= lim)) {
        scaled *= 0.5;
        sh--;
    }
    return sh;
}

static int32_t gpc_mant(double v, unsigned sh)
{
    const double s = v * (double)((uint64_t)1 << sh);
    return (int32_t)((s >= 0.0) ? (s + 0.5) : (s - 0.5));
}
#endif

/* The loaded quantities before they are written to a gear_gpc_t (init checks all of them first). */
static struct {
    unsigned nu, nc, na, ndu, nk, nrows;
    double dmax; /* the largest diagonal entry of D = A H^-1 A' (and so of |D|) */
    double bmax; /* a bound of |B| = |(D_WW)^-1| over the independent working sets */
#if GEAR_FIXED_POINT
    uint8_t shift[GEAR_GPC_NU_MAX];
    unsigned d_shift, b_shift;
#endif
} gpc_prep;

/* Designs cfg into gpc_ws and checks that every gain and QP matrix fits its format; fills
 * gpc_prep. Returns 0 or the code init returns (with *issue filled, may be NULL). */
GPC_INIT_FN static int gpc_prepare(const gear_gpc_cfg_t *cfg, gear_cfg_issue_t *issue)
{
    unsigned n1 = 0U;
    int rc = gpc_check(cfg, &n1, issue);
    if (rc != 0) {
        return rc;
    }
    gear_gpc_design_t *const ds = &gpc_ws.ds;
    rc = gear_gpc_design(cfg, ds);
    if (rc != 0) {
        return gpc_refuse(issue, rc, "gpc.lambda", cfg->lambda, 1e-12, RANGE_MAX,
                          "G'G + lambda I is not positive definite: raise lambda");
    }
    const unsigned nu = ds->nu;
    gpc_prep.nu = nu;
    gpc_prep.nc = (cfg->constrained != 0U) ? 2U * nu - 1U : 0U;
    gpc_prep.na = ds->ndy;
    gpc_prep.ndu = ds->ndu;
    gpc_prep.nk = 2U + ds->ndy + ds->ndu;
    gpc_prep.nrows = (gpc_prep.nc > 0U) ? nu : 1U;
    const unsigned nc = gpc_prep.nc;
    double dmax = 0.0;
    double dmin = 1e300;
    for (unsigned c1 = 0U; c1 < nc; c1++) {
        const double dcc = gpc_pair(ds, nu, c1, c1);
        if (!(dcc > 0.0)) {
            return gpc_refuse(issue, -GEAR_ESINGULAR, "gpc.lambda", cfg->lambda, GPC_QP_LAMBDA_MIN, RANGE_MAX,
                              "the QP's dual Hessian is singular");
        }
        dmax = (dcc > dmax) ? dcc : dmax;
        dmin = (dcc < dmin) ? dcc : dmin;
    }
    /* |B_ij| <= ||B||_2 = 1 / lambda_min(A_W H^-1 A_W') <= lambda_max(H) / sigma_min(A_W)^2, and
     * sigma_min(A_W)^2 >= 1 / (nu + 1) for every linearly independent set of these rows, nu <= 8
     * (checked by enumeration in tests/test_core_qp_oracle.py); lambda_max(H) <= its largest
     * absolute row sum. */
    double hmax = 0.0;
    for (unsigned i = 0U; i < nu; i++) {
        double s = 0.0;
        for (unsigned k = 0U; k < nu; k++) {
            s += gpc_abs(ds->h[i][k]);
        }
        hmax = (s > hmax) ? s : hmax;
    }
    gpc_prep.dmax = dmax;
    gpc_prep.bmax = hmax * (double)(nu + 1U);
    (void)dmin;
#if GEAR_FIXED_POINT
    for (unsigned i = 0U; i < gpc_prep.nrows; i++) {
        double vmax = 0.0;
        for (unsigned j = 0U; j < gpc_prep.nk; j++) {
            const double v = gpc_abs(gpc_gain(ds, cfg->x_gain, i, j));
            vmax = (v > vmax) ? v : vmax;
        }
        const unsigned sh = gpc_shift_for(vmax, 28U); /* gear_num.h: mantissa < 2^28 */
        if (sh < 1U) {
            return gpc_refuse(issue, -GEAR_ERANGE, "gpc.lambda", cfg->lambda, cfg->lambda, RANGE_MAX,
                              "a designed gain is >= 2^27, beyond the fixed-point format: raise lambda");
        }
        gpc_prep.shift[i] = (uint8_t)sh;
    }
    if (nc > 0U) {
        /* |D_ij| <= sqrt(D_ii D_jj) <= dmax and the bound of |B|: both mantissas below 2^29 (the
         * QP's matrix clamp, QP_MCLAMP). The QP's shifts (gpc_qp) then lie in [1, 62]. */
        const unsigned dsh = gpc_shift_for(dmax, 29U);
        const unsigned bsh = gpc_shift_for(gpc_prep.bmax, 29U);
        gpc_prep.d_shift = (dsh > 27U) ? 27U : dsh;                   /* primal: d_shift + 4 <= 31 */
        gpc_prep.b_shift = (bsh + gpc_prep.d_shift > 58U) ? 58U - gpc_prep.d_shift : bsh; /* beta */
        if ((gpc_prep.d_shift < 8U) || (gpc_prep.b_shift < 5U) || (gpc_prep.b_shift > 31U) ||
            (gpc_prep.b_shift + gpc_prep.d_shift < 28U)) {
            return gpc_refuse(issue, -GEAR_ERANGE, "gpc.lambda", cfg->lambda, GPC_QP_LAMBDA_MIN, RANGE_MAX,
                              "the QP's dual Hessian does not fit the fixed-point format");
        }
    }
#endif
    return 0;
}

GPC_INIT_FN int gear_gpc_cfg_check(const gear_gpc_cfg_t *cfg, gear_cfg_issue_t *issue)
{
    if (issue != NULL) {
        memset(issue, 0, sizeof(*issue));
    }
    return gpc_prepare(cfg, issue);
}

GPC_INIT_FN int gear_gpc_init(gear_gpc_t *g, const gear_gpc_cfg_t *cfg)
{
    if (g == NULL) {
        return -GEAR_EINVAL;
    }
    const int rc = gpc_prepare(cfg, NULL);
    if (rc != 0) {
        return rc;
    }
    const gear_gpc_design_t *const ds = &gpc_ws.ds;
    const unsigned nu = gpc_prep.nu;
    const unsigned nc = gpc_prep.nc;
    memset(g, 0, sizeof(*g));
    g->nu = (uint8_t)nu;
    g->na = (uint8_t)gpc_prep.na;
    g->ndu = (uint8_t)gpc_prep.ndu;
    g->nrows = (uint8_t)gpc_prep.nrows;
    g->nc = (uint8_t)nc;
    g->qp_iter_max = cfg->qp_iter_max;
    g->u_max = gear_num_from_double(cfg->u_max);
    g->du_max = gear_num_from_double(cfg->du_max);
    for (unsigned i = 0U; i < gpc_prep.nrows; i++) {
        for (unsigned j = 0U; j < gpc_prep.nk; j++) {
#if GEAR_FIXED_POINT
            g->k[i][j] = gpc_mant(gpc_gain(ds, cfg->x_gain, i, j), gpc_prep.shift[i]);
#else
            g->k[i][j] = (gear_real_t)gpc_gain(ds, cfg->x_gain, i, j);
#endif
        }
#if GEAR_FIXED_POINT
        g->shift[i] = gpc_prep.shift[i];
#endif
    }
#if GEAR_FIXED_POINT
    g->shift0 = g->shift[0];
    if ((g->shift0 >= 1U) && (g->shift0 <= 28U)) { /* the fast step (gear_gpc_t.fast_bias) */
        const unsigned sh = g->shift0;
        g->fast_mua = (int32_t)1 << sh;
        g->fast_bias = ((int64_t)1 << (sh - 1U)) + ((int64_t)g->u_max << sh);
        g->fast_lim = (uint64_t)(2U * (uint32_t)g->u_max + 1U) << sh; /* u_max <= 2^30: < 2^60 */
    }
    g->d_shift = (uint8_t)gpc_prep.d_shift;
    g->b_shift = (uint8_t)gpc_prep.b_shift;
#endif
    for (unsigned c1 = 0U; c1 < nc; c1++) {
        for (unsigned c2 = 0U; c2 < nc; c2++) {
#if GEAR_FIXED_POINT
            g->dq[c1][c2] = gpc_mant(gpc_pair(ds, nu, c1, c2), gpc_prep.d_shift);
#else
            g->dq[c1][c2] = (gear_real_t)gpc_pair(ds, nu, c1, c2);
#endif
        }
    }
    for (unsigned i = 0U; (nc > 0U) && (i < nu); i++) {
        for (unsigned k = 0U; k <= i; k++) {
#if GEAR_FIXED_POINT
            g->hq[((i * (i + 1U)) >> 1) + k] = gpc_mant(ds->h[i][k], gpc_prep.b_shift);
#else
            g->hq[((i * (i + 1U)) >> 1) + k] = (gear_real_t)ds->h[i][k];
#endif
        }
    }
    gear_gpc_reset(g);
    return 0;
}

GPC_INIT_FN void gear_gpc_reset(gear_gpc_t *g)
{
    if (g == NULL) {
        return;
    }
    g->y_prev = 0;
    g->u_prev = 0;
    memset(g->dyh, 0, sizeof(g->dyh));
    memset(g->dah, 0, sizeof(g->dah));
    g->nw = 0U;
    g->qage = 0U;
    g->qp_flags = 0U;
    g->qp_iterations = 0U;
    memset(&g->qw, 0, sizeof(g->qw));
    g->primed = 0U;
    gpc_update_fast(g);
}

/* ================================================================ the QP (dual active set) */

/* GCC turns short copy loops into memmove calls (loop distribution): a call and a libc frame on
 * the step's stack for copies of at most GEAR_GPC_NU_MAX words. Not in the QP. */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("no-tree-loop-distribute-patterns")
#endif

/* Notation (gear_gpc.h): rows a_c of A (c < nu: e_c, the merged first move and the du rows;
 * c = nu - 1 + i: the u row of move i, the prefix sum e_0 + .. + e_i), D = A H^-1 A' (constant,
 * g->dq; row c holds H^-1 a_c in its first nu entries), the working set W (g->ws, g->side, in
 * any order), each member oriented by its side s_k (+1 upper, -1 lower bound) so that its
 * multiplier mu_k = s_k lambda_k is >= 0 when dual feasible, B = (S D_WW S)^-1 (g->bq, packed
 * lower triangle, in ws order; S = diag(s)), the primal U = U* - sum_k s_k mu_k D[ws_k][0..nu-1]
 * and the constraint values A U: one entry or one prefix sum of U.
 *
 * Each iteration either adds the most violated constraint c (side s_c; a full Goldfarb-Idnani
 * step: beta = B S D_Wc s_c, q = D_cc - s_c D_cW S beta, the working set's new optimum is
 * [mu - t beta; t] with t = |a_c'U - b_c| / q, and B grows by one row, O(|W|^2)) or, when that
 * optimum has a negative multiplier, steps the multipliers towards it until the first one
 * reaches zero and drops that constraint (a rank-1 downdate of B, O(|W|^2)). No factor is
 * re-formed: every change is one rank-1 update of B and of the working set's optimum; the primal
 * and the constraint values are formed from mu (nu |W| products, nu - 1 additions) only where a
 * scan needs them.
 *
 * Start (the first that applies):
 *   - warm: the previous step's W with its B (D is constant, only U* and the bounds move),
 *     taken when its optimum mu* = B S (A_W U* - b_W) is >= 0;
 *   - saturated: every move at its du bound on the side of the whole horizon's excess
 *     (W = rows 0..nu-1 with one side, whose D_WW = H^-1, so B = H: exact, from init), taken
 *     when its mu* is >= 0: the most frequent answer when the limits are tight;
 *   - cold: W empty.
 * A warm W whose optimum has a negative multiplier is not repaired by dropping those one by
 * one: on the closed loop and on random states the saturated or cold start takes fewer changes
 * and bounds them by the cold start's (tests/test_core_qp_oracle.py). B accumulates rounding
 * with its updates: after QP_AGE_MAX of them since it was last exact, the next solve does not
 * start warm. */

#define QP_AGE_MAX 48U /* B updates before a forced fresh start (the drift bound) */

/* Offset of row a in a packed lower triangle. */
#define QP_ROW(a) (((a) * ((a) + 1U)) >> 1)

/* GEAR_GPC_QP_FAST_NU: the primal and the scan, the kernels that run over the moves, are also
 * built for this nu as a compile-time constant (loops unrolled, the moves in registers); any
 * other nu takes the general kernels. The same source either way, so both give the same bits
 * (fixed build: every sum is exact in int64 and rounded at the same points). 0 on ARMv6-M
 * (flash). */
#ifndef GEAR_GPC_QP_FAST_NU
#if defined(__ARM_ARCH_6M__)
#define GEAR_GPC_QP_FAST_NU 0
#else
#define GEAR_GPC_QP_FAST_NU 5
#endif
#endif
#if (GEAR_GPC_QP_FAST_NU < 0) || (GEAR_GPC_QP_FAST_NU > GEAR_GPC_NU_MAX)
#error "GEAR_GPC_QP_FAST_NU must be 0 (none) or a control horizon in [1, GEAR_GPC_NU_MAX]"
#endif
#if defined(__GNUC__) && !defined(__clang__)
#define QP_UNROLL _Pragma("GCC unroll 8")
#else
#define QP_UNROLL
#endif

#if GEAR_FIXED_POINT
/* Formats (value = mantissa * 2^-shift): U*, U, constraint values, bounds and violations Q23
 * (range +-128 at the clamp: the u rows' sums of up to 8 moves of +-16); multipliers, beta and
 * step lengths Q27; D: g->d_shift, B and H: g->b_shift, both chosen at init so that the
 * mantissas are below 2^29 (B: by the bound ||B|| <= lambda_max(H) (nu + 1)) and every shift of
 * a sum below lies in [1, 31]. Every stored vector entry is clamped to +-2^30 and every B entry
 * to +-2^29 (a clamp flags the step GEAR_FLAG_QP_CAPPED: the move is feasible, not exact), so a
 * product of a vector entry and a matrix entry is below 2^59 and a sum of GEAR_GPC_NU_MAX = 8 of
 * them and a rounding term below 2^62.1. */
#define QP_VQ 23U
#define QP_SH (GEAR_Q_SIG - QP_VQ) /* 4 */
#define QP_LQ 27U
#define QP_CLAMP ((int32_t)1 << 30)
#define QP_MCLAMP ((int32_t)1 << 29)
#define QP_TOL ((int32_t)8)            /* 2^-20 in Q23: 0.1 torque LSB */
#define QP_BETA_TOL ((int32_t)1 << 17) /* 2^-10 in Q27: a combination coefficient that counts */
_Static_assert(GEAR_GPC_NU_MAX <= 8, "a QP dot product of <= 8 products < 2^59 stays below 2^62.1");
_Static_assert(GEAR_GPC_NC_MAX <= 16, "the working-set mask is 16 bits");
typedef int32_t qv_t;
typedef int64_t qd_t;   /* a difference of two values (compared only) */
typedef int64_t qacc_t; /* a bound or sum in the step's format before its narrowing */

/* The exact 32 x 32 -> 64-bit products; on ARMv6-M functions (each inline copy of the
 * four-multiply form is about 40 bytes of flash, and the M0 image must fit 32 KiB). */
#if defined(__ARM_ARCH_6M__)
__attribute__((noinline)) static int64_t qp_mul(int32_t a, int32_t b) { return gear_mul64(a, b); }
__attribute__((noinline)) static uint64_t qp_umul(uint32_t a, uint32_t b) { return gear_umul64(a, b); }
#else
#define qp_mul gear_mul64
#define qp_umul gear_umul64
#endif

/* v / 2^sh rounded (ties up) for 1 <= sh <= 31 (from the 32-bit halves on a 32-bit core). */
static GEAR_ALWAYS_INLINE int64_t qp_rsh(int64_t v, unsigned sh)
{
    return gpc_asr_lt32(v + (int64_t)((uint32_t)1U << (sh - 1U)), sh);
}

/* v clamped to +-lim; a clamp marks the solve inexact. On ARMv6-M the result is made opaque to
 * GCC: otherwise it carries the 64-bit v on (its high word as the sign) into the next product
 * and spills both words (measured: 128 bytes of flash and 20 of the step's stack more; on the
 * M4 the same barrier costs instructions). */
static GEAR_ALWAYS_INLINE int32_t qp_sat(gear_gpc_qpws_t *w, int64_t v, int32_t lim)
{
#if defined(__ARM_ARCH_6M__) && defined(__GNUC__)
    int32_t r = (int32_t)v;
    if ((v > lim) || (v < -lim)) {
        w->range = 1U;
        r = (v > 0) ? lim : -lim;
    }
    __asm__("" : "+l"(r));
    return r;
#else
    if ((v > lim) || (v < -lim)) {
        w->range = 1U;
        return (v > 0) ? lim : -lim;
    }
    return (int32_t)v;
#endif
}

/* base - a b / 2^sh (1 <= sh <= 31), rounded once and clamped to +-lim: the update of every
 * rank-1 step. One function on ARMv6-M, where each inline copy of the 64-bit arithmetic is
 * about 80 bytes of flash. */
#if defined(__ARM_ARCH_6M__)
__attribute__((noinline))
#else
GEAR_ALWAYS_INLINE
#endif
static int32_t qp_fms(gear_gpc_qpws_t *w, int32_t base, int32_t a, int32_t b, unsigned sh, int32_t lim)
{
    return qp_sat(w, (int64_t)base - qp_rsh(qp_mul(a, b), sh), lim);
}

/* v * 2^-sh for any signed shift (sh > 0: rounded right shift, sh <= 0: left shift), for the
 * caller to clamp: a left shift stops growing beyond 2^32 (beyond every clamp). Three arguments,
 * all in registers. */
QP_FN static int64_t qp_shift(int64_t v, int sh)
{
    if (sh > 31) { /* 32..62: floor by sh - 31 first; floor((floor(v/2^a) + 2^(b-1)) / 2^b) is
                      floor((v + 2^(a+b-1)) / 2^(a+b)), so the result is rounded once */
        v = gpc_asr_lt32(v, (unsigned)sh - 31U);
        sh = 31;
    }
    if (sh > 0) {
        return qp_rsh(v, (unsigned)sh);
    }
    const int64_t big = (int64_t)1 << 32;
    for (int k = sh; k < 0; k++) {
        v = (v > big) ? big : ((v < -big) ? -big : v);
        v *= 2;
    }
    return v;
}

/* 1/x for x >= 1: returns m in (2^30, 2^31) and *e with 1/x = m * 2^-e (relative error below
 * 2^-29). Newton's iteration y <- y (2 - X y) on X = x normalised to [1/2, 1), from the linear
 * start 48/17 - 32/17 X (error below 1/17), three times: 1/17 -> 2^-8.2 -> 2^-16.4 -> below the
 * truncation of the Q30 result. Integer only and no division: ARMv6-M has none, and a 64-bit
 * one is a libgcc call of hundreds of instructions on either core. */
QP_FN static uint32_t qp_recip(uint32_t x, unsigned *e)
{
    unsigned n = 0U;
    uint32_t xn = x;
    while (xn < 0x80000000U) { /* x >= 1: at most 31 steps (__builtin_clz is a call on ARMv6-M) */
        xn <<= 1;
        n++;
    }
    uint32_t y = 3031741621U - (uint32_t)(qp_umul(xn, 2021161081U) >> 32); /* 1/X in Q30 */
    for (unsigned k = 0U; k < 3U; k++) {
        const int64_t err = (int64_t)(((uint64_t)1 << 62) - qp_umul(xn, y)); /* 1 - X y, Q62 */
        const int32_t e31 = (int32_t)(err >> 31);                                /* |.| < 2^27 */
        y = (uint32_t)((int64_t)y + ((qp_mul((int32_t)y, e31) + ((int64_t)1 << 30)) >> 31));
    }
    *e = 62U - n;
    return (y >= 0x80000000U) ? 0x7FFFFFFFU : y;
}
#else
typedef gear_real_t qv_t;
typedef gear_real_t qd_t;
typedef gear_real_t qacc_t;
#define QP_TOL ((gear_real_t)9.5367431640625e-07) /* 2^-20 */
#define QP_BETA_TOL ((gear_real_t)9.765625e-04)    /* 2^-10 */
#endif

/* v if s > 0, else -v. */
static GEAR_ALWAYS_INLINE qv_t qp_sgn(qv_t v, int s) { return (s > 0) ? v : -v; }

/* The bound of constraint c on side sd (+1 upper, -1 lower). */
static GEAR_ALWAYS_INLINE qv_t qp_bound(const gear_gpc_qpws_t *w, unsigned nu, unsigned c, int sd)
{
    if (c == 0U) {
        return (sd > 0) ? w->hi0 : w->lo0;
    }
    if (c < nu) {
        return (sd > 0) ? w->dmax : -w->dmax;
    }
    return (sd > 0) ? w->uhi : w->ulo;
}

/* y = T x for the symmetric k x k matrix T (packed lower triangle; fixed: in B's format, x in
 * Q(xq), y in Q27 with the sums rounded once: shift b_shift + xq - 27 in [1, 31]). */
QP_FN static void qp_symv(gear_gpc_qpws_t *w, const gear_qm_t *t, const qv_t *x, qv_t *y, unsigned k, unsigned sh)
{
#if GEAR_FIXED_POINT
    for (unsigned a = 0U; a < k; a++) {
        const gear_qm_t *p = t + QP_ROW(a);
        int64_t acc = 0;
        for (unsigned b = 0U; b <= a; b++) { /* row a */
            acc += qp_mul(p[b], x[b]);
        }
        p += a;
        for (unsigned b = a + 1U; b < k; b++) { /* column a below the diagonal */
            p += b;
            acc += qp_mul(*p, x[b]);
        }
        y[a] = qp_sat(w, qp_rsh(acc, sh), QP_CLAMP);
    }
#else
    (void)w;
    (void)sh;
    /* one sweep over the packed entries, each used for its row and its column: y[a] is set at
     * the end of row a, before any later row adds to it */
    for (unsigned a = 0U; a < k; a++) {
        const gear_real_t xa = x[a];
        gear_real_t s = 0;
        for (unsigned b = 0U; b < a; b++) {
            const gear_real_t tab = *t++;
            s = GEAR_FMA(tab, x[b], s);
            y[b] = GEAR_FMA(tab, xa, y[b]);
        }
        y[a] = GEAR_FMA(*t++, xa, s);
    }
#endif
}

#if GEAR_FIXED_POINT
/* Move i of the primal: U*_i - sum_j lam_j rows_j[i], rounded once. */
static GEAR_ALWAYS_INLINE void qp_primal_move(gear_gpc_qpws_t *w, const gear_qm_t *const *rows, const int32_t *lam,
                                              unsigned nw, unsigned i, unsigned sh)
{
    int64_t acc = 0;
    for (unsigned j = 0U; j < nw; j++) {
        acc += qp_mul(rows[j][i], lam[j]);
    }
    w->u[i] = qp_sat(w, (int64_t)w->ustar[i] - qp_rsh(acc, sh), QP_CLAMP);
}
#endif

/* w->u = U* - sum_j s_j mu_j D[ws_j][0..nu-1] for the multipliers mu; nu = qn when qn > 0
 * (the loops over the moves unrolled), else g->nu. */
static GEAR_ALWAYS_INLINE void qp_primal_n(gear_gpc_t *g, const qv_t *mu, unsigned qn)
{
    gear_gpc_qpws_t *w = &g->qw;
    const unsigned nw = g->nw;
#if GEAR_FIXED_POINT
    const gear_qm_t *rows[GEAR_GPC_NU_MAX];
    int32_t lam[GEAR_GPC_NU_MAX];
    for (unsigned j = 0U; j < nw; j++) {
        rows[j] = g->dq[g->ws[j]];
        lam[j] = qp_sgn(mu[j], g->side[j]);
    }
    const unsigned sh = (unsigned)g->d_shift + QP_SH;
    if (qn > 0U) {
        QP_UNROLL
        for (unsigned i = 0U; i < qn; i++) {
            qp_primal_move(w, rows, lam, nw, i, sh);
        }
    } else {
        for (unsigned i = 0U; i < g->nu; i++) {
            qp_primal_move(w, rows, lam, nw, i, sh);
        }
    }
#else
    if (qn > 0U) {
        gear_real_t u[GEAR_GPC_NU_MAX];
        QP_UNROLL
        for (unsigned i = 0U; i < GEAR_GPC_NU_MAX; i++) {
            u[i] = (i < qn) ? w->ustar[i] : (gear_real_t)0; /* every entry: no maybe-uninitialized */
        }
        for (unsigned j = 0U; j < nw; j++) {
            const gear_qm_t *dr = g->dq[g->ws[j]];
            const gear_real_t lj = qp_sgn(mu[j], g->side[j]);
            QP_UNROLL
            for (unsigned i = 0U; i < qn; i++) {
                u[i] = GEAR_FMA(-dr[i], lj, u[i]);
            }
        }
        QP_UNROLL
        for (unsigned i = 0U; i < qn; i++) {
            w->u[i] = u[i];
        }
    } else {
        const unsigned nu = g->nu;
        for (unsigned i = 0U; i < nu; i++) { /* move by move: no copy loop (a memcpy call) */
            gear_real_t ui = w->ustar[i];
            for (unsigned j = 0U; j < nw; j++) {
                ui = GEAR_FMA(-g->dq[g->ws[j]][i], qp_sgn(mu[j], g->side[j]), ui);
            }
            w->u[i] = ui;
        }
    }
#endif
}

/* The scan's state: the best violation so far, its constraint and side. */
typedef struct {
    qd_t v;
    unsigned c;
    int s;
} qp_best_t;

/* Move i >= 1 of the scan: its du row (|U_i| <= dmax) and its u row (ulo <= cum <= uhi). */
static GEAR_ALWAYS_INLINE void qp_scan_move(const gear_gpc_qpws_t *w, unsigned nu, unsigned mask, unsigned i,
                                            qd_t *cum, qp_best_t *b)
{
    const qd_t v = w->u[i];
    *cum += v; /* fixed: int64, |cum| <= 8 * 2^30 */
    if ((mask & (1U << i)) == 0U) {
        const qd_t over = ((v >= 0) ? v : -v) - (qd_t)w->dmax;
        if (over > b->v) {
            b->v = over;
            b->c = i;
            b->s = (v >= 0) ? 1 : -1;
        }
    }
    if ((mask & (1U << (nu - 1U + i))) == 0U) {
        const qd_t over = *cum - (qd_t)w->uhi;
        const qd_t under = (qd_t)w->ulo - *cum;
        if (over > b->v) {
            b->v = over;
            b->c = nu - 1U + i;
            b->s = 1;
        } else if (under > b->v) {
            b->v = under;
            b->c = nu - 1U + i;
            b->s = -1;
        }
    }
}

/* The most violated constraint outside the working set at w->u: its index (nc when none
 * exceeds QP_TOL), *side and *viol = |a_c'U - b_c|; nu = qn when qn > 0, else g->nu. */
static GEAR_ALWAYS_INLINE unsigned qp_scan_n(gear_gpc_t *g, int *side, qv_t *viol, unsigned qn)
{
    gear_gpc_qpws_t *w = &g->qw;
    const unsigned nu = (qn > 0U) ? qn : g->nu;
    const unsigned mask = w->mask;
    qp_best_t b = {QP_TOL, 2U * nu - 1U, 1};
    qd_t cum = w->u[0];
    if ((mask & 1U) == 0U) {
        const qd_t over = cum - (qd_t)w->hi0;
        const qd_t under = (qd_t)w->lo0 - cum;
        if (over > b.v) {
            b.v = over;
            b.c = 0U;
        } else if (under > b.v) {
            b.v = under;
            b.c = 0U;
            b.s = -1;
        }
    }
    if (qn > 0U) {
        QP_UNROLL
        for (unsigned i = 1U; i < qn; i++) {
            qp_scan_move(w, qn, mask, i, &cum, &b);
        }
    } else {
        for (unsigned i = 1U; i < nu; i++) {
            qp_scan_move(w, nu, mask, i, &cum, &b);
        }
    }
#if GEAR_FIXED_POINT
    if (b.v > QP_CLAMP) {
        w->range = 1U;
        b.v = QP_CLAMP;
    }
    *viol = (int32_t)b.v;
#else
    *viol = b.v;
#endif
    *side = b.s;
    return b.c;
}

QP_FN static void qp_primal(gear_gpc_t *g, const qv_t *mu)
{
#if GEAR_GPC_QP_FAST_NU > 0
    if ((g->nu == GEAR_GPC_QP_FAST_NU) && (g->qp_general == 0U)) {
        qp_primal_n(g, mu, GEAR_GPC_QP_FAST_NU);
        return;
    }
#endif
    qp_primal_n(g, mu, 0U);
}

QP_FN static unsigned qp_scan(gear_gpc_t *g, int *side, qv_t *viol)
{
#if GEAR_GPC_QP_FAST_NU > 0
    if ((g->nu == GEAR_GPC_QP_FAST_NU) && (g->qp_general == 0U)) {
        return qp_scan_n(g, side, viol, GEAR_GPC_QP_FAST_NU);
    }
#endif
    return qp_scan_n(g, side, viol, 0U);
}

/* beta = B S D_Wc s_c into w->beta for c on side sd; returns q = D_cc - s_c D_cW S beta
 * (fixed: in D's format, clamped). */
QP_FN static qv_t qp_beta(gear_gpc_t *g, unsigned c, int sd)
{
    gear_gpc_qpws_t *w = &g->qw;
    const unsigned nw = g->nw;
    const gear_qm_t *dc = g->dq[c];
    qv_t *dwc = w->tmp; /* S D_Wc s_c */
    for (unsigned b = 0U; b < nw; b++) {
        dwc[b] = qp_sgn(dc[g->ws[b]], g->side[b] * sd);
    }
#if GEAR_FIXED_POINT
    qp_symv(w, g->bq, dwc, w->beta, nw, (unsigned)g->b_shift + g->d_shift - QP_LQ);
    int64_t acc = 0;
    for (unsigned a = 0U; a < nw; a++) {
        acc += qp_mul(dwc[a], w->beta[a]);
    }
    return qp_sat(w, (int64_t)dc[c] - ((acc + ((int64_t)1 << (QP_LQ - 1U))) >> QP_LQ), QP_CLAMP);
#else
    qp_symv(w, g->bq, dwc, w->beta, nw, 0U);
    gear_real_t q = dc[c];
    for (unsigned a = 0U; a < nw; a++) {
        q = GEAR_FMA(-dwc[a], w->beta[a], q);
    }
    return q;
#endif
}

/* q is large enough for c to be independent of the working set (2^-10 D_cc, gear_gpc.h). */
static GEAR_ALWAYS_INLINE bool qp_indep(const gear_gpc_t *g, unsigned c, qv_t q)
{
#if GEAR_FIXED_POINT
    return q >= (g->dq[c][c] >> 10);
#else
    return q >= g->dq[c][c] * (gear_real_t)(1.0 / 1024.0);
#endif
}

static GEAR_ALWAYS_INLINE void qp_aged(gear_gpc_t *g) { g->qage = (uint8_t)((g->qage < 255U) ? g->qage + 1U : 255U); }

/* Adds constraint c on side sd with multiplier muc (0 unless it comes from a dependent step),
 * violation viol = |a_c'U - b_c| at the current primal, beta and q from qp_beta: the working
 * set's optimum w->mus = [mu - t beta; muc + t], t = viol / q, and B's new row: B += gamma beta',
 * row k = [-gamma', 1/q], gamma = beta / q. The current multipliers mu are w->mus on entry (the
 * caller's dual feasible optimum); w->mu gets [mu; muc]. */
QP_FN static void qp_add(gear_gpc_t *g, unsigned c, int sd, qv_t viol, qv_t q, qv_t muc)
{
    gear_gpc_qpws_t *w = &g->qw;
    const unsigned k = g->nw;
    gear_qm_t *t = g->bq;
    gear_qm_t *tk = g->bq + QP_ROW(k);
#if GEAR_FIXED_POINT
    unsigned e = 0U;
    const int32_t m = (int32_t)qp_recip((uint32_t)q, &e); /* 1/q = m 2^-(e - d_shift) */
    const int32_t tt = qp_sat(w, qp_shift(qp_mul(viol, m), (int)e - (int)g->d_shift - (int)QP_SH), QP_CLAMP);
    const int gsh = (int)QP_LQ + (int)e - (int)g->d_shift - (int)g->b_shift;
    int32_t *ng = w->tmp; /* -gamma in B's format: the new row */
    for (unsigned a = 0U; a < k; a++) {
        const int32_t ma = w->mus[a];
        w->mu[a] = ma;
        w->mus[a] = qp_fms(w, ma, tt, w->beta[a], QP_LQ, QP_CLAMP);
        ng[a] = -qp_sat(w, qp_shift(qp_mul(w->beta[a], m), gsh), QP_MCLAMP);
    }
    for (unsigned a = 0U; a < k; a++) { /* B += gamma beta' (lower triangle) */
        const int32_t nga = ng[a];
        const int32_t *beta = w->beta;
        for (unsigned b = 0U; b <= a; b++) {
            *t = qp_fms(w, *t, nga, beta[b], QP_LQ, QP_MCLAMP);
            t++;
        }
        tk[a] = nga;
    }
    tk[k] = qp_sat(w, qp_shift((int64_t)m, (int)e - (int)g->d_shift - (int)g->b_shift), QP_MCLAMP);
    w->mus[k] = qp_sat(w, (int64_t)muc + tt, QP_CLAMP);
#else
    const gear_real_t iq = (gear_real_t)1 / q;
    const gear_real_t tt = viol * iq;
    for (unsigned a = 0U; a < k; a++) {
        const gear_real_t ba = w->beta[a];
        const gear_real_t ma = w->mus[a];
        w->mu[a] = ma;
        w->mus[a] = GEAR_FMA(-tt, ba, ma);
        const gear_real_t ga = ba * iq;
        for (unsigned b = 0U; b <= a; b++) {
            *t = GEAR_FMA(ga, w->beta[b], *t);
            t++;
        }
        tk[a] = -ga;
    }
    tk[k] = iq;
    w->mus[k] = muc + tt;
#endif
    w->mu[k] = muc;
    g->ws[k] = (uint8_t)c;
    g->side[k] = (int8_t)sd;
    w->mask = (uint16_t)(w->mask | (1U << c));
    g->nw = (uint8_t)(k + 1U);
    qp_aged(g);
}

/* Drops working-set entry j (its multiplier is zero): B = B_{-j} - rho B_{j,-j}, rho =
 * B_{-j,j} / B_jj, and the working set's optimum mus_{-j} - rho mus_j; the last entry moves to j.
 * with_beta (a dependent step): also beta = B D_Wc of the constraint c being taken in, for the
 * reduced set, by the same rank-1 step, beta_{-j} - rho beta_j, and the growth of c's pivot q,
 * beta_j^2 / B_jj (in D's format), is returned (0 otherwise): no second O(|W|^2) product.
 * w->u is scratch: the caller forms the primal again. */
QP_FN static qv_t qp_drop(gear_gpc_t *g, unsigned j, bool with_beta)
{
    gear_gpc_qpws_t *w = &g->qw;
    const unsigned n = g->nw;
    gear_qm_t *t = g->bq;
    qv_t *bj = w->tmp; /* column j of B */
    qv_t *rho = w->u;  /* column j / B_jj */
    qv_t dq = 0;
    for (unsigned a = 0U; a < n; a++) {
        bj[a] = (a <= j) ? t[QP_ROW(j) + a] : t[QP_ROW(a) + j];
    }
    const qv_t bjj = t[QP_ROW(j) + j];
    const qv_t mj = w->mus[j];
    const qv_t betaj = w->beta[j];
#if GEAR_FIXED_POINT
    unsigned e = 0U;
    const int32_t m = (int32_t)qp_recip((uint32_t)((bjj > 0) ? bjj : 1), &e); /* 1/B_jj = m 2^-(e - b_shift) */
    for (unsigned a = 0U; a < n; a++) {
        rho[a] = qp_sat(w, qp_shift(qp_mul(bj[a], m), (int)e - (int)QP_LQ), QP_CLAMP); /* Q27 */
        w->mus[a] = qp_fms(w, w->mus[a], rho[a], mj, QP_LQ, QP_CLAMP);
        if (with_beta) {
            w->beta[a] = qp_fms(w, w->beta[a], rho[a], betaj, QP_LQ, QP_CLAMP);
        }
    }
    if (with_beta) { /* beta_j / B_jj in Q27, times beta_j: Q54, to D's format */
        const int32_t bq = qp_sat(w, qp_shift(qp_mul(betaj, m), (int)e - (int)g->b_shift), QP_CLAMP);
        dq = qp_sat(w, qp_shift(qp_mul(betaj, bq), 2 * (int)QP_LQ - (int)g->d_shift), QP_CLAMP);
    }
#else
    const gear_real_t ib = (gear_real_t)1 / bjj;
    for (unsigned a = 0U; a < n; a++) {
        rho[a] = bj[a] * ib;
        w->mus[a] = GEAR_FMA(-rho[a], mj, w->mus[a]);
        if (with_beta) {
            w->beta[a] = GEAR_FMA(-rho[a], betaj, w->beta[a]);
        }
    }
    if (with_beta) {
        dq = betaj * betaj * ib;
    }
#endif
    for (unsigned a = 0U; a < n; a++) {
        const qv_t ra = rho[a];
        for (unsigned b = 0U; b <= a; b++) {
#if GEAR_FIXED_POINT
            *t = qp_fms(w, *t, ra, bj[b], QP_LQ, QP_MCLAMP);
#else
            *t = GEAR_FMA(-ra, bj[b], *t);
#endif
            t++; /* row and column j become 0 (unused: the last entry moves there) */
        }
    }
    w->mask = (uint16_t)(w->mask & ~(1U << g->ws[j]));
    const unsigned l = n - 1U;
    if (j != l) {
        t = g->bq;
        const gear_qm_t *tl = g->bq + QP_ROW(l);
        for (unsigned b = 0U; b < j; b++) {
            t[QP_ROW(j) + b] = tl[b];
        }
        t[QP_ROW(j) + j] = tl[l];
        for (unsigned a = j + 1U; a < l; a++) {
            t[QP_ROW(a) + j] = tl[a];
        }
        g->ws[j] = g->ws[l];
        g->side[j] = g->side[l];
        w->mu[j] = w->mu[l];
        w->mus[j] = w->mus[l];
        w->beta[j] = w->beta[l];
    }
    g->nw = (uint8_t)l;
    qp_aged(g);
    return dq;
}

/* The ratio test: among the k < n with num_k >= 0 and den_k > 0 selected by ok (bit k), the
 * first with the smallest num_k / den_k; *ratio gets it (fixed: Q(qs), clamped). n when none. */
QP_FN static unsigned qp_ratio_test(gear_gpc_qpws_t *w, const qv_t *num, const qv_t *den, unsigned ok, unsigned n,
                                    qv_t *ratio, unsigned qs)
{
    unsigned jb = n;
    for (unsigned k = 0U; k < n; k++) {
        if ((ok & (1U << k)) == 0U) {
            continue;
        }
#if GEAR_FIXED_POINT
        if ((jb == n) || (qp_umul((uint32_t)num[k], (uint32_t)den[jb]) < qp_umul((uint32_t)num[jb], (uint32_t)den[k]))) {
            jb = k;
        }
#else
        if ((jb == n) || (num[k] * den[jb] < num[jb] * den[k])) {
            jb = k;
        }
#endif
    }
    if (jb < n) {
#if GEAR_FIXED_POINT
        unsigned e = 0U;
        const uint32_t m = qp_recip((uint32_t)den[jb], &e);
        *ratio = qp_sat(w, qp_shift((int64_t)qp_umul((uint32_t)num[jb], m), (int)e - (int)qs), QP_CLAMP);
#else
        (void)w;
        (void)qs;
        *ratio = num[jb] / den[jb];
#endif
    }
    return jb;
}

/* The dependent case: a_c (side sd) is a combination of the working set's rows (q below 2^-10
 * D_cc; beta its coefficients). Moving the multipliers along (-beta, +1) leaves the primal
 * unchanged and raises the dual objective; step until a multiplier of the working set reaches
 * zero, drop that constraint and add c with the multiplier reached. The drop's rank-1 step of
 * B also gives beta and the pivot q (q0 from the full set) for the reduced set, so nothing is
 * re-formed. Returns false when nothing blocks (the QP would be infeasible, which the up-front
 * test excludes up to rounding). */
QP_FN static bool qp_dependent(gear_gpc_t *g, unsigned c, int sd, qv_t viol, qv_t q0)
{
    gear_gpc_qpws_t *w = &g->qw;
    const unsigned n = g->nw;
    unsigned ok = 0U;
    for (unsigned k = 0U; k < n; k++) {
        ok |= (w->beta[k] > QP_BETA_TOL) ? (1U << k) : 0U;
        w->mu[k] = w->mus[k]; /* the current multipliers: the dual feasible optimum */
    }
    qv_t best = 0;
    const unsigned jb = qp_ratio_test(w, w->mu, w->beta, ok, n, &best, 27U); /* fixed: Q27 */
    if (jb == n) {
        return false;
    }
    for (unsigned k = 0U; k < n; k++) {
#if GEAR_FIXED_POINT
        w->mu[k] = qp_fms(w, w->mu[k], best, w->beta[k], QP_LQ, QP_CLAMP);
#else
        w->mu[k] = GEAR_FMA(-best, w->beta[k], w->mu[k]);
#endif
        w->mus[k] = w->mu[k];
    }
    w->mu[jb] = 0;
    w->mus[jb] = 0;
    const qv_t dqv = qp_drop(g, jb, true); /* and beta for the reduced set */
#if GEAR_FIXED_POINT
    const qv_t q = qp_sat(w, (int64_t)q0 + dqv, QP_CLAMP);
#else
    const qv_t q = q0 + dqv;
#endif
    if (!qp_indep(g, c, q)) {
        return false;
    }
    qp_add(g, c, sd, viol, q, best);
    return true;
}

/* The optimum of working set (g->ws, g->side, g->nw) with B = t into w->mus and w->mu:
 * mu* = B S (A_W U* - b_W). Returns whether it is >= 0 (dual feasible). */
QP_FN static bool qp_start(gear_gpc_t *g, const gear_qm_t *t)
{
    gear_gpc_qpws_t *w = &g->qw;
    const unsigned nu = g->nu;
    const unsigned nw = g->nw;
    qv_t *zp = w->u; /* the prefix sums of U* (fixed: saturated to int32, flagged); U is formed later */
#if GEAR_FIXED_POINT
    int64_t s = 0;
#else
    gear_real_t s = 0;
#endif
    for (unsigned i = 0U; i < nu; i++) {
        s += w->ustar[i];
#if GEAR_FIXED_POINT
        zp[i] = qp_sat(w, s, INT32_MAX);
#else
        zp[i] = s;
#endif
    }
    qv_t *r = w->tmp; /* S (A_W U* - b_W) */
    unsigned mask = 0U;
    for (unsigned k = 0U; k < nw; k++) {
        const unsigned c = g->ws[k];
        const int sd = g->side[k];
        const qv_t z = (c < nu) ? w->ustar[c] : zp[c - nu + 1U];
#if GEAR_FIXED_POINT
        r[k] = qp_sgn(qp_sat(w, (int64_t)z - qp_bound(w, nu, c, sd), QP_CLAMP), sd);
#else
        r[k] = qp_sgn(z - qp_bound(w, nu, c, sd), sd);
#endif
        mask |= 1U << c;
    }
    w->mask = (uint16_t)mask;
    qp_symv(w, t, r, w->mus, nw, (unsigned)g->b_shift + 23U - 27U);
    bool ok = true;
    for (unsigned k = 0U; k < nw; k++) {
        w->mu[k] = w->mus[k];
        ok = ok && (w->mus[k] >= 0);
    }
    return ok;
}

/* H[i][j] from the packed hq. */
static GEAR_ALWAYS_INLINE qv_t qp_h(const gear_gpc_t *g, unsigned i, unsigned j)
{
    return (i >= j) ? g->hq[QP_ROW(i) + j] : g->hq[QP_ROW(j) + i];
}

/* The ramp-and-hold start on side sd: the moves at their du bound (row 0 at its bound b0,
 * then +-dmax) while the running sum stays strictly inside the u bound ub, from there the u rows
 * at ub: W = rows 0..m-1 and u rows m..nu-1, primal feasible by construction (the move at m is
 * ub - the sum, within du_max). A_W = P is invertible with P^-1 = Q, whose column a is
 * e_a - e_r(a) (r(a) = m for a < m, a + 1 for a >= m; the e_r(a) term absent when r(a) = nu), so
 * B = (P H^-1 P')^-1 = Q' H Q: four entries of H per entry, no product (m = nu: B = H).
 * Its optimum (qp_start) is the QP's solution when it is dual feasible. */
QP_FN static void qp_ramp(gear_gpc_t *g, int sd)
{
    gear_gpc_qpws_t *w = &g->qw;
    const unsigned nu = g->nu;
    const qv_t d = (sd > 0) ? w->dmax : -w->dmax;
    const qv_t ub = (sd > 0) ? w->uhi : w->ulo;
#if GEAR_FIXED_POINT
    int64_t cum = (sd > 0) ? w->hi0 : w->lo0;
#else
    gear_real_t cum = (sd > 0) ? w->hi0 : w->lo0;
#endif
    unsigned m = 1U;
    while ((m < nu) && ((sd > 0) ? (cum + d < ub) : (cum + d > ub))) {
        cum += d;
        m++;
    }
    for (unsigned k = 0U; k < nu; k++) {
        g->ws[k] = (uint8_t)((k < m) ? k : nu - 1U + k);
        g->side[k] = (int8_t)sd;
    }
    g->nw = (uint8_t)nu;
    gear_qm_t *t = g->bq;
    for (unsigned a = 0U; a < nu; a++) {
        const unsigned ra = (a < m) ? m : a + 1U;
        for (unsigned b = 0U; b <= a; b++) {
            const unsigned rb = (b < m) ? m : b + 1U;
#if GEAR_FIXED_POINT
            int64_t v = qp_h(g, a, b);
#else
            gear_real_t v = qp_h(g, a, b);
#endif
            if (rb < nu) {
                v -= qp_h(g, a, rb);
            }
            if (ra < nu) {
                v -= qp_h(g, ra, b);
                if (rb < nu) {
                    v += qp_h(g, ra, rb);
                }
            }
#if GEAR_FIXED_POINT
            *t++ = qp_sat(w, v, QP_MCLAMP);
#else
            *t++ = v;
#endif
        }
    }
}

/* The constrained first move for U* in g->qw.ustar (nu moves in the step's format, converted to
 * the QP's in place) and u_prev = g->u_prev; *flags gets GEAR_STEP_FLAG_QP_* / _INFEASIBLE,
 * *changes the working-set changes. Inlined into its one caller, gear_gpc_step_qp_ (one stack
 * frame less on the step's deepest path). */
/* The bounds of the first move in the step's format: [max(-u_max - u_prev, -du_max),
 * min(u_max - u_prev, du_max)]; *lo > *hi when no move meets both limits. */
static GEAR_ALWAYS_INLINE void qp_first_bounds(const gear_gpc_t *g, qacc_t *lo, qacc_t *hi)
{
#if GEAR_FIXED_POINT
    const int64_t umax = g->u_max;
    const int64_t dmax = g->du_max;
    const int64_t up = g->u_prev;
#else
    const gear_real_t umax = g->u_max;
    const gear_real_t dmax = g->du_max;
    const gear_real_t up = g->u_prev;
#endif
    *hi = ((umax - up) < dmax) ? (umax - up) : dmax;
    *lo = ((-umax - up) > -dmax) ? (-umax - up) : -dmax;
}

/* The solve's set-up: the bounds in the QP's format, U* converted in place, and the answers
 * that need no iteration. Returns true with *du and *flags set when done (infeasible, or U*
 * feasible), else false with the start's working set in place (warm, ramp or cold). */
GEAR_NOINLINE QP_FN static bool qp_setup(gear_gpc_t *g, gear_real_t *du, uint16_t *flags)
{
    const unsigned nu = g->nu;
    gear_gpc_qpws_t *w = &g->qw;
    gear_real_t *ustar = w->ustar;
    w->range = 0U;
    qacc_t lo0;
    qacc_t hi0;
    qp_first_bounds(g, &lo0, &hi0);
#if GEAR_FIXED_POINT
    const int64_t umax = g->u_max;
    const int64_t dmax = g->du_max;
    const int64_t up = g->u_prev;
    w->hi0 = (int32_t)qp_rsh(hi0, QP_SH);
    w->lo0 = (int32_t)qp_rsh(lo0, QP_SH);
    w->uhi = (int32_t)qp_rsh(umax - up, QP_SH); /* |u_prev| <= u_max + du_max <= 16 when used */
    w->ulo = (int32_t)qp_rsh(-umax - up, QP_SH);
    w->dmax = (int32_t)qp_rsh(dmax, QP_SH);
    /* The unconstrained solution, when it is feasible: exactly (Q27); the warm start is void. */
    const int32_t du0 = ustar[0];
    bool feasible = (du0 <= hi0) && (du0 >= lo0);
    int64_t cum = du0;
    for (unsigned i = 1U; i < nu; i++) {
        cum += ustar[i];
        feasible = feasible && (ustar[i] <= dmax) && (ustar[i] >= -dmax) && (cum <= umax - up) && (cum >= -umax - up);
    }
    const int sat = (cum > -up) ? 1 : -1; /* the horizon's excess: above the u box's centre -u_prev */
    for (unsigned i = 0U; i < nu; i++) { /* to the QP's format, in place */
        ustar[i] = (int32_t)qp_rsh(ustar[i], QP_SH);
    }
    if (lo0 > hi0) {
        g->nw = 0U;
        *flags = GEAR_STEP_FLAG_INFEASIBLE | GEAR_STEP_FLAG_SATURATED;
        *du = (up > 0) ? -g->du_max : g->du_max;
        return true;
    }
#else
    const gear_real_t du0 = ustar[0];
    const gear_real_t up = g->u_prev;
    const gear_real_t dmax = g->du_max;
    const gear_real_t uhi = g->u_max - up;
    const gear_real_t ulo = -g->u_max - up;
    w->hi0 = hi0;
    w->lo0 = lo0;
    w->uhi = uhi;
    w->ulo = ulo;
    w->dmax = dmax;
    if (!(lo0 <= hi0)) {
        g->nw = 0U;
        *flags = GEAR_STEP_FLAG_INFEASIBLE | GEAR_STEP_FLAG_SATURATED;
        *du = (up > (gear_real_t)0) ? -dmax : dmax;
        return true;
    }
    bool feasible = (du0 <= hi0) && (du0 >= lo0);
    gear_real_t cum = du0;
    for (unsigned i = 1U; i < nu; i++) {
        const gear_real_t v = ustar[i];
        cum += v;
        feasible = feasible && (v <= dmax) && (v >= -dmax) && (cum <= uhi) && (cum >= ulo);
    }
    const int sat = (cum > -up) ? 1 : -1;
#endif
    if (feasible) {
        g->nw = 0U;
        *flags = 0U;
        *du = du0;
        return true;
    }
    bool ok = (g->nw > 0U) && (g->qage < QP_AGE_MAX) && qp_start(g, g->bq);
    if (!ok) {
        qp_ramp(g, sat);
        ok = qp_start(g, g->bq); /* one after the other: their frames do not nest */
        g->qage = 0U;
        if (!ok) {
            g->nw = 0U; /* cold */
            w->mask = 0U;
        }
    }
    return false;
}

/* The iterations from the start qp_setup left, at most g->qp_iter_max working-set changes
 * (*changes). Returns true when capped; w->u holds the primal of the final multipliers. */
GEAR_NOINLINE QP_FN static bool qp_iterate(gear_gpc_t *g, uint16_t *changes)
{
    gear_gpc_qpws_t *w = &g->qw;
    const uint16_t cap = g->qp_iter_max;
    uint16_t it = 0U;
    bool capped = false;
    bool primal_ok = false; /* w->u holds the primal of w->mu */
    for (;;) {
        const unsigned n = g->nw;
        unsigned neg = 0U; /* the working set's optimum's negative multipliers */
        for (unsigned k = 0U; k < n; k++) {
            neg |= (w->mus[k] < 0) ? (1U << k) : 0U;
        }
        if (neg == 0U) {
            /* dual feasible: take it (the multipliers are w->mus now), look for a violated row */
            qp_primal(g, w->mus);
            primal_ok = true;
            int sd = 1;
            qv_t viol = 0;
            const unsigned c = qp_scan(g, &sd, &viol);
            if (c == g->nc) {
                break; /* optimal */
            }
            if (it >= cap) {
                capped = true;
                break;
            }
            it++;
            const qv_t q = qp_beta(g, c, sd);
            if (qp_indep(g, c, q)) {
                qp_add(g, c, sd, viol, q, 0);
            } else {
                if (it >= cap) {
                    capped = true;
                    break;
                }
                it++; /* a drop and an add */
                primal_ok = false; /* the dependent step uses w->u as scratch */
                if (!qp_dependent(g, c, sd, viol, q)) {
                    capped = true;
                    break;
                }
            }
            primal_ok = false;
        } else {
            if (it >= cap) {
                capped = true;
                break;
            }
            it++;
            /* step from mu towards mus until the first negative one is zero: mu_k / (mu_k - mus_k) */
            qv_t *den = w->tmp;
            for (unsigned k = 0U; k < n; k++) {
#if GEAR_FIXED_POINT
                den[k] = qp_sat(w, (int64_t)w->mu[k] - w->mus[k], INT32_MAX); /* > 0 where mus_k < 0 <= mu_k */
#else
                den[k] = w->mu[k] - w->mus[k];
#endif
            }
            qv_t alpha = 0;
#if GEAR_FIXED_POINT
            const unsigned jb = qp_ratio_test(w, w->mu, den, neg, n, &alpha, 30U); /* Q30, < 1 */
            for (unsigned k = 0U; k < n; k++) {
                w->mu[k] = qp_fms(w, w->mu[k], alpha, den[k], 30U, QP_CLAMP);
            }
#else
            const unsigned jb = qp_ratio_test(w, w->mu, den, neg, n, &alpha, 0U);
            for (unsigned k = 0U; k < n; k++) {
                w->mu[k] = GEAR_FMA(-alpha, den[k], w->mu[k]);
            }
#endif
            w->mu[jb] = 0;
            (void)qp_drop(g, jb, false);
            primal_ok = false;
        }
    }
    *changes = it;
    if (!primal_ok) {
        qp_primal(g, w->mu);
    }
    return capped;
}

/* The constrained first move for U* in g->qw.ustar (nu moves in the step's format, converted to
 * the QP's in place) and u_prev = g->u_prev; *flags gets GEAR_STEP_FLAG_QP_* / _INFEASIBLE,
 * *changes the working-set changes. Set-up and iterations are functions of their own, called
 * one after the other, so that their stack frames do not nest. */
static GEAR_ALWAYS_INLINE gear_real_t gpc_qp(gear_gpc_t *g, uint16_t *flags, uint16_t *changes)
{
    gear_gpc_qpws_t *w = &g->qw;
    gear_real_t du = 0;
    *changes = 0U;
    if (qp_setup(g, &du, flags)) {
        return du;
    }
    bool capped = qp_iterate(g, changes);
    /* The first move: its exact bound when row 0 is in the working set, else U_0 clipped. */
    qacc_t lo0;
    qacc_t hi0;
    qp_first_bounds(g, &lo0, &hi0);
    if ((w->mask & 1U) != 0U) {
        unsigned k0 = 0U;
        while (g->ws[k0] != 0U) {
            k0++;
        }
        du = (gear_real_t)((g->side[k0] > 0) ? hi0 : lo0);
    } else {
#if GEAR_FIXED_POINT
        const int64_t v27 = (int64_t)w->u[0] * ((int64_t)1 << QP_SH);
        du = (int32_t)((v27 > hi0) ? hi0 : ((v27 < lo0) ? lo0 : v27));
#else
        const gear_real_t v0 = w->u[0];
        du = (v0 > hi0) ? hi0 : ((v0 < lo0) ? lo0 : v0);
        du = (du >= lo0) ? du : lo0; /* NaN-safe */
#endif
    }
    capped = capped || (w->range != 0U);
    *flags = (uint16_t)((capped ? GEAR_STEP_FLAG_QP_CAPPED : 0U) | ((g->nw > 0U) ? GEAR_STEP_FLAG_QP_ACTIVE : 0U));
    return du;
}
GEAR_NOINLINE gear_real_t gear_gpc_step_row0_(gear_gpc_t *g, gear_real_t x, gear_real_t y, gear_real_t w,
                                              gear_real_t u_applied, unsigned *n)
{
    /* First step after reset: no history; start from the applied u (bumpless). */
    const bool primed = (g->primed != 0U);
    const gear_real_t y_prev = primed ? g->y_prev : y;
    const gear_real_t u_prev = primed ? g->u_prev : u_applied;
    gear_real_t *sig = g->qw.sig; /* in the controller: the step's stack stays small */
    *n = gpc_signals(g, x, y, w, u_applied, y_prev, u_prev, sig);
    const gear_real_t du = gpc_row(g, 0U, sig, *n);
#if !GEAR_FIXED_POINT
    if (gear_nonfinite(u_applied + du)) {
        return du; /* the caller rejects the step: nothing is written */
    }
#endif
    if (!primed) {
        g->primed = 1U;
        gpc_update_fast(g);
    }
    gpc_commit(g, y, u_applied, sig);
    return du;
}

/* U*'s moves 1.. (rows 1.. of the law), before the QP: a function of its own so that the QP's
 * frames do not nest under the rows' registers. */
GEAR_NOINLINE static void gpc_qp_rows(gear_gpc_t *g, const gear_real_t *sig, unsigned n)
{
    for (unsigned i = 1U; i < g->nrows; i++) {
        g->qw.ustar[i] = gpc_row(g, i, sig, n);
    }
}

/* sig == NULL (gear_gpc_qp_solve): U* is in g->qw.ustar already, du_unc is its first move. */
QP_FN gear_real_t gear_gpc_step_qp_(gear_gpc_t *g, gear_real_t du_unc, const gear_real_t *sig, unsigned n,
                              gear_real_t u_applied)
{
    if (sig != NULL) { /* the moves in the step's format; gpc_qp converts them in place */
        g->qw.ustar[0] = du_unc;
        gpc_qp_rows(g, sig, n);
    }
    uint16_t flags = 0U;
    uint16_t it = 0U;
    const gear_real_t du = gpc_qp(g, &flags, &it);
#if GEAR_FIXED_POINT
    const int32_t u = gear_add_sat(u_applied, du);
#else
    const gear_real_t u = u_applied + du;
#endif
    const bool changed = (du > du_unc) || (du < du_unc);
    g->qp_iterations = it;
    g->qp_flags = (uint16_t)(flags | (changed ? GEAR_STEP_FLAG_SATURATED : 0U));
    return u;
}

gear_real_t gear_gpc_step(gear_gpc_t *g, gear_real_t x, gear_real_t y, gear_real_t w, gear_real_t u_applied,
                          gear_gpc_info_t *info)
{
    GEAR_ASSERT(g != NULL);
    uint16_t flags = 0U;
    uint16_t it = 0U;
    gear_real_t du_unc = 0;
    const gear_real_t u = gpc_step_inl(g, x, y, w, u_applied, &flags, &it, &du_unc);
    if (info != NULL) {
        info->du_unc = du_unc;
        info->iterations = it;
        info->flags = flags;
    }
    return u;
}

int gear_gpc_qp_last(const gear_gpc_t *g, gear_gpc_qp_t *q)
{
    if ((g == NULL) || (q == NULL) || (g->nc == 0U)) {
        return -GEAR_EINVAL;
    }
    memset(q, 0, sizeof(*q));
    const unsigned nu = g->nu;
    q->nu = (uint8_t)nu;
    q->nc = g->nc;
    const double up = gear_num_to_double(g->u_prev);
    const double umax = gear_num_to_double(g->u_max);
    const double dmax = gear_num_to_double(g->du_max);
    q->u_prev = up;
    for (unsigned i = 0U; i < nu; i++) {
#if GEAR_FIXED_POINT
        q->ustar[i] = (double)g->qw.ustar[i] / (double)((int64_t)1 << QP_VQ);
#else
        q->ustar[i] = gear_num_to_double(g->qw.ustar[i]);
#endif
    }
    for (unsigned c = 0U; c < g->nc; c++) {
        for (unsigned i = gpc_row_lo(nu, c); i <= gpc_row_hi(nu, c); i++) {
            q->a[c][i] = 1.0;
        }
        if (c == 0U) {
            q->hi[c] = ((umax - up) < dmax) ? (umax - up) : dmax;
            q->lo[c] = ((-umax - up) > -dmax) ? (-umax - up) : -dmax;
        } else if (c < nu) {
            q->hi[c] = dmax;
            q->lo[c] = -dmax;
        } else {
            q->hi[c] = umax - up;
            q->lo[c] = -umax - up;
        }
    }
    q->infeasible = (uint8_t)((q->lo[0] > q->hi[0]) ? 1U : 0U);
    return 0;
}

int gear_gpc_qp_path(gear_gpc_t *g, int general)
{
    if (g == NULL) {
        return -GEAR_EINVAL;
    }
    g->qp_general = (uint8_t)((general != 0) ? 1U : 0U);
    return (GEAR_GPC_QP_FAST_NU > 0) && (g->nu == GEAR_GPC_QP_FAST_NU) && (g->qp_general == 0U) ? 1 : 0;
}

gear_real_t gear_gpc_qp_solve(gear_gpc_t *g, const gear_real_t *ustar, gear_real_t u_prev, uint16_t *flags,
                              uint16_t *iterations)
{
    if ((g == NULL) || (ustar == NULL) || (g->nc == 0U)) {
        return 0;
    }
    g->u_prev = u_prev;
    for (unsigned i = 0U; i < g->nu; i++) {
        g->qw.ustar[i] = ustar[i];
    }
    const gear_real_t du = gear_gpc_step_qp_(g, ustar[0], NULL, 0U, 0); /* u = 0 + du */
    uint16_t fl = g->qp_flags;
    if ((fl & GEAR_STEP_FLAG_INFEASIBLE) == 0U) {
        fl = (uint16_t)(fl & ~GEAR_STEP_FLAG_SATURATED); /* the solve's flags only */
    }
    if (flags != NULL) {
        *flags = fl;
    }
    if (iterations != NULL) {
        *iterations = g->qp_iterations;
    }
    return du;
}

int gear_gpc_qp_solve_batch(gear_gpc_t *g, unsigned n, const double *ustar, const double *u_prev, int warm,
                            double *du, uint16_t *flags, uint16_t *iterations, double *ustar_core, double *lo,
                            double *hi)
{
    if ((g == NULL) || (ustar == NULL) || (u_prev == NULL) || (du == NULL) || (g->nc == 0U)) {
        return -GEAR_EINVAL;
    }
    const unsigned nu = g->nu;
    const unsigned nc = g->nc;
    for (unsigned k = 0U; k < n; k++) {
        gear_real_t us[GEAR_GPC_NU_MAX];
        for (unsigned i = 0U; i < nu; i++) {
            us[i] = gear_num_from_double(ustar[(size_t)k * nu + i]);
        }
        if (warm == 0) {
            g->nw = 0U;
        }
        uint16_t fl = 0U;
        uint16_t it = 0U;
        du[k] = gear_num_to_double(gear_gpc_qp_solve(g, us, gear_num_from_double(u_prev[k]), &fl, &it));
        if (flags != NULL) {
            flags[k] = fl;
        }
        if (iterations != NULL) {
            iterations[k] = it;
        }
        gear_gpc_qp_t q;
        (void)gear_gpc_qp_last(g, &q);
        for (unsigned i = 0U; (ustar_core != NULL) && (i < nu); i++) {
            ustar_core[(size_t)k * nu + i] = q.ustar[i];
        }
        for (unsigned c = 0U; c < nc; c++) {
            if (lo != NULL) {
                lo[(size_t)k * nc + c] = q.lo[c];
            }
            if (hi != NULL) {
                hi[(size_t)k * nc + c] = q.hi[c];
            }
        }
    }
    return 0;
}
