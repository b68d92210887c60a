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
    cfg->qp_iter_max = 16U;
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

/* Validates cfg; on success *n1 is the effective first costed prediction. */
GPC_INIT_FN static int gpc_check(const gear_gpc_cfg_t *cfg, unsigned *n1, gear_cfg_issue_t *issue)
{
    const int inv = -GEAR_EINVAL;
    if (cfg == NULL) {
        return gpc_refuse(issue, inv, "gpc", 0.0, 0.0, 0.0, "no configuration");
    }
    if ((cfg->na < 1U) || (cfg->na > GEAR_GPC_NA_MAX)) {
        return gpc_refuse(issue, inv, "gpc.na", cfg->na, 1.0, GEAR_GPC_NA_MAX, "degree of A (GEAR_GPC_NA_MAX)");
    }
    if (cfg->nb > GEAR_GPC_NB_MAX) {
        return gpc_refuse(issue, inv, "gpc.nb", cfg->nb, 0.0, GEAR_GPC_NB_MAX, "degree of B (GEAR_GPC_NB_MAX)");
    }
    if (cfg->d > GEAR_GPC_D_MAX) {
        return gpc_refuse(issue, inv, "gpc.d", cfg->d, 0.0, GEAR_GPC_D_MAX, "model dead time (GEAR_GPC_D_MAX)");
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
    if ((cfg->nu < 1U) || (cfg->nu > numax)) {
        return gpc_refuse(issue, inv, "gpc.nu", cfg->nu, 1.0, numax, "control horizon: <= n2 - n1 + 1, GEAR_GPC_NU_MAX");
    }
    if (!gpc_in(cfg->lambda, 1e-12, RANGE_MAX)) {
        return gpc_refuse(issue, inv, "gpc.lambda", cfg->lambda, 1e-12, RANGE_MAX, "control weight");
    }
    if (!gpc_in(cfg->x_gain, 0.0, 10.0)) {
        return gpc_refuse(issue, inv, "gpc.x_gain", cfg->x_gain, 0.0, 10.0, "outer x loop, 1/tau");
    }
    if (!gpc_in(cfg->u_max, 1e-6, 8.0)) {
        return gpc_refuse(issue, inv, "gpc.u_max", cfg->u_max, 1e-6, 8.0, "|u| limit (> 0)");
    }
    if (!gpc_in(cfg->du_max, 1e-6, 8.0)) {
        return gpc_refuse(issue, inv, "gpc.du_max", cfg->du_max, 1e-6, 8.0, "|du| limit per sample (> 0)");
    }
    if (cfg->constrained > 1U) {
        return gpc_refuse(issue, inv, "gpc.constrained", cfg->constrained, 0.0, 1.0, "0 or 1");
    }
    if ((cfg->qp_iter_max < 1U) || (cfg->qp_iter_max > GEAR_GPC_QP_ITER_MAX)) {
        return gpc_refuse(issue, inv, "gpc.qp_iter_max", cfg->qp_iter_max, 1.0, GEAR_GPC_QP_ITER_MAX,
                          "QP working-set changes per step (GEAR_GPC_QP_ITER_MAX)");
    }
    if ((cfg->constrained != 0U) && (cfg->lambda < GPC_QP_LAMBDA_MIN)) {
        return gpc_refuse(issue, -GEAR_ERANGE, "gpc.lambda", cfg->lambda, GPC_QP_LAMBDA_MIN, RANGE_MAX,
                          "constrained GPC: the QP's conditioning bound");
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
    const int rs = gpc_spd_inverse(h, nu); /* h becomes H^-1; out->h is rebuilt below */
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
    double smin, smax; /* sqrt of the extreme diagonal entries of D */
#if GEAR_FIXED_POINT
    uint8_t shift[GEAR_GPC_NU_MAX];
    unsigned d_shift, l_shift;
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
    gpc_prep.smax = gpc_sqrt(dmax);
    gpc_prep.smin = (nc > 0U) ? gpc_sqrt(dmin) : 0.0;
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
        /* |D_ij| <= sqrt(D_ii D_jj) <= dmax; |L_ij| <= sqrt(D_ii / d_j) <= 32 smax/smin for the pivots
         * d_j >= 2^-10 D_jj that are kept. Both below 2^29 (a factor 2 of margin under the 2^30
         * clamp, gear_num.h). */
        gpc_prep.d_shift = gpc_shift_for(dmax, 29U);
        gpc_prep.l_shift = gpc_shift_for(32.0 * gpc_prep.smax / gpc_prep.smin, 29U);
        if ((gpc_prep.d_shift < 8U) || (gpc_prep.l_shift < 8U) || (gpc_prep.d_shift > 40U)) {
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
    g->d_shift = (uint8_t)gpc_prep.d_shift;
    g->l_shift = (uint8_t)gpc_prep.l_shift;
#endif
    for (unsigned c1 = 0U; c1 < nc; c1++) {
        for (unsigned c2 = 0U; c2 < nc; c2++) {
#if GEAR_FIXED_POINT
            g->dq[c1][c2] = gpc_mant(gpc_pair(ds, nu, c1, c2), gpc_prep.d_shift);
#else
            g->dq[c1][c2] = (gear_real_t)gpc_pair(ds, nu, c1, c2);
#endif
        }
#if GEAR_FIXED_POINT
        g->dthr[c1] = g->dq[c1][c1] >> 10;
#else
        g->dthr[c1] = g->dq[c1][c1] * (gear_real_t)(1.0 / 1024.0);
#endif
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
    g->qp_flags = 0U;
    g->qp_iterations = 0U;
    memset(g->z, 0, sizeof(g->z));
    g->primed = 0U;
    gpc_update_fast(g);
}

/* ================================================================ the QP (dual active set) */

/* Vectors of the QP (constraint values, multipliers, right-hand sides): gear_real_t (fixed: Q27,
 * stored values clamped to +-2^30). A dot product of a matrix row with a vector: qacc_t. */
#if GEAR_FIXED_POINT
/* The QP's 32 x 32 -> 64 products: gear_mul64, as a function on ARMv6-M (flash, see QP_FN). */
#if defined(__ARM_ARCH_6M__)
__attribute__((noinline)) static int64_t qp_mul(int32_t a, int32_t b) { return gear_mul64(a, b); }
#else
static GEAR_ALWAYS_INLINE int64_t qp_mul(int32_t a, int32_t b) { return gear_mul64(a, b); }
#endif
typedef int64_t qacc_t;
typedef int64_t qval_t; /* a constraint value (Q27, unclamped: only compared) */
#define QP_CLAMP ((int32_t)1 << 30)
#define QP_SH 4U            /* the QP's vectors are in Q(27 - QP_SH) = Q23: range +-128 at the clamp */
#define QP_TOL ((int64_t)8) /* 2^-20 in Q23: 0.1 torque LSB */
#define QP_BETA_TOL ((int32_t)1 << 17) /* 2^-10 in Q27: a combination coefficient that counts */
_Static_assert(GEAR_GPC_NU_MAX <= 8, "a QP dot product of <= 8 products < 2^60 stays below 2^63");
_Static_assert(GEAR_GPC_NC_MAX <= 16, "the working-set mask is 16 bits");
#else
typedef gear_real_t qacc_t;
typedef gear_real_t qval_t;
#define QP_TOL ((gear_real_t)9.5367431640625e-07) /* 2^-20 */
#define QP_BETA_TOL ((gear_real_t)9.765625e-04)      /* 2^-10 */
#endif

/* The per-solve data (on the stack, about 100 B). */
typedef struct {
    gear_real_t lo0, hi0, ulo, uhi, dmax; /* bounds: row 0, u rows, du rows (+-dmax) */
    gear_real_t r[GEAR_GPC_NU_MAX];    /* z - b of the working set, in factor order */
    gear_real_t y[GEAR_GPC_NU_MAX];    /* L^-1 r */
    gear_real_t lam[GEAR_GPC_NU_MAX];  /* the current (dual-feasible) multipliers */
    gear_real_t lams[GEAR_GPC_NU_MAX]; /* the working set's own solution */
    uint16_t mask;                     /* working-set membership */
    bool range;                        /* fixed: a value was clamped (the result is not exact) */
} qp_ws_t;

#if GEAR_FIXED_POINT
/* (v + 2^(sh-1)) >> sh for 1 <= sh < 63 (rounding, ties up). */
static GEAR_ALWAYS_INLINE int64_t qp_rsh(int64_t v, unsigned sh) { return gpc_asr(v + ((int64_t)1 << (sh - 1U)), sh); }

/* Stores a Q value, clamped to +-2^30 (and flagged). */
static GEAR_ALWAYS_INLINE int32_t qp_store(qp_ws_t *w, int64_t v)
{
    if ((v > QP_CLAMP) || (v < -QP_CLAMP)) {
        w->range = true;
        return (v > 0) ? QP_CLAMP : -QP_CLAMP;
    }
    return (int32_t)v;
}

/* 1/d for a pivot mantissa d (value d * 2^-dsh, 0 < d < 2^31): *m in [2^30, 2^31) and *sh with
 * 1/value = m * 2^-sh. One 64/32-bit division. */
static void qp_recip(int32_t d, unsigned dsh, int32_t *m, uint8_t *sh)
{
    uint32_t dn = (uint32_t)d;
    unsigned e = 0U;
    while (dn < 0x40000000U) { /* at most 30 steps; d >= 1 */
        dn <<= 1;
        e++;
    }
    uint64_t q = ((uint64_t)1 << 61) / dn; /* (2^30, 2^31] */
    unsigned s = 61U - dsh - e;
    if (q >= ((uint64_t)1 << 31)) {
        q >>= 1;
        s--;
    }
    *m = (int32_t)q;
    *sh = (uint8_t)s;
}
#endif

/* The bound of constraint c on side sd (+1 upper, -1 lower). */
static inline gear_real_t qp_bound(const gear_gpc_t *g, const qp_ws_t *w, unsigned c, int sd)
{
    if (c == 0U) {
        return (sd > 0) ? w->hi0 : w->lo0;
    }
    if (c < g->nu) {
        return (sd > 0) ? w->dmax : -w->dmax;
    }
    return (sd > 0) ? w->uhi : w->ulo;
}

/* a_c'U for the multipliers lam of the working set: z_c - sum_k D[c][ws_k] lam_k. */
QP_FN static qval_t qp_value(const gear_gpc_t *g, unsigned c, const gear_real_t *lam)
{
    const gear_qm_t *dc = g->dq[c];
#if GEAR_FIXED_POINT
    qacc_t acc = 0;
    for (unsigned k = 0U; k < g->nw; k++) {
        acc += qp_mul(dc[g->ws[k]], lam[k]);
    }
    return (int64_t)g->z[c] - qp_rsh(acc, g->d_shift);
#else
    qacc_t acc = g->z[c];
    for (unsigned k = 0U; k < g->nw; k++) {
        acc = GEAR_FMA(-dc[g->ws[k]], lam[k], acc);
    }
    return acc;
#endif
}

/* y_k = r_k - sum_{i<k} L[k][i] y_i for k = from..nw-1. */
QP_FN static void qp_forward(const gear_gpc_t *g, qp_ws_t *w, unsigned from)
{
    for (unsigned k = from; k < g->nw; k++) {
        const gear_qm_t *lk = g->l[k];
#if GEAR_FIXED_POINT
        qacc_t acc = 0;
        for (unsigned i = 0U; i < k; i++) {
            acc += qp_mul(lk[i], w->y[i]);
        }
        w->y[k] = qp_store(w, (int64_t)w->r[k] - qp_rsh(acc, g->l_shift));
#else
        qacc_t acc = w->r[k];
        for (unsigned i = 0U; i < k; i++) {
            acc = GEAR_FMA(-lk[i], w->y[i], acc);
        }
        w->y[k] = acc;
#endif
    }
}

/* out = L^-T diag(d)^-1 y: the working set's multipliers (y in Q27, extra = 0), or beta for
 * y = L^-1 D_Wc in D's format (fixed: extra = d_shift - 27, the result is in Q27 again). */
QP_FN static void qp_backsolve(const gear_gpc_t *g, qp_ws_t *w, const gear_real_t *y, gear_real_t *out, int extra)
{
#if !GEAR_FIXED_POINT
    (void)extra;
#endif
    for (unsigned kk = g->nw; kk > 0U; kk--) {
        const unsigned k = kk - 1U;
#if GEAR_FIXED_POINT
        const int64_t wk = qp_rsh(qp_mul(y[k], g->inv_d_m[k]), (unsigned)((int)g->inv_d_sh[k] + extra));
        qacc_t acc = 0;
        for (unsigned j = k + 1U; j < g->nw; j++) {
            acc += qp_mul(g->l[j][k], out[j]);
        }
        out[k] = qp_store(w, wk - qp_rsh(acc, g->l_shift));
#else
        (void)w;
        qacc_t acc = y[k] * g->inv_d[k];
        for (unsigned j = k + 1U; j < g->nw; j++) {
            acc = GEAR_FMA(-g->l[j][k], out[j], acc);
        }
        out[k] = acc;
#endif
    }
}

/* Appends constraint c on side sd with r_c = z_c - b_c: the new row of L, its pivot and y.
 * Returns false (nothing appended) when c is linearly dependent on the working set (normalised
 * pivot below 2^-10); t then holds L^-1 D_Wc (in D's format) for the dependent step. */
QP_FN static bool qp_append(gear_gpc_t *g, qp_ws_t *w, unsigned c, int sd, gear_real_t rc, gear_qm_t *t)
{
    const unsigned k = g->nw;
    const gear_qm_t *dc = g->dq[c];
    gear_qm_t *lk = g->l[k];
#if GEAR_FIXED_POINT
    const unsigned lsh = g->l_shift;
    for (unsigned i = 0U; i < k; i++) {
        qacc_t acc = 0;
        for (unsigned j = 0U; j < i; j++) {
            acc += qp_mul(g->l[i][j], t[j]);
        }
        t[i] = qp_store(w, (int64_t)dc[g->ws[i]] - qp_rsh(acc, lsh));
    }
    qacc_t acc = 0;
    for (unsigned i = 0U; i < k; i++) {
        /* L[k][i] = t_i / d_i in L's format: t (2^-dsh) * m (2^-sh) -> 2^-lsh */
        lk[i] = qp_store(w, qp_rsh(qp_mul(t[i], g->inv_d_m[i]), (unsigned)g->d_shift + g->inv_d_sh[i] - lsh));
        acc += qp_mul(lk[i], t[i]);
    }
    const int64_t dk = (int64_t)dc[c] - qp_rsh(acc, lsh);
    if (dk < (int64_t)g->dthr[c]) {
        return false;
    }
    qp_recip((int32_t)dk, g->d_shift, &g->inv_d_m[k], &g->inv_d_sh[k]);
#else
    (void)w;
    for (unsigned i = 0U; i < k; i++) {
        qacc_t acc = dc[g->ws[i]];
        for (unsigned j = 0U; j < i; j++) {
            acc = GEAR_FMA(-g->l[i][j], t[j], acc);
        }
        t[i] = acc;
    }
    qacc_t acc = dc[c];
    for (unsigned i = 0U; i < k; i++) {
        lk[i] = t[i] * g->inv_d[i];
        acc = GEAR_FMA(-lk[i], t[i], acc);
    }
    if (!(acc >= g->dthr[c])) {
        return false;
    }
    g->inv_d[k] = (gear_real_t)1 / acc;
#endif
    g->ws[k] = (uint8_t)c;
    g->side[k] = (int8_t)sd;
    w->r[k] = rc;
    w->mask = (uint16_t)(w->mask | (1U << c));
    g->nw = (uint8_t)(k + 1U);
    qp_forward(g, w, k);
    return true;
}

/* Removes the working-set entry at position p: the rows after it are appended again (their L
 * rows, pivots and y change; the rows before stay). lam follows the positions. */
QP_FN static void qp_remove(gear_gpc_t *g, qp_ws_t *w, unsigned p)
{
    const unsigned n = g->nw;
    uint8_t ws[GEAR_GPC_NU_MAX];
    int8_t sd[GEAR_GPC_NU_MAX];
    gear_real_t r[GEAR_GPC_NU_MAX];
    gear_real_t lam[GEAR_GPC_NU_MAX];
    unsigned m = 0U;
    for (unsigned k = p + 1U; k < n; k++, m++) {
        ws[m] = g->ws[k];
        sd[m] = g->side[k];
        r[m] = w->r[k];
        lam[m] = w->lam[k];
    }
    w->mask = (uint16_t)(w->mask & ~(1U << g->ws[p]));
    g->nw = (uint8_t)p;
    gear_qm_t t[GEAR_GPC_NU_MAX];
    for (unsigned j = 0U; j < m; j++) {
        w->mask = (uint16_t)(w->mask & ~(1U << ws[j]));
        const unsigned pos = g->nw;
        if (qp_append(g, w, ws[j], sd[j], r[j], t)) {
            w->lam[pos] = lam[j];
        }
        /* else: dependent on a subset of an independent set - only by rounding; dropped */
    }
}

/* The dependent step: c (side sd) is a combination sum_k beta_k a_{ws_k}, beta = D_WW^-1 D_Wc.
 * Moving the multipliers along (-sd*beta, +sd) leaves the primal unchanged and raises the dual
 * objective; step until a multiplier of the working set reaches zero, drop that constraint and
 * take c in with its multiplier. Returns false when nothing blocks (the QP would be infeasible,
 * which the up-front test excludes up to rounding). */
QP_FN static bool qp_dependent(gear_gpc_t *g, qp_ws_t *w, unsigned c, int sd, gear_real_t rc, const gear_qm_t *t)
{
    const unsigned n = g->nw;
    /* beta = L^-T diag(d)^-1 t: a ratio of D's entries, in Q27 (|beta_k| = 1 for a cycle of
     * du and u rows, the only dependence these rows have) */
    gear_real_t beta[GEAR_GPC_NU_MAX];
#if GEAR_FIXED_POINT
    qp_backsolve(g, w, t, beta, (int)g->d_shift - GEAR_Q_SIG);
#else
    qp_backsolve(g, w, t, beta, 0);
#endif
    unsigned jb = n;
    gear_real_t best = 0;
    for (unsigned k = 0U; k < n; k++) {
        const gear_real_t b = (sd > 0) ? beta[k] : -beta[k];
        const bool blocks = (g->side[k] > 0) ? (b > QP_BETA_TOL) : (b < -QP_BETA_TOL);
        if (!blocks) {
            continue;
        }
        const gear_real_t lk = (w->lam[k] >= 0) ? w->lam[k] : -w->lam[k];
        const gear_real_t bk = (b >= 0) ? b : -b;
#if GEAR_FIXED_POINT
        const gear_real_t sk = qp_store(w, (int64_t)(((uint64_t)(uint32_t)lk << GEAR_Q_SIG) / (uint32_t)bk));
#else
        const gear_real_t sk = lk / bk;
#endif
        if ((jb == n) || (sk < best)) {
            jb = k;
            best = sk;
        }
    }
    if (jb == n) {
        return false;
    }
    for (unsigned k = 0U; k < n; k++) {
        const gear_real_t b = (sd > 0) ? beta[k] : -beta[k];
#if GEAR_FIXED_POINT
        w->lam[k] = qp_store(w, (int64_t)w->lam[k] - qp_rsh(qp_mul(best, b), GEAR_Q_SIG));
#else
        w->lam[k] = GEAR_FMA(-best, b, w->lam[k]);
#endif
    }
    qp_remove(g, w, jb);
    gear_qm_t t2[GEAR_GPC_NU_MAX];
    const unsigned pos = g->nw;
    if (!qp_append(g, w, c, sd, rc, t2)) {
        return false;
    }
    w->lam[pos] = (sd > 0) ? best : -best;
    return true;
}

/* The most violated constraint outside the working set for the multipliers w->lam: returns
 * its index (nc when none exceeds QP_TOL) and its side. */
QP_FN static unsigned qp_most_violated(const gear_gpc_t *g, const qp_ws_t *w, int *side)
{
    unsigned cbest = g->nc;
    qval_t vbest = (qval_t)QP_TOL;
    for (unsigned c = 0U; c < g->nc; c++) {
        if ((w->mask & (1U << c)) != 0U) {
            continue;
        }
        const qval_t v = qp_value(g, c, w->lam);
        const qval_t over = v - (qval_t)qp_bound(g, w, c, 1);
        const qval_t under = (qval_t)qp_bound(g, w, c, -1) - v;
        if (over > vbest) {
            vbest = over;
            cbest = c;
            *side = 1;
        } else if (under > vbest) {
            vbest = under;
            cbest = c;
            *side = -1;
        }
    }
    return cbest;
}

static GEAR_ALWAYS_INLINE gear_real_t qp_r(const gear_gpc_t *g, qp_ws_t *w, unsigned c, int sd)
{
#if GEAR_FIXED_POINT
    return qp_store(w, (int64_t)g->z[c] - qp_bound(g, w, c, sd));
#else
    return g->z[c] - qp_bound(g, w, c, sd);
#endif
}

/* The constrained first move for U* = ustar (nu moves, the step's rows) and u_prev = g->u_prev.
 * Fills g->z (the QP's constraint values at U*: fixed build in the QP's format Q23, whose range
 * +-128 under the clamp carries the u rows' sums of up to 8 moves of +-16), solves, and returns
 * the first move (within its exact bound [lo0, hi0], or the infeasible reaction); *flags gets
 * GEAR_STEP_FLAG_QP_* / _INFEASIBLE, *changes the working-set changes. */
QP_FN static gear_real_t gpc_qp(gear_gpc_t *g, const gear_real_t *ustar, uint16_t *flags, uint16_t *changes)
{
    const unsigned nu = g->nu;
    qp_ws_t w;
    w.range = false;
    w.mask = 0U;
    *changes = 0U;
#if GEAR_FIXED_POINT
    const int64_t umax = g->u_max;
    const int64_t dmax = g->du_max;
    const int64_t up = g->u_prev;
    const int64_t hi0 = ((umax - up) < dmax) ? (umax - up) : dmax;
    const int64_t lo0 = ((-umax - up) > -dmax) ? (-umax - up) : -dmax;
    if (lo0 > hi0) {
        g->nw = 0U;
        *flags = GEAR_STEP_FLAG_INFEASIBLE | GEAR_STEP_FLAG_SATURATED;
        return (up > 0) ? -g->du_max : g->du_max;
    }
    /* The unconstrained solution, when it is feasible: exactly (Q27), and the warm start is void. */
    bool feasible = (ustar[0] <= hi0) && (ustar[0] >= lo0);
    int64_t cum = ustar[0];
    for (unsigned i = 1U; i < nu; i++) {
        cum += ustar[i];
        feasible = feasible && (ustar[i] <= dmax) && (ustar[i] >= -dmax) && (cum <= umax - up) && (cum >= -umax - up);
    }
    w.hi0 = (int32_t)qp_rsh(hi0, QP_SH); /* the QP's format */
    w.lo0 = (int32_t)qp_rsh(lo0, QP_SH);
    w.uhi = (int32_t)qp_rsh(umax - up, QP_SH); /* |u_prev| <= u_max + du_max <= 16 here */
    w.ulo = (int32_t)qp_rsh(-umax - up, QP_SH);
    w.dmax = (int32_t)qp_rsh(dmax, QP_SH);
    g->z[0] = (int32_t)qp_rsh(ustar[0], QP_SH);
    cum = ustar[0];
    for (unsigned i = 1U; i < nu; i++) {
        cum += ustar[i]; /* |cum| <= 8 * 2^31 */
        g->z[i] = (int32_t)qp_rsh(ustar[i], QP_SH);
        g->z[nu - 1U + i] = qp_store(&w, qp_rsh(cum, QP_SH));
    }
#else
    const gear_real_t up = g->u_prev;
    const gear_real_t hi0 = ((g->u_max - up) < g->du_max) ? (g->u_max - up) : g->du_max;
    const gear_real_t lo0 = ((-g->u_max - up) > -g->du_max) ? (-g->u_max - up) : -g->du_max;
    if (!(lo0 <= hi0)) {
        g->nw = 0U;
        *flags = GEAR_STEP_FLAG_INFEASIBLE | GEAR_STEP_FLAG_SATURATED;
        return (up > (gear_real_t)0) ? -g->du_max : g->du_max;
    }
    w.hi0 = hi0;
    w.lo0 = lo0;
    w.uhi = g->u_max - up;
    w.ulo = -g->u_max - up;
    w.dmax = g->du_max;
    gear_real_t cum = ustar[0];
    g->z[0] = ustar[0];
    for (unsigned i = 1U; i < nu; i++) {
        cum += ustar[i];
        g->z[i] = ustar[i];
        g->z[nu - 1U + i] = cum;
    }
    bool feasible = true;
    for (unsigned c = 0U; c < g->nc; c++) {
        feasible = feasible && (g->z[c] <= qp_bound(g, &w, c, 1)) && (g->z[c] >= qp_bound(g, &w, c, -1));
    }
#endif
    if (feasible) {
        g->nw = 0U;
        *flags = 0U;
        return ustar[0];
    }
    /* Warm start: the previous working set with its factor (D is constant), r and y anew, the
     * multipliers from zero (dual feasible). */
    for (unsigned k = 0U; k < g->nw; k++) {
        w.r[k] = qp_r(g, &w, g->ws[k], g->side[k]);
        w.lam[k] = 0;
        w.mask = (uint16_t)(w.mask | (1U << g->ws[k]));
    }
    qp_forward(g, &w, 0U);
    const uint16_t cap = g->qp_iter_max;
    uint16_t it = 0U;
    bool capped = false;
    for (;;) {
        qp_backsolve(g, &w, w.y, w.lams, 0);
#ifdef GEAR_QP_TRACE
        GEAR_QP_TRACE(g, &w, it);
#endif
        unsigned blocking = g->nw;
        for (unsigned k = 0U; k < g->nw; k++) {
            if ((g->side[k] > 0) ? (w.lams[k] < 0) : (w.lams[k] > 0)) {
                blocking = k;
                break;
            }
        }
        if (blocking == g->nw) {
            for (unsigned k = 0U; k < g->nw; k++) {
                w.lam[k] = w.lams[k];
            }
            int sd = 1;
            const unsigned c = qp_most_violated(g, &w, &sd);
            if (c == g->nc) {
                break; /* optimal */
            }
            if (it >= cap) {
                capped = true;
                break;
            }
            it++;
            gear_qm_t t[GEAR_GPC_NU_MAX];
            const gear_real_t rc = qp_r(g, &w, c, sd);
            const unsigned pos = g->nw;
            if (qp_append(g, &w, c, sd, rc, t)) {
                w.lam[pos] = 0;
            } else if (!qp_dependent(g, &w, c, sd, rc, t)) {
                capped = true;
                break;
            }
        } else {
            if (it >= cap) {
                capped = true;
                break;
            }
            it++;
            /* step from lam towards lams until the first multiplier of the wrong sign is zero */
            unsigned jb = blocking;
#if GEAR_FIXED_POINT
            int32_t amin = (int32_t)1 << 30; /* alpha in Q30 */
#else
            gear_real_t amin = (gear_real_t)1;
#endif
            for (unsigned k = 0U; k < g->nw; k++) {
                const bool wrong = (g->side[k] > 0) ? (w.lams[k] < 0) : (w.lams[k] > 0);
                if (!wrong) {
                    continue;
                }
#if GEAR_FIXED_POINT
                const int64_t num = (w.lam[k] >= 0) ? w.lam[k] : -(int64_t)w.lam[k];
                const int64_t den = num + ((w.lams[k] >= 0) ? w.lams[k] : -(int64_t)w.lams[k]);
                const int32_t a = (int32_t)(((uint64_t)num << 30) / (uint64_t)den); /* < 2^30: num < den */
#else
                const gear_real_t num = (w.lam[k] >= 0) ? w.lam[k] : -w.lam[k];
                const gear_real_t den = num + ((w.lams[k] >= 0) ? w.lams[k] : -w.lams[k]);
                const gear_real_t a = num / den;
#endif
                if (a < amin) {
                    amin = a;
                    jb = k;
                }
            }
            for (unsigned k = 0U; k < g->nw; k++) {
#if GEAR_FIXED_POINT
                const int64_t step = qp_mul(amin, w.lams[k]) - qp_mul(amin, w.lam[k]); /* < 2^61 */
                w.lam[k] = qp_store(&w, (int64_t)w.lam[k] + qp_rsh(step, 30));
#else
                w.lam[k] = GEAR_FMA(amin, w.lams[k] - w.lam[k], w.lam[k]);
#endif
            }
            qp_remove(g, &w, jb);
        }
    }
    *changes = it;
    /* The first move: its exact bound when row 0 is in the working set, else a_0'U. */
    gear_real_t du;
    if ((w.mask & 1U) != 0U) {
        unsigned k0 = 0U;
        while (g->ws[k0] != 0U) {
            k0++;
        }
        du = (gear_real_t)((g->side[k0] > 0) ? hi0 : lo0);
    } else {
        const qval_t v0 = qp_value(g, 0U, w.lam);
#if GEAR_FIXED_POINT
        const int64_t v27 = v0 * ((int64_t)1 << QP_SH); /* |v0| < 2^40: no overflow */
        du = (int32_t)((v27 > hi0) ? hi0 : ((v27 < lo0) ? lo0 : v27));
#else
        du = (v0 > hi0) ? hi0 : ((v0 < lo0) ? lo0 : v0);
        du = (du >= lo0) ? du : lo0; /* NaN-safe */
#endif
    }
    capped = capped || w.range;
    *flags = (uint16_t)((capped ? GEAR_STEP_FLAG_QP_CAPPED : 0U) | ((g->nw > 0U) ? GEAR_STEP_FLAG_QP_ACTIVE : 0U));
    return du;
}

QP_FN gear_real_t gear_gpc_step_qp_(gear_gpc_t *g, gear_real_t du_unc, const gear_real_t *sig, unsigned n,
                              gear_real_t u_applied)
{
    gear_real_t ustar[GEAR_GPC_NU_MAX];
    ustar[0] = du_unc;
    for (unsigned i = 1U; i < g->nrows; i++) {
        ustar[i] = gpc_row(g, i, sig, n);
    }
    uint16_t flags = 0U;
    uint16_t it = 0U;
    const gear_real_t du = gpc_qp(g, ustar, &flags, &it);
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
        q->ustar[i] = (double)g->z[i] / (double)((int64_t)1 << (GEAR_Q_SIG - QP_SH)); /* Q23 */
#else
        q->ustar[i] = gear_num_to_double(g->z[i]);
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

gear_real_t gear_gpc_qp_solve(gear_gpc_t *g, const gear_real_t *ustar, gear_real_t u_prev, uint16_t *flags,
                              uint16_t *iterations)
{
    if ((g == NULL) || (ustar == NULL) || (g->nc == 0U)) {
        return 0;
    }
    g->u_prev = u_prev;
    uint16_t fl = 0U;
    uint16_t it = 0U;
    const gear_real_t du = gpc_qp(g, ustar, &fl, &it);
    if (flags != NULL) {
        *flags = fl;
    }
    if (iterations != NULL) {
        *iterations = it;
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
