/* gear_gpc.c: GPC design (double, init only) and step (float or fixed). See gear_gpc.h. */
#include "gear_gpc.h"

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

/* Cholesky inverse of the symmetric n x n matrix h (overwritten by its inverse).
 * Returns -GEAR_ESINGULAR unless h is positive definite with a sane condition. */
static int gpc_spd_inverse(double h[GEAR_GPC_NU_MAX][GEAR_GPC_NU_MAX], unsigned n)
{
    double l[GEAR_GPC_NU_MAX][GEAR_GPC_NU_MAX] = {{0.0}};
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
    gear_gpc_design_t ds;
    const int rc = gear_gpc_design(cfg, &ds);
    if (rc != 0) {
        return rc;
    }
    const unsigned nu = ds.nu;
    const unsigned nc = (cfg->constrained != 0U) ? 2U * nu : 0U;
    double s_norm[GEAR_GPC_NC_MAX];
    for (unsigned c = 0U; c < nc; c++) {
        const double pcc = gpc_pair(&ds, nu, c, c);
        if (!(pcc > 0.0)) {
            return -GEAR_ESINGULAR;
        }
        s_norm[c] = gpc_sqrt(pcc);
    }
    /* Gains per row in the transposed-form layout [kw, kdy0, kdu0, kdy1, kdu1, ...]. */
    const unsigned nlag = (ds.ndy > ds.ndu) ? ds.ndy : ds.ndu;
    const unsigned nk = 1U + 2U * nlag;
    const unsigned nrows = (nc > 0U) ? nu : 1U;
#if GEAR_FIXED_POINT
    /* Check that everything fits before anything is written. */
    uint8_t shift[GEAR_GPC_NU_MAX];
    for (unsigned i = 0U; i < nu; i++) {
        double vmax = 0.0;
        for (unsigned j = 0U; j < nk; j++) {
            const double v = gpc_abs(gpc_gain(&ds, i, j));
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
            const double h = gpc_abs(gpc_hw(&ds, nu, c, i) / s_norm[c]);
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
            g->k[i][j] = gpc_mant(gpc_gain(&ds, i, j), shift[i]);
        }
    }
    g->hw_shift = (uint8_t)hw_shift;
    g->inv_s_shift = (uint8_t)inv_s_shift;
    for (unsigned c = 0U; c < nc; c++) {
        for (unsigned i = 0U; i < nu; i++) {
            g->hw[c][i] = gpc_mant(gpc_hw(&ds, nu, c, i) / s_norm[c], hw_shift);
        }
        g->inv_s[c] = gpc_mant(1.0 / s_norm[c], inv_s_shift);
    }
#else
    for (unsigned i = 0U; i < nu; i++) {
        for (unsigned j = 0U; j < nk; j++) {
            g->k[i][j] = (gear_real_t)gpc_gain(&ds, i, j);
        }
    }
    for (unsigned c = 0U; c < nc; c++) {
        for (unsigned i = 0U; i < nu; i++) {
            g->hw[c][i] = (gear_real_t)(gpc_hw(&ds, nu, c, i) / s_norm[c]);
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
}

#if GEAR_FIXED_POINT
/* Signals entering a gain product are clamped to +-8 units (2^30 in Q27): with mantissas
 * below 2^28 a product is below 2^58 and the three of a row update below 2^60. */
#define SIG_CLAMP ((int64_t)1 << 30)

static int32_t gpc_clamp_sig(int64_t v) { return (int32_t)((v > SIG_CLAMP) ? SIG_CLAMP : ((v < -SIG_CLAMP) ? -SIG_CLAMP : v)); }

/* Row i of the transposed-form law; advances the row's states. */
static inline int32_t gpc_row(gear_gpc_t *g, unsigned i, int32_t e, int32_t dy, int32_t da)
{
    const int32_t *k = g->k[i];
    int32_t *st = g->st[i];
    const unsigned sh = g->shift[i];
    const unsigned ns = (unsigned)g->nlag - 1U;
    const int64_t acc = (int64_t)k[0] * e + (int64_t)k[1] * dy + (int64_t)k[2] * da;
    const int64_t du = gear_rshift_round_hu(acc, sh) + st[0]; /* st[0] = 0 when ns = 0 */
    const int32_t *kj = &k[3];
    for (unsigned j = 0U; j < ns; j++, kj += 2) {
        const int64_t t = (int64_t)kj[0] * dy + (int64_t)kj[1] * da;
        st[j] = gear_sat32(gear_rshift_round_hu(t, sh) + st[j + 1U]); /* st[ns] = 0 */
    }
    return gear_sat32(du);
}
#else
static inline gear_real_t gpc_row(gear_gpc_t *g, unsigned i, gear_real_t e, gear_real_t dy, gear_real_t da)
{
    const gear_real_t *k = g->k[i];
    gear_real_t *st = g->st[i];
    const unsigned ns = (unsigned)g->nlag - 1U;
    const gear_real_t du = k[0] * e + k[1] * dy + k[2] * da + st[0]; /* st[0] = 0 when ns = 0 */
    const gear_real_t *kj = &k[3];
    for (unsigned j = 0U; j < ns; j++, kj += 2) {
        st[j] = kj[0] * dy + kj[1] * da + st[j + 1U]; /* st[ns] = 0: the sentinel */
    }
    return du;
}
#endif

static gear_real_t gpc_clamp(gear_real_t v, gear_real_t lim)
{
    return (v > lim) ? lim : ((v < -lim) ? -lim : v);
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
    gear_real_t *mu = g->mu;
    uint16_t it = 0U;
    bool converged = false;
    while ((it < g->qp_iter_max) && !converged) {
        it++;
        converged = true;
        for (unsigned c = 0U; c < nc; c++) {
            /* a_c' v: v_c = wv_c - wv_{c-1} for a du row, wv_{c-nu} for a u-level row */
#if GEAR_FIXED_POINT
            int64_t *wv = g->wv;
            const int64_t av = (c < nu) ? ((c > 0U) ? wv[c] - wv[c - 1U] : wv[0]) : wv[c - nu];
            const int64_t t = gear_rshift_round_hu(gear_rshift_round_hu(av, g->hw_shift) * g->inv_s[c],
                                                   g->inv_s_shift);
            const int64_t r = (int64_t)z[c] - t + mu[c];
            const int64_t nm = (r > hi[c]) ? r - hi[c] : ((r < lo[c]) ? r - lo[c] : 0);
            const int32_t nmc = gpc_clamp_sig(nm); /* |mu| <= 2^30 keeps wv below 2^62 */
            const int32_t dl = nmc - mu[c];
            if (dl != 0) {
                const int32_t *h = g->hw[c];
                for (unsigned i = 0U; i < nu; i++) {
                    wv[i] += (int64_t)dl * h[i];
                }
                mu[c] = nmc;
                /* a few LSB of wobble from the rounding count as converged */
                converged = converged && (dl <= 4) && (dl >= -4);
            }
#else
            gear_real_t *wv = g->wv;
            const gear_real_t av = (c < nu) ? ((c > 0U) ? wv[c] - wv[c - 1U] : wv[0]) : wv[c - nu];
            const gear_real_t r = z[c] - av * g->inv_s[c] + mu[c];
            const gear_real_t nm = (r > hi[c]) ? r - hi[c] : ((r < lo[c]) ? r - lo[c] : (gear_real_t)0);
            const gear_real_t dl = nm - mu[c];
            if ((dl > (gear_real_t)0) || (dl < (gear_real_t)0)) {
                const gear_real_t *h = g->hw[c];
                for (unsigned i = 0U; i < nu; i++) {
                    wv[i] += dl * h[i];
                }
                mu[c] = nm;
                /* 1e-7 in normalised units (s_c ~ 3): ~3e-7 torque, far below one LSB */
                converged = converged && (dl <= (gear_real_t)1e-7) && (dl >= (gear_real_t)-1e-7);
            }
#endif
        }
    }
    *iterations = it;
    *capped = (uint8_t)!converged;
#if GEAR_FIXED_POINT
    return gear_sat32((int64_t)ustar[0] - gear_rshift_round_hu(g->wv[0], g->hw_shift));
#else
    return ustar[0] - g->wv[0];
#endif
}

/* The constrained rest of a step: the other rows of the law, the QP, the clips, info. A
 * separate (tail-called) function, so the unconstrained step needs no stack frame. */
GPC_NOINLINE static gear_real_t gpc_step_constrained(gear_gpc_t *g, gear_real_t du_unc, gear_real_t e,
                                                     gear_real_t dy, gear_real_t da, gear_real_t u_applied,
                                                     gear_gpc_info_t *info)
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
    if (info != NULL) {
        info->du_unc = du_unc;
        info->iterations = it;
        info->capped = capped;
        info->saturated = (uint8_t)((u > u_raw) || (u < u_raw) || (du > du_unc) || (du < du_unc));
    }
    return u;
}

gear_real_t gear_gpc_step(gear_gpc_t *g, gear_real_t x, gear_real_t y, gear_real_t w, gear_real_t u_applied,
                          gear_gpc_info_t *info)
{
    if (g->primed == 0U) {
        /* First step after reset: no history; start from the applied u (bumpless). */
        g->y_prev = y;
        g->u_prev = u_applied;
        g->primed = 1U;
    }
#if GEAR_FIXED_POINT
    const int32_t e = gpc_clamp_sig((int64_t)w - gear_rshift_round_hu((int64_t)g->x_gain * x, GEAR_Q_SIG) - y);
    const int32_t dy = gpc_clamp_sig((int64_t)y - g->y_prev);
    const int32_t da = gpc_clamp_sig((int64_t)u_applied - g->u_prev);
#else
    const gear_real_t e = w - g->x_gain * x - y;
    const gear_real_t dy = y - g->y_prev;
    const gear_real_t da = u_applied - g->u_prev;
#endif
    g->y_prev = y;
    g->u_prev = u_applied;
    const gear_real_t du_unc = gpc_row(g, 0U, e, dy, da);
    if (g->nc == 0U) {
        /* the short path: the unconstrained law and the output clip */
#if GEAR_FIXED_POINT
        const int32_t uu = gear_add_sat(u_applied, du_unc);
#else
        const gear_real_t uu = u_applied + du_unc;
#endif
        const gear_real_t uc = gpc_clamp(uu, g->u_max);
        if (info != NULL) {
            info->du_unc = du_unc;
            info->iterations = 0U;
            info->capped = 0U;
            info->saturated = (uint8_t)((uc > uu) || (uc < uu));
        }
        return uc;
    }
    return gpc_step_constrained(g, du_unc, e, dy, da, u_applied, info);
}
