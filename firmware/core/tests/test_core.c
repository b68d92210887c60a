/* Unit tests of the control core; built once per numeric build (GEAR_FIXED_POINT 0/1).
 * Exit status 0 when every check passes; each failure prints its line. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "gear_check.h"
#include "gear_ctrl.h"


static double dabs(double v) { return (v < 0.0) ? -v : v; }

static gear_real_t R(double v) { return gear_num_from_double(v); }
static double D(gear_real_t v) { return gear_num_to_double(v); }

/* Identities of the design that hold for any model: F_j(1) = 1 gives sum_k ky[i][k] = -kw[i];
 * kw[0] is the sum of the first row of K; the defaults give the documented sizes. */
static void test_design_identities(void)
{
    const uint8_t n2s[3] = {10U, 20U, 32U};
    const uint8_t nus[3] = {1U, 5U, 8U};
    const double lams[3] = {1e-3, 0.1, 10.0};
    const uint8_t ds_[3] = {0U, 1U, 3U};
    for (unsigned t = 0U; t < 3U; t++) {
        gear_gpc_cfg_t cfg;
        gear_gpc_default_cfg(&cfg);
        cfg.n2 = n2s[t];
        cfg.nu = nus[t];
        cfg.lambda = lams[t];
        cfg.d = ds_[t];
        static gear_gpc_design_t ds;
        CHECK(gear_gpc_design(&cfg, &ds) == 0);
        CHECK(ds.rows == (uint8_t)(cfg.n2 - cfg.d));
        CHECK(ds.ndu == (uint8_t)(cfg.nb + cfg.d));
        double ksum = 0.0;
        for (unsigned r = 0U; r < ds.rows; r++) {
            ksum += ds.k_row[r];
        }
        CHECK(dabs(ksum - ds.kw[0]) <= 1e-9 * dabs(ds.kw[0]));
        for (unsigned i = 0U; i < ds.nu; i++) {
            double s = ds.kw[i];
            double mag = dabs(ds.kw[i]);
            for (unsigned k = 0U; k <= ds.ndy; k++) {
                s += ds.ky[i][k];
                mag += dabs(ds.ky[i][k]);
            }
            CHECK(dabs(s) <= 1e-10 * mag);
        }
        /* (H^-1) symmetric */
        for (unsigned i = 0U; i < ds.nu; i++) {
            for (unsigned k = 0U; k < ds.nu; k++) {
                CHECK(dabs(ds.hinv[i][k] - ds.hinv[k][i]) <= 1e-9 * dabs(ds.hinv[i][i]));
            }
        }
    }
}

/* With lambda -> 0, Nu = 1, N1 = N2 = 1, d = 0, the GPC is the one-step minimum-variance
 * law: du = (w - yhat_free(t+1)) / g0 with g0 = b0, so kw = 1/b0. */
static void test_one_step_law(void)
{
    gear_gpc_cfg_t cfg;
    gear_gpc_default_cfg(&cfg);
    cfg.n1 = 1U;
    cfg.n2 = 1U;
    cfg.nu = 1U;
    cfg.lambda = 1e-12;
    static gear_gpc_design_t ds;
    CHECK(gear_gpc_design(&cfg, &ds) == 0);
    CHECK(dabs(ds.kw[0] - 1.0 / cfg.b[0]) <= 1e-6 * (1.0 / cfg.b[0]));
    /* F_1 = z(1 - Atilde): ky = -kw * F_1 */
    const double at1 = cfg.a[1] - 1.0;
    const double at2 = cfg.a[2] - cfg.a[1];
    const double at3 = -cfg.a[2];
    CHECK(dabs(ds.ky[0][0] - ds.kw[0] * at1) <= 1e-9 * dabs(ds.ky[0][0]));
    CHECK(dabs(ds.ky[0][1] - ds.kw[0] * at2) <= 1e-9 * dabs(ds.ky[0][1]));
    CHECK(dabs(ds.ky[0][2] - ds.kw[0] * at3) <= 1e-9 * dabs(ds.ky[0][2]));
    /* G_1 = b0 + b1 z^-1: the du(t-1) term is -kw * b1 */
    CHECK(dabs(ds.kdu[0][0] + ds.kw[0] * cfg.b[1]) <= 1e-9 * dabs(ds.kdu[0][0]));
}

/* cos for the test plant: range reduction and a Taylor series (the core itself needs no libm). */
static double test_cos(double v)
{
    const double two_pi = 6.283185307179586;
    double r = v - two_pi * (double)(long)(v / two_pi);
    if (r > 3.141592653589793) {
        r -= two_pi;
    }
    const double r2 = r * r;
    double term = 1.0;
    double sum = 1.0;
    for (unsigned n = 1U; n < 14U; n++) {
        term *= -r2 / (double)((2U * n - 1U) * (2U * n));
        sum += term;
    }
    return sum;
}

static void fill(void *p, size_t n) { memset(p, 0xA5, n); }

/* Every out-of-range field: a negative code and the state untouched. */
static void test_bad_configs(void)
{
    static gear_ctrl_t c;
    static gear_ctrl_t ref;
    gear_ctrl_cfg_t good;
    gear_ctrl_default_cfg(&good);
    for (unsigned t = 0U; t < 26U; t++) {
        gear_ctrl_cfg_t cfg = good;
        switch (t) {
        case 0: cfg.gpc.na = 0U; break;
        case 1: cfg.gpc.na = GEAR_GPC_NA_MAX + 1U; break;
        case 2: cfg.gpc.nb = GEAR_GPC_NB_MAX + 1U; break;
        case 3: cfg.gpc.d = GEAR_GPC_D_MAX + 1U; break;
        case 4: cfg.gpc.n2 = GEAR_GPC_N2_MAX + 1U; break;
        case 5: cfg.gpc.nu = 0U; break;
        case 6: cfg.gpc.nu = GEAR_GPC_NU_MAX + 1U; break;
        case 7: cfg.gpc.lambda = 0.0; break;
        case 8: cfg.gpc.lambda = -1.0; break;
        case 9: cfg.gpc.a[0] = 2.0; break;
        case 10: cfg.gpc.b[0] = 0.0; cfg.gpc.b[1] = 0.0; break;
        case 11: cfg.gpc.u_max = 0.0; break;
        case 12: cfg.gpc.qp_iter_max = 0U; break;
        case 13: cfg.gpc.qp_iter_max = GEAR_GPC_QP_ITER_MAX + 1U; break;
        case 14: cfg.gpc.n1 = 15U; cfg.gpc.n2 = 10U; break;
        case 15: cfg.smc.k = -1.0; break;
        case 16: cfg.smc.phi = 0.0; break;
        case 17: cfg.smc.lambda = 0.0; break;
        case 18: cfg.smc.law = (gear_smc_law_t)7; break;
        case 19: cfg.mode = (gear_mode_t)9; break;
        case 20: cfg.gpc.a[1] = 1.0 / 0.0 * 0.0; break; /* NaN */
        case 21: cfg.gpc.lambda = 1.0 / 0.0; break;     /* +Inf */
        case 22: cfg.gpc.x_gain = -0.1; break;
        case 23: cfg.gpc.constrained = 2U; break;
        case 24: cfg.smc.u_max = 1e9; break;
        default: cfg.gpc.du_max = -1.0; break;
        }
        fill(&c, sizeof(c));
        fill(&ref, sizeof(ref));
        const int rc = gear_ctrl_init(&c, &cfg);
        CHECK(rc < 0);
        if (rc >= 0) {
            printf("  bad config case %u accepted\n", t);
        }
        CHECK(memcmp(&c, &ref, sizeof(c)) == 0);
    }
    CHECK(gear_ctrl_init(NULL, &good) == -GEAR_EINVAL);
    CHECK(gear_ctrl_init(&c, NULL) == -GEAR_EINVAL);
    CHECK(gear_ctrl_init(&c, &good) == 0);
    CHECK(gear_ctrl_set_mode(&c, (gear_mode_t)5) == -GEAR_EINVAL);
}

static void test_modes(void)
{
    static gear_ctrl_t c;
    gear_ctrl_cfg_t cfg;
    gear_ctrl_default_cfg(&cfg);
    cfg.mode = GEAR_MODE_OFF;
    CHECK(gear_ctrl_init(&c, &cfg) == 0);
    gear_ctrl_in_t in = {R(0.3), R(0.2), R(0.0), R(0.0)};
    gear_ctrl_out_t out;
    CHECK(gear_ctrl_step(&c, &in, &out) == 0);
    CHECK(dabs(D(out.u)) < 1e-12);
    CHECK(gear_ctrl_set_mode(&c, GEAR_MODE_SMC) == 0);
    CHECK(gear_ctrl_step(&c, &in, &out) == 0);
    /* u = (0.18 - 0.1)*0.2 - 0.1667*0.3 + 0.1667*0.027 - 0.1*sat((0.2 + 0.03)/0.05) */
    const double want = 0.08 * 0.2 - 0.1667 * 0.3 + 0.1667 * 0.027 - 0.1;
    CHECK(dabs(D(out.u) - want) <= 1e-6);
    CHECK(gear_ctrl_set_mode(&c, GEAR_MODE_GPC) == 0);
    CHECK(gear_ctrl_step(&c, &in, &out) == 0);
    CHECK(dabs(D(out.u)) > 1e-4); /* the GPC acts on w - x_gain*x - y != 0 */
    /* first GPC step after the switch is bumpless about u_applied */
    gear_ctrl_reset(&c);
    in.u_applied = R(0.5);
    in.y = R(0.0);
    in.x = R(0.0);
    CHECK(gear_ctrl_step(&c, &in, &out) == 0);
    CHECK(dabs(D(out.u) - 0.5) <= 1e-6);
}

/* SMC law against the formula in double for a grid of states (sat law inside the layer). */
static void test_smc_law(void)
{
    gear_smc_cfg_t cfg;
    gear_smc_default_cfg(&cfg);
    static gear_smc_t s;
    CHECK(gear_smc_init(&s, &cfg) == 0);
    double worst = 0.0;
    for (int ix = -20; ix <= 20; ix++) {
        for (int iy = -10; iy <= 10; iy++) {
            const double x = 0.1 * ix;
            const double y = 0.05 * iy;
            const double sv = y + cfg.lambda * x;
            double sw = sv / cfg.phi;
            sw = (sw > 1.0) ? 1.0 : ((sw < -1.0) ? -1.0 : sw);
            double u = (cfg.c - cfg.lambda) * y - cfg.k3 * x + cfg.k3 * x * x * x - cfg.k * sw;
            u = (u > cfg.u_max) ? cfg.u_max : ((u < -cfg.u_max) ? -cfg.u_max : u);
            uint8_t sat = 0U;
            const double got = D(gear_smc_step(&s, R(x), R(y), &sat));
            worst = (dabs(got - u) > worst) ? dabs(got - u) : worst;
        }
    }
    CHECK(worst <= 2e-6);
    /* sign and tanh options */
    cfg.law = GEAR_SMC_SIGN;
    CHECK(gear_smc_init(&s, &cfg) == 0);
    CHECK(dabs(D(gear_smc_step(&s, R(0.0), R(1e-4), NULL)) - (0.08e-4 - 0.1)) <= 1e-6);
    cfg.law = GEAR_SMC_TANH;
    CHECK(gear_smc_init(&s, &cfg) == 0);
    const double t1 = 1.0 * (27.0 + 1.0) / (27.0 + 9.0); /* v = 1 */
    CHECK(dabs(D(gear_smc_step(&s, R(0.0), R(cfg.phi), NULL)) - (0.08 * cfg.phi - 0.1 * t1)) <= 1e-6);
}

/* Loose constraints: the constrained controller gives bit-identical outputs to the
 * unconstrained one; tight ones: |u| <= u_max, |du| <= du_max, iterations <= budget. */
static void test_constraints(void)
{
    static gear_ctrl_t cu;
    static gear_ctrl_t cc;
    static gear_ctrl_t ct;
    gear_ctrl_cfg_t cfg;
    gear_ctrl_default_cfg(&cfg);
    cfg.gpc.u_max = 8.0;
    CHECK(gear_ctrl_init(&cu, &cfg) == 0);
    cfg.gpc.constrained = 1U;
    cfg.gpc.u_max = 8.0;
    cfg.gpc.du_max = 8.0;
    CHECK(gear_ctrl_init(&cc, &cfg) == 0);
    cfg.gpc.u_max = 0.05;
    cfg.gpc.du_max = 0.002;
    CHECK(gear_ctrl_init(&ct, &cfg) == 0);
    /* Three closed loops on an Euler model of eq. (11) (f_e = 30, the paper's integrator),
     * each engaged from the same chaotic state at tau = 100. */
    double st[3][2] = {{0.01, 0.01}, {0.01, 0.01}, {0.01, 0.01}};
    gear_ctrl_t *cs[3] = {&cu, &cc, &ct};
    gear_real_t ua[3] = {0, 0, 0};
    gear_real_t prev_t = 0;
    unsigned max_it = 0U;
    unsigned active = 0U;
    unsigned capped = 0U;
    int same = 1;
    for (unsigned k = 0U; k < 30000U; k++) {
        const double tau = 0.01 * (double)k;
        const double ph = 0.5 * tau;
        gear_ctrl_out_t o[3];
        for (unsigned n = 0U; n < 3U; n++) {
            double u = 0.0;
            if (k >= 10000U) {
                gear_ctrl_in_t in = {R(st[n][0]), R(st[n][1]), R(0.0), ua[n]};
                CHECK(gear_ctrl_step(cs[n], &in, &o[n]) == 0);
                ua[n] = o[n].u;
                u = D(o[n].u);
            }
            const double x = st[n][0];
            const double y = st[n][1];
            const double f = 0.01 + 0.075 * test_cos(ph);
            st[n][0] = x + 0.01 * y;
            st[n][1] = y + 0.01 * (-0.18 * y + 0.1667 * x - 0.1667 * x * x * x + f + u);
        }
        if (k < 10000U) {
            continue;
        }
        same = same && (memcmp(&o[0].u, &o[1].u, sizeof(o[0].u)) == 0) && (o[1].iterations == 0U);
        CHECK(dabs(D(o[2].u)) <= 0.05 + 1e-7);
        CHECK(dabs(D(o[2].u) - D(prev_t)) <= 0.002 + 1e-7);
        CHECK(o[2].iterations <= cfg.gpc.qp_iter_max);
        max_it = (o[2].iterations > max_it) ? o[2].iterations : max_it;
        active += (o[2].iterations > 0U) ? 1U : 0U;
        capped += ((o[2].flags & GEAR_FLAG_QP_CAPPED) != 0U) ? 1U : 0U;
        prev_t = o[2].u;
    }
    CHECK(same);
    CHECK(active > 100U); /* the tight limits were really exercised */
    CHECK(dabs(st[0][0]) < 2.5); /* the loops stayed bounded */
    printf("  constrained: %u of 20000 steps active, max %u sweeps (budget %u), %u capped\n", active, max_it,
           (unsigned)cfg.gpc.qp_iter_max, capped);
}

#if GEAR_FIXED_POINT
/* Inputs beyond the format saturate, never wrap. */
static void test_fixed_saturation(void)
{
    CHECK(gear_num_from_raw(INT32_MAX) == INT32_MAX);
    CHECK(gear_num_from_raw(INT32_MIN) == INT32_MIN);
    CHECK(gear_num_from_raw(1599999) > 0);
    CHECK(gear_num_from_raw(-1599999) < 0);
    CHECK(gear_num_from_raw(1600000) == INT32_MAX); /* 16 units: just beyond the format */
    CHECK(gear_num_from_raw(-1600001) == INT32_MIN);
    CHECK(gear_num_from_raw(100000) == ((int32_t)1 << 27));
    CHECK(gear_num_from_raw(-1) == -1342); /* -1342.17728 -> -1342 */
    CHECK(gear_num_from_raw(3) == 4027);   /* 4026.53184 -> 4027 */
    for (int32_t raw = -600000; raw <= 600000; raw += 7919) {
        CHECK(gear_num_to_raw(gear_num_from_raw(raw)) == raw);
    }
    CHECK(gear_num_to_raw(INT32_MAX) == 1600000);
    CHECK(gear_num_to_raw(INT32_MIN) == -1600000);
    CHECK(gear_add_sat(INT32_MAX, 1) == INT32_MAX);
    CHECK(gear_sub_sat(INT32_MIN, 1) == INT32_MIN);
    CHECK(gear_mul_q(INT32_MAX, INT32_MAX, 27) == INT32_MAX);
    CHECK(gear_mul_q(INT32_MIN, INT32_MAX, 27) == INT32_MIN);
    CHECK(gear_rshift_round(-3, 1) == -2); /* -1.5 -> -2: ties away from zero */
    CHECK(gear_rshift_round(3, 1) == 2);

    static gear_ctrl_t c;
    gear_ctrl_cfg_t cfg;
    gear_ctrl_default_cfg(&cfg);
    CHECK(gear_ctrl_init(&c, &cfg) == 0);
    gear_ctrl_out_t out;
    /* extreme y far above the format's sensible range: u must go to -u_max, not wrap to + */
    gear_ctrl_in_t in = {0, 0, 0, 0};
    CHECK(gear_ctrl_step(&c, &in, &out) == 0);
    in.y = INT32_MAX;
    in.x = INT32_MAX;
    CHECK(gear_ctrl_step(&c, &in, &out) == 0);
    CHECK(out.u == -R(4.0));
    in.y = INT32_MIN;
    in.x = INT32_MIN;
    in.u_applied = out.u;
    CHECK(gear_ctrl_step(&c, &in, &out) == 0);
    CHECK(out.u == R(4.0));
    CHECK(gear_ctrl_set_mode(&c, GEAR_MODE_SMC) == 0);
    in.x = INT32_MAX;
    in.y = INT32_MAX;
    CHECK(gear_ctrl_step(&c, &in, &out) == 0);
    CHECK(out.u == R(4.0)); /* +k3*x^3 dominates */
    in.x = INT32_MIN;
    in.y = INT32_MIN;
    CHECK(gear_ctrl_step(&c, &in, &out) == 0);
    CHECK(out.u == -R(4.0));
}
#else
/* Non-finite inputs: the last good output is held, the fault counted, the memory untouched. */
static void test_nonfinite(void)
{
    static gear_ctrl_t c;
    static gear_ctrl_t snap;
    gear_ctrl_cfg_t cfg;
    gear_ctrl_default_cfg(&cfg);
    CHECK(gear_ctrl_init(&c, &cfg) == 0);
    gear_ctrl_out_t out;
    gear_ctrl_in_t in = {R(0.1), R(0.05), R(0.0), R(0.0)};
    CHECK(gear_ctrl_step(&c, &in, &out) == 0);
    in.u_applied = out.u;
    CHECK(gear_ctrl_step(&c, &in, &out) == 0);
    const gear_real_t good = out.u;
    const volatile double zero = 0.0;
    const gear_real_t bad[3] = {(gear_real_t)(zero / zero), (gear_real_t)(1.0 / zero), (gear_real_t)(-1.0 / zero)};
    for (unsigned f = 0U; f < 4U; f++) {
        for (unsigned b = 0U; b < 3U; b++) {
            gear_ctrl_in_t bi = in;
            gear_real_t *field = (f == 0U) ? &bi.x : (f == 1U) ? &bi.y : (f == 2U) ? &bi.w : &bi.u_applied;
            *field = bad[b];
            snap = c;
            const uint32_t faults = c.fault_count;
            CHECK(gear_ctrl_step(&c, &bi, &out) == -GEAR_ENONFINITE);
            CHECK(memcmp(&out.u, &good, sizeof(good)) == 0);
            CHECK((out.flags & GEAR_FLAG_FAULT) != 0U);
            CHECK(c.fault_count == faults + 1U);
            CHECK(memcmp(&c.gpc, &snap.gpc, sizeof(c.gpc)) == 0);
        }
    }
    CHECK(c.fault_count == 12U);
    gear_ctrl_reset(&c);
    CHECK(c.fault_count == 12U); /* fault counters only increase */
    CHECK(gear_num_to_raw((gear_real_t)(zero / zero)) == 0);
    CHECK(gear_num_to_raw((gear_real_t)(1.0 / zero)) == INT32_MAX);
    CHECK(gear_num_to_raw((gear_real_t)1e30) == INT32_MAX);
    CHECK(gear_num_to_raw((gear_real_t)-1.000005) == -100001); /* ties away from zero (approx) */
    CHECK(gear_num_to_raw((gear_real_t)0.123454) == 12345);
    CHECK(gear_num_from_raw(-250000) < (gear_real_t)-2.49999);
}
#endif

static void test_memory_roundtrip(void)
{
    static gear_ctrl_t c;
    gear_ctrl_cfg_t cfg;
    gear_ctrl_default_cfg(&cfg);
    cfg.gpc.constrained = 1U;
    cfg.gpc.u_max = 0.1;
    CHECK(gear_ctrl_init(&c, &cfg) == 0);
    const unsigned n = gear_ctrl_memory_size(&c);
    CHECK(n == 4U + 1U); /* u_last_good, primed, y_prev, u_prev, dy(t-1) */
    double v[64];
    CHECK(gear_ctrl_memory_get(&c, v, n) == 0);
    CHECK(gear_ctrl_memory_get(&c, v, n + 1U) == -GEAR_EINVAL);
    gear_ctrl_in_t in = {R(0.2), R(0.1), R(0.0), R(0.0)};
    gear_ctrl_out_t o1;
    gear_ctrl_out_t o2;
    CHECK(gear_ctrl_step(&c, &in, &o1) == 0);
    CHECK(gear_ctrl_memory_get(&c, v, n) == 0);
    in.u_applied = o1.u;
    CHECK(gear_ctrl_step(&c, &in, &o1) == 0);
    CHECK(gear_ctrl_memory_set(&c, v, n) == 0);
    CHECK(gear_ctrl_step(&c, &in, &o2) == 0);
    CHECK(memcmp(&o1.u, &o2.u, sizeof(o1.u)) == 0);
}

int main(void)
{
    test_design_identities();
    test_one_step_law();
    test_bad_configs();
    test_modes();
    test_smc_law();
    test_constraints();
    test_memory_roundtrip();
#if GEAR_FIXED_POINT
    test_fixed_saturation();
#else
    test_nonfinite();
#endif
    printf("sizeof(gear_ctrl_t) = %u, gear_gpc_t = %u, gear_smc_t = %u\n", (unsigned)sizeof(gear_ctrl_t),
           (unsigned)sizeof(gear_gpc_t), (unsigned)sizeof(gear_smc_t));
    CHECK(sizeof(gear_ctrl_t) <= 2048U);
    return gear_check_report(GEAR_FIXED_POINT ? "test_core (fixed)" : "test_core (float)");
}
