/* gear_gpc.c: GPC design (double, init only) and step (float or fixed). See gear_gpc.h. */
#include "gear_gpc.h"

#include "gear_step_inl.h"

#include <stddef.h>
#include <string.h>

#define RANGE_MAX 1e6 /* magnitude limit for model coefficients and weights */

/* Keeps the constrained path out of the unconstrained step, so the short path does not pay for
 * the QP's registers and stack frame. */
#if defined(__GNUC__)
#define GPC_NOINLINE __attribute__((noinline))
#else
#define GPC_NOINLINE
#endif

static bool gpc_in(double v, double lo, double hi) { return (v >= lo) && (v <= hi); }

static double gpc_abs(double v) { return (v < 0.0) ? -v : v; }

/* Newton square root for v > 0 (init only; keeps the core free of libm). */
static double gpc_sqrt(double v)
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

void gear_gpc_default_cfg(gear_gpc_cfg_t *cfg)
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
    cfg->qp_iter_max = 12U;
}

/* Validates cfg; on success *n1 is the effective first costed prediction. */
static int gpc_check(const gear_gpc_cfg_t *cfg, unsigned *n1)
{
    if (cfg == NULL) {
        return -GEAR_EINVAL;
    }
    if ((cfg->na < 1U) || (cfg->na > GEAR_GPC_NA_MAX) || (cfg->nb > GEAR_GPC_NB_MAX) || (cfg->d > GEAR_GPC_D_MAX)) {
        return -GEAR_EINVAL;
    }
    if (!gpc_in(cfg->a[0], 1.0 - 1e-12, 1.0 + 1e-12)) {
        return -GEAR_EINVAL;
    }
    for (unsigned i = 1U; i <= cfg->na; i++) {
        if (!gpc_in(cfg->a[i], -RANGE_MAX, RANGE_MAX)) {
            return -GEAR_EINVAL;
        }
    }
    double bsum = 0.0;
    for (unsigned i = 0U; i <= cfg->nb; i++) {
        if (!gpc_in(cfg->b[i], -RANGE_MAX, RANGE_MAX)) {
            return -GEAR_EINVAL;
        }
        bsum += gpc_abs(cfg->b[i]);
    }
    if (!(bsum > 0.0)) {
        return -GEAR_EINVAL; /* B = 0: no control authority */
    }
    const unsigned first = (cfg->n1 == 0U) ? (unsigned)cfg->d + 1U : (unsigned)cfg->n1;
    if ((cfg->n2 < first) || (cfg->n2 > GEAR_GPC_N2_MAX)) {
        return -GEAR_EINVAL;
    }
    const unsigned rows = (unsigned)cfg->n2 - first + 1U;
    if ((cfg->nu < 1U) || (cfg->nu > GEAR_GPC_NU_MAX) || (cfg->nu > rows)) {
        return -GEAR_EINVAL;
    }
    if (!gpc_in(cfg->lambda, 1e-12, RANGE_MAX) || !gpc_in(cfg->x_gain, 0.0, 10.0) ||
        !gpc_in(cfg->u_max, 1e-6, 8.0) || !gpc_in(cfg->du_max, 1e-6, 8.0)) {
        return -GEAR_EINVAL;
    }
    if ((cfg->constrained > 1U) || (cfg->qp_iter_max < 1U) || (cfg->qp_iter_max > GEAR_GPC_QP_ITER_MAX)) {
        return -GEAR_EINVAL;
    }
    *n1 = first;
    return 0;
}

/* The init-time workspace, at file scope instead of on the stack: gear_gpc_init's design
 * (1.6 KB of doubles) and the Cholesky factor. Before, these ~2.1 KB sat on the stack during
 * init, on top of the design's own arrays, and dominated the images' stack bound (init runs on
 * the main stack). Consequence: gear_gpc_init and gear_gpc_design are NOT reentrant (call them
 * from one thread at a time, as the images and tests do); the step functions never touch it. */
static struct {
    gear_gpc_design_t ds;                          /* gear_gpc_init */
    double l[GEAR_GPC_NU_MAX][GEAR_GPC_NU_MAX];    /* gpc_spd_inverse */
} gpc_ws;

/* Cholesky inverse of the symmetric n x n matrix h (overwritten by its inverse).
 * Returns -GEAR_ESINGULAR unless h is positive definite with a sane condition. */
static int gpc_spd_inverse(double h[GEAR_GPC_NU_MAX][GEAR_GPC_NU_MAX], unsigned n)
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

int gear_gpc_design(const gear_gpc_cfg_t *cfg, gear_gpc_design_t *out)
{
    unsigned n1 = 0U;
    const int rc = gpc_check(cfg, &n1);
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
    const int rs = gpc_spd_inverse(h, nu);
    if (rs != 0) {
        return rs;
    }

    memset(out, 0, sizeof(*out));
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

/* Sum of hinv over the index sets of constraints c1 and c2: du row c (c < nu) is {c}, u row
 * nu + i is {0..i}. */
static double gpc_pair(const gear_gpc_design_t *ds, unsigned nu, unsigned c1, unsigned c2)
{
    const unsigned lo1 = (c1 < nu) ? c1 : 0U;
    const unsigned hi1 = (c1 < nu) ? c1 : c1 - nu;
    const unsigned lo2 = (c2 < nu) ? c2 : 0U;
    const unsigned hi2 = (c2 < nu) ? c2 : c2 - nu;
    double s = 0.0;
    for (unsigned p = lo1; p <= hi1; p++) {
        for (unsigned q = lo2; q <= hi2; q++) {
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

/* Gain j of row i in the layout [kw, kdy0, kdu0, kdy1, kdu1, ...], zero-padded. */
static double gpc_gain(const gear_gpc_design_t *ds, unsigned i, unsigned j)
{
    if (j == 0U) {
        return ds->kw[i];
    }
    const unsigned lag = (j - 1U) / 2U;
    if (((j - 1U) % 2U) == 0U) {
        return (lag < ds->ndy) ? gpc_kdy(ds, i, lag) : 0.0;
    }
    return (lag < ds->ndu) ? ds->kdu[i][lag] : 0.0;
}

/* (H^-1 a_c)_i: constraint c's row of A is e_c (c < nu) or ones over 0..c-nu (u level). */
static double gpc_hv(const gear_gpc_design_t *ds, unsigned nu, unsigned c, unsigned i)
{
    const unsigned lo = (c < nu) ? c : 0U;
    const unsigned hi = (c < nu) ? c : c - nu;
    double s = 0.0;
    for (unsigned q = lo; q <= hi; q++) {
        s += ds->hinv[i][q];
    }
    return s;
}

/* Prefix sum over l <= i of (H^-1 a_c)_l. */
static double gpc_hw(const gear_gpc_design_t *ds, unsigned nu, unsigned c, unsigned i)
{
    double s = 0.0;
    for (unsigned l = 0U; l <= i; l++) {
        s += gpc_hv(ds, nu, c, l);
    }
    return s;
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

int gear_gpc_init(gear_gpc_t *g, const gear_gpc_cfg_t *cfg)
{
    if (g == NULL) {
        return -GEAR_EINVAL;
    }
    gear_gpc_design_t *const dsp = &gpc_ws.ds; /* file scope: see gpc_ws */
    const int rc = gear_gpc_design(cfg, dsp);
    if (rc != 0) {
        return rc;
    }
    const unsigned nu = dsp->nu;
    const unsigned nc = (cfg->constrained != 0U) ? 2U * nu : 0U;
    double s_norm[GEAR_GPC_NC_MAX];
    for (unsigned c = 0U; c < nc; c++) {
        const double pcc = gpc_pair(dsp, nu, c, c);
        if (!(pcc > 0.0)) {
            return -GEAR_ESINGULAR;
        }
        s_norm[c] = gpc_sqrt(pcc);
    }
    /* Gains per row in the transposed-form layout [kw, kdy0, kdu0, kdy1, kdu1, ...]. */
    const unsigned nlag = (dsp->ndy > dsp->ndu) ? dsp->ndy : dsp->ndu;
    const unsigned nk = 1U + 2U * nlag;
    const unsigned nrows = (nc > 0U) ? nu : 1U;
#if GEAR_FIXED_POINT
    /* Check that everything fits before anything is written. */
    uint8_t shift[GEAR_GPC_NU_MAX];
    for (unsigned i = 0U; i < nu; i++) {
        double vmax = 0.0;
        for (unsigned j = 0U; j < nk; j++) {
            const double v = gpc_abs(gpc_gain(dsp, i, j));
            vmax = (v > vmax) ? v : vmax;
        }
        const unsigned sh = gpc_shift_for(vmax, 28U); /* gear_num.h: mantissa < 2^28 */
        if (sh < 1U) {
            return -GEAR_ERANGE;
        }
        shift[i] = (uint8_t)sh;
    }
    double hmax = 0.0;
    double imax = 0.0;
    for (unsigned c = 0U; c < nc; c++) {
        for (unsigned i = 0U; i < nu; i++) {
            const double h = gpc_abs(gpc_hw(dsp, nu, c, i) / s_norm[c]);
            hmax = (h > hmax) ? h : hmax;
        }
        imax = (1.0 / s_norm[c] > imax) ? 1.0 / s_norm[c] : imax;
    }
    /* wv = sum_c mu_c*hw[c] with |mu_c| <= 2^30 (clamped) and |hw| < 2^28: < 16 * 2^58 = 2^62 */
    const unsigned hw_shift = gpc_shift_for(hmax, 28U);
    const unsigned inv_s_shift = gpc_shift_for(imax, 28U);
    if ((nc > 0U) && ((hw_shift < 1U) || (inv_s_shift < 1U))) {
        return -GEAR_ERANGE;
    }
#endif
    memset(g, 0, sizeof(*g));
    g->nu = (uint8_t)nu;
    g->nlag = (uint8_t)nlag;
    g->nrows = (uint8_t)nrows;
    g->nc = (uint8_t)nc;
    g->qp_iter_max = cfg->qp_iter_max;
    g->u_max = gear_num_from_double(cfg->u_max);
    g->du_max = gear_num_from_double(cfg->du_max);
    g->x_gain = gear_num_from_double(cfg->x_gain);
#if GEAR_FIXED_POINT
    for (unsigned i = 0U; i < nu; i++) {
        g->shift[i] = shift[i];
        for (unsigned j = 0U; j < nk; j++) {
            g->k[i][j] = gpc_mant(gpc_gain(dsp, i, j), shift[i]);
        }
    }
    if (shift[0] <= 31U) {
        g->half0 = (uint32_t)1 << (shift[0] - 1U);
        g->shc0 = (uint8_t)(32U - shift[0]);
    }
    g->hw_shift = (uint8_t)hw_shift;
    g->inv_s_shift = (uint8_t)inv_s_shift;
    g->hw_half = (hw_shift > 0U) ? ((int64_t)1 << (hw_shift - 1U)) : 0;
    g->inv_s_half = (inv_s_shift > 0U) ? ((int64_t)1 << (inv_s_shift - 1U)) : 0;
    for (unsigned c = 0U; c < nc; c++) {
        for (unsigned i = 0U; i < nu; i++) {
            g->hw[c][i] = gpc_mant(gpc_hw(dsp, nu, c, i) / s_norm[c], hw_shift);
        }
        g->inv_s[c] = gpc_mant(1.0 / s_norm[c], inv_s_shift);
    }
#else
    for (unsigned i = 0U; i < nu; i++) {
        for (unsigned j = 0U; j < nk; j++) {
            g->k[i][j] = (gear_real_t)gpc_gain(dsp, i, j);
        }
    }
    for (unsigned c = 0U; c < nc; c++) {
        for (unsigned i = 0U; i < nu; i++) {
            g->hw[c][i] = (gear_real_t)(gpc_hw(dsp, nu, c, i) / s_norm[c]);
        }
        g->inv_s[c] = (gear_real_t)(1.0 / s_norm[c]);
    }
#endif
    gear_gpc_reset(g);
    return 0;
}

void gear_gpc_reset(gear_gpc_t *g)
{
    if (g == NULL) {
        return;
    }
    g->y_prev = 0;
    g->u_prev = 0;
    memset(g->st, 0, sizeof(g->st));
    memset(g->mu, 0, sizeof(g->mu));
    memset(g->wv, 0, sizeof(g->wv));
    g->primed = 0U;
    gpc_update_fast(g);
}

/* Unrolling (and the constant-nu copy of the sweeps below) pays in the float build, whose
 * multipliers and prefix sums then live in FPU registers. Not in the fixed build: its int64
 * sums stay in memory either way, and the unrolled 64-bit code would not fit the Cortex-M0
 * image's 32 KiB of flash (it grew by 6 KB). */
#if defined(__GNUC__) && !defined(__clang__) && !GEAR_FIXED_POINT
#define GPC_UNROLL _Pragma("GCC unroll 8")
#else
#define GPC_UNROLL
#endif
#define GPC_QP_SPECIALISE (!GEAR_FIXED_POINT)

/* One coordinate of Hildreth's method: constraint c, whose value a_c' v is av; updates mu[c]
 * and, when it moves, the prefix sums wv[1..nu] (wv[0] = 0 is a sentinel, so a du row's value
 * wv[c+1] - wv[c] needs no branch for c = 0). */
#if GEAR_FIXED_POINT
static GEAR_ALWAYS_INLINE void gpc_coord(const gear_gpc_t *restrict g, int64_t *restrict wv, int32_t *restrict mu,
                                         const int32_t *restrict z, const int32_t *restrict lo,
                                         const int32_t *restrict hi, unsigned c, int64_t av, unsigned nu,
                                         bool *restrict converged)
{
    /* gear_rshift_round_hu twice, with the rounding terms precomputed and the 32-bit-core shift */
    const int64_t t = gpc_asr(gpc_asr(av + g->hw_half, g->hw_shift) * g->inv_s[c] + g->inv_s_half, g->inv_s_shift);
    const int64_t r = (int64_t)z[c] - t + mu[c];
    const int64_t nm = (r > hi[c]) ? r - hi[c] : ((r < lo[c]) ? r - lo[c] : 0);
    const int32_t nmc = gpc_clamp_sig(nm); /* |mu| <= 2^30 keeps wv below 2^62 */
    const int32_t dl = nmc - mu[c];
    if (dl != 0) {
        const int32_t *restrict h = g->hw[c];
        GPC_UNROLL
        for (unsigned i = 0U; i < nu; i++) {
            wv[i + 1U] += (int64_t)dl * h[i];
        }
        mu[c] = nmc;
        /* a few LSB of wobble from the rounding count as converged */
        *converged = *converged && (dl <= 4) && (dl >= -4);
    }
}
#else
static GEAR_ALWAYS_INLINE void gpc_coord(const gear_gpc_t *restrict g, gear_real_t *restrict wv,
                                         gear_real_t *restrict mu, const gear_real_t *restrict z,
                                         const gear_real_t *restrict lo, const gear_real_t *restrict hi, unsigned c,
                                         gear_real_t av, unsigned nu, bool *restrict converged)
{
    const gear_real_t r = z[c] - av * g->inv_s[c] + mu[c];
    const gear_real_t nm = (r > hi[c]) ? r - hi[c] : ((r < lo[c]) ? r - lo[c] : (gear_real_t)0);
    const gear_real_t dl = nm - mu[c];
    if ((dl > (gear_real_t)0) || (dl < (gear_real_t)0)) {
        const gear_real_t *restrict h = g->hw[c];
        GPC_UNROLL
        for (unsigned i = 0U; i < nu; i++) {
            wv[i + 1U] += dl * h[i];
        }
        mu[c] = nm;
        /* 1e-7 in normalised units (s_c ~ 3): ~3e-7 torque, far below one LSB */
        *converged = *converged && (dl <= (gear_real_t)1e-7) && (dl >= (gear_real_t)-1e-7);
    }
}
#endif

/* The sweeps of Hildreth's method (at most g->qp_iter_max), on local copies of the multipliers
 * and prefix sums (no aliasing with g, so they stay in registers where the target has enough).
 * Inlined with a constant nu for the default horizon: the loops then unroll completely. The du
 * rows and the u-level rows are two loops, so no coordinate tests which kind it is. */
#if GEAR_FIXED_POINT
typedef int64_t gpc_acc_t;
#else
typedef gear_real_t gpc_acc_t;
#endif
static GEAR_ALWAYS_INLINE uint16_t gpc_sweeps(gear_gpc_t *g, const gear_real_t *z, const gear_real_t *lo,
                                              const gear_real_t *hi, unsigned nu, bool *converged_out)
{
#if GEAR_FIXED_POINT
    /* In place: local int64 copies would not fit the core registers, and GCC moves spilled
     * 64-bit values through the FPU's d registers on Cortex-M4, which the fixed build's step must
     * not touch (tests/test_arm_images.py). */
    gpc_acc_t *restrict wv = g->wv;
    gear_real_t *restrict mu = g->mu;
#else
    gpc_acc_t wv[GEAR_GPC_NU_MAX + 1U];
    gear_real_t mu[GEAR_GPC_NC_MAX];
    wv[0] = 0;
    GPC_UNROLL
    for (unsigned i = 0U; i < nu; i++) {
        wv[i + 1U] = g->wv[i + 1U];
        mu[i] = g->mu[i];
        mu[nu + i] = g->mu[nu + i];
    }
#endif
    const uint16_t it_max = g->qp_iter_max;
    uint16_t it = 0U;
    bool converged = false;
    while ((it < it_max) && !converged) {
        it++;
        converged = true;
        GPC_UNROLL
        for (unsigned c = 0U; c < nu; c++) { /* |du(t+c)|: a_c' v = v_c */
            gpc_coord(g, wv, mu, z, lo, hi, c, wv[c + 1U] - wv[c], nu, &converged);
        }
        GPC_UNROLL
        for (unsigned c = 0U; c < nu; c++) { /* |u(t+c)|: a' v = v_0 + ... + v_c */
            gpc_coord(g, wv, mu, z, lo, hi, nu + c, wv[c + 1U], nu, &converged);
        }
    }
#if !GEAR_FIXED_POINT
    GPC_UNROLL
    for (unsigned i = 0U; i < nu; i++) {
        g->wv[i + 1U] = wv[i + 1U];
        g->mu[i] = mu[i];
        g->mu[nu + i] = mu[nu + i];
    }
#endif
    *converged_out = converged;
    return it;
}

/* Hildreth's method on the normalised two-sided constraints lo_c <= a_c' U / s_c <= hi_c;
 * returns the first move. The dual matrix is not formed: with v = sum_c mu_c H^-1 a_c / s_c
 * (U = U* - v), constraint c's value is z_c - a_c' v / s_c, and a change of mu_c moves v along
 * hv[c]. Bounded: at most qp_iter_max sweeps of nc coordinates, each O(nu). */
GPC_NOINLINE static gear_real_t gpc_qp(gear_gpc_t *g, const gear_real_t *ustar, uint16_t *iterations,
                                       uint8_t *capped)
{
    const unsigned nu = g->nu;
    const unsigned nc = g->nc;
    gear_real_t z[GEAR_GPC_NC_MAX];
    gear_real_t lo[GEAR_GPC_NC_MAX];
    gear_real_t hi[GEAR_GPC_NC_MAX];
    bool feasible = true;
#if GEAR_FIXED_POINT
    int64_t cum = 0;
    for (unsigned i = 0U; i < nu; i++) {
        cum += ustar[i];
        z[i] = ustar[i];
        lo[i] = -g->du_max;
        hi[i] = g->du_max;
        z[nu + i] = gear_sat32(cum);
        lo[nu + i] = gear_sat32(-(int64_t)g->u_max - g->u_prev);
        hi[nu + i] = gear_sat32((int64_t)g->u_max - g->u_prev);
    }
#else
    gear_real_t cum = (gear_real_t)0;
    for (unsigned i = 0U; i < nu; i++) {
        cum += ustar[i];
        z[i] = ustar[i];
        lo[i] = -g->du_max;
        hi[i] = g->du_max;
        z[nu + i] = cum;
        lo[nu + i] = -g->u_max - g->u_prev;
        hi[nu + i] = g->u_max - g->u_prev;
    }
#endif
    for (unsigned c = 0U; c < nc; c++) {
        feasible = feasible && (z[c] >= lo[c]) && (z[c] <= hi[c]);
    }
    if (feasible) {
        /* No constraint active: the unconstrained solution, exactly; the warm start is void. */
        memset(g->mu, 0, sizeof(g->mu));
        memset(g->wv, 0, sizeof(g->wv));
        return ustar[0];
    }
    for (unsigned c = 0U; c < nc; c++) {
#if GEAR_FIXED_POINT
        z[c] = gear_sat32(gear_rshift_round_hu((int64_t)z[c] * g->inv_s[c], g->inv_s_shift));
        lo[c] = gear_sat32(gear_rshift_round_hu((int64_t)lo[c] * g->inv_s[c], g->inv_s_shift));
        hi[c] = gear_sat32(gear_rshift_round_hu((int64_t)hi[c] * g->inv_s[c], g->inv_s_shift));
#else
        z[c] *= g->inv_s[c];
        lo[c] *= g->inv_s[c];
        hi[c] *= g->inv_s[c];
#endif
    }
    bool converged = false;
    uint16_t it;
#if GPC_QP_SPECIALISE
    if (nu == 5U) {
        it = gpc_sweeps(g, z, lo, hi, 5U, &converged); /* the default horizon, unrolled */
    } else {
        it = gpc_sweeps(g, z, lo, hi, nu, &converged);
    }
#else
    it = gpc_sweeps(g, z, lo, hi, nu, &converged);
#endif
    *iterations = it;
    *capped = (uint8_t)!converged;
#if GEAR_FIXED_POINT
    return gear_sat32((int64_t)ustar[0] - gear_rshift_round_hu(g->wv[1], g->hw_shift));
#else
    return ustar[0] - g->wv[1];
#endif
}

/* The constrained rest of a step: the other rows of the law, the QP, the clips. A separate
 * function (called from gpc_step_inl), so the unconstrained step needs no stack frame. */
gear_real_t gear_gpc_step_qp_(gear_gpc_t *g, gear_real_t du_unc, gear_real_t e, gear_real_t dy, gear_real_t da,
                              gear_real_t u_applied)
{
    gear_real_t ustar[GEAR_GPC_NU_MAX];
    ustar[0] = du_unc;
    for (unsigned i = 1U; i < g->nrows; i++) {
        ustar[i] = gpc_row(g, i, e, dy, da);
    }
    uint16_t it = 0U;
    uint8_t capped = 0U;
    const gear_real_t du = gpc_clamp(gpc_qp(g, ustar, &it, &capped), g->du_max);
#if GEAR_FIXED_POINT
    const int32_t u_raw = gear_add_sat(u_applied, du);
#else
    const gear_real_t u_raw = u_applied + du;
#endif
    const gear_real_t u = gpc_clamp(u_raw, g->u_max);
    const bool sat = (u > u_raw) || (u < u_raw) || (du > du_unc) || (du < du_unc);
    g->qp_iterations = it;
    g->qp_flags = (uint16_t)((sat ? GEAR_STEP_FLAG_SATURATED : 0U) | ((capped != 0U) ? GEAR_STEP_FLAG_QP_CAPPED : 0U) |
                        ((it > 0U) ? GEAR_STEP_FLAG_QP_ACTIVE : 0U));
    return u;
}

gear_real_t gear_gpc_step(gear_gpc_t *g, gear_real_t x, gear_real_t y, gear_real_t w, gear_real_t u_applied,
                          gear_gpc_info_t *info)
{
    uint16_t flags = 0U;
    uint16_t it = 0U;
    gear_real_t du_unc = 0;
    const gear_real_t u = gpc_step_inl(g, x, y, w, u_applied, &flags, &it, &du_unc);
    if (info != NULL) {
        info->du_unc = du_unc;
        info->iterations = it;
        info->capped = (uint8_t)(((flags & GEAR_STEP_FLAG_QP_CAPPED) != 0U) ? 1U : 0U);
        info->saturated = (uint8_t)(((flags & GEAR_STEP_FLAG_SATURATED) != 0U) ? 1U : 0U);
    }
    return u;
}
