/* gear_smc.c: sliding mode controller, see gear_smc.h for the law and its bounds. */
#include "gear_smc.h"

#include <stddef.h>

void gear_smc_default_cfg(gear_smc_cfg_t *cfg)
{
    if (cfg == NULL) {
        return;
    }
    cfg->lambda = 0.1;
    /* |f_un| <= eps*(|f_m| + f_e*Omega_e^2) = 0.01*(1 + 30*0.25) = 0.085 (eq. 31, f_e = 30), so
     * k = 0.085 + zeta with zeta = 0.015 (k = 0.1): s*ds/dt <= -zeta*|s| outside the layer, the
     * reaching time is <= |s0|/zeta <= 0.7/0.015 = 47 tau from anywhere on the attractor
     * (|y| < 0.5, |x| < 2), short against the 500 tau of the scenario; a larger zeta buys a
     * faster reach with a proportionally larger |u_r| (and, with sign, larger chattering). */
    cfg->k = 0.1;
    /* Boundary layer phi = 0.02: inside it u_r = -(k/phi)*s is a linear feedback of gain 5 per
     * tau (0.05 per sample: far from the discrete-time limit, and the sat law's u is as smooth
     * as tanh's; sign chatters at the sample rate, tests/test_core_closed_loop.py). The price is
     * a steady error: the constant part eps*f_m = 0.01 of f_un holds s at 0.01*phi/k = 0.002 and
     * x = s/lambda at 0.02, the oscillating part gives |x| ~ 0.03 (measured). phi = 0.05 doubles
     * both; phi = 0.01 halves them but reaches the fixed build's 1/phi format limit (Q11.20,
     * 1/phi <= 100) and doubles the loop gain against measurement noise. */
    cfg->phi = 0.02;
    cfg->u_max = 4.0;
    cfg->c = 0.18;
    cfg->k3 = 0.1667;
    cfg->law = GEAR_SMC_SAT;
}

static bool smc_in(double v, double lo, double hi) { return (v >= lo) && (v <= hi); }

int gear_smc_init(gear_smc_t *s, const gear_smc_cfg_t *cfg)
{
    if ((s == NULL) || (cfg == NULL)) {
        return -GEAR_EINVAL;
    }
    /* NaN fails every comparison, so these also reject non-finite values. */
    if (!smc_in(cfg->lambda, 1e-6, 10.0) || !smc_in(cfg->k, 0.0, 10.0) || !smc_in(cfg->phi, 0.01, 10.0) ||
        !smc_in(cfg->u_max, 1e-6, 8.0) || !smc_in(cfg->c, 0.0, 10.0) || !smc_in(cfg->k3, 0.0, 1.0)) {
        return -GEAR_EINVAL;
    }
    switch (cfg->law) {
    case GEAR_SMC_SAT:
    case GEAR_SMC_TANH:
    case GEAR_SMC_SIGN:
        break;
    default:
        return -GEAR_EINVAL;
    }
    s->lambda = gear_num_from_double(cfg->lambda);
    s->k = gear_num_from_double(cfg->k);
#if GEAR_FIXED_POINT
    s->inv_phi = (int32_t)(1048576.0 / cfg->phi + 0.5); /* Q11.20, <= 100 * 2^20 */
#else
    s->inv_phi = (gear_real_t)(1.0 / cfg->phi);
#endif
    s->u_max = gear_num_from_double(cfg->u_max);
    s->c_y = gear_num_from_double(cfg->c - cfg->lambda);
    s->k3 = gear_num_from_double(cfg->k3);
    s->law = cfg->law;
    return 0;
}

void gear_smc_reset(gear_smc_t *s) { (void)s; }

#if GEAR_FIXED_POINT

#define Q1 ((int64_t)1 << GEAR_Q_SIG)

/* Switching function of v = s/phi in Q24 (|v| may exceed 1); result in [-1, 1] (Q24). */
static int32_t smc_switch(gear_smc_law_t law, int64_t v)
{
    switch (law) {
    case GEAR_SMC_SIGN:
        return (v > 0) ? (int32_t)Q1 : ((v < 0) ? -(int32_t)Q1 : 0);
    case GEAR_SMC_TANH: {
        if (v >= 3 * Q1) {
            return (int32_t)Q1;
        }
        if (v <= -3 * Q1) {
            return -(int32_t)Q1;
        }
        const int64_t v2 = gear_rshift_round(v * v, GEAR_Q_SIG); /* <= 9 * 2^27 */
        const int64_t num = v * (27 * Q1 + v2);                   /* Q54, < 2^60.8 */
        const int64_t den = 27 * Q1 + 9 * v2;                     /* Q27, > 0 */
        const int64_t half = den / 2;
        return (int32_t)((num >= 0) ? (num + half) / den : (num - half) / den);
    }
    case GEAR_SMC_SAT:
    default:
        return (int32_t)((v > Q1) ? Q1 : ((v < -Q1) ? -Q1 : v));
    }
}

gear_real_t gear_smc_step(const gear_smc_t *s, gear_real_t x, gear_real_t y, uint8_t *saturated)
{
    /* |x| <= 6: x^2 < 2^32.2 and x^3 < 2^61.8 in Q27, exact in int64. */
    const int32_t xc = gear_clamp_sym32(x, (int32_t)(6 * Q1));
    const int64_t x2 = gear_rshift_round((int64_t)xc * xc, GEAR_Q_SIG);
    const int64_t x3 = gear_rshift_round(x2 * xc, GEAR_Q_SIG);
    const int32_t sv = gear_add_sat(y, gear_mul_q(s->lambda, x, GEAR_Q_SIG));
    const int64_t v = gear_rshift_round((int64_t)sv * s->inv_phi, 20U); /* Q27, |v| < 2^38 */
    const int32_t sw = smc_switch(s->law, v);
    /* u = c_y*y - k3*x + k3*x^3 - k*sw in Q54: |c_y*y| < 2^61.3, |k3*x| < 2^58,
     * |k3*(x^3 >> 27)*2^27| < 2^61.8 (k3 <= 1), |k*sw| < 2^57.3: the sum stays below 2^63. */
    const int64_t cubic = gear_rshift_round((int64_t)s->k3 * x3, GEAR_Q_SIG); /* Q27, < 2^34.8 */
    const int64_t acc = (int64_t)s->c_y * y - (int64_t)s->k3 * xc - (int64_t)s->k * sw;
    const int64_t u64 = gear_rshift_round(acc, GEAR_Q_SIG) + cubic;
    const int32_t u = gear_sat32(u64);
    const int32_t uc = gear_clamp_sym32(u, s->u_max);
    if (saturated != NULL) {
        *saturated = (uint8_t)(uc != u);
    }
    return uc;
}

#else /* floating point */

static gear_real_t smc_switch(gear_smc_law_t law, gear_real_t v)
{
    const gear_real_t one = (gear_real_t)1;
    switch (law) {
    case GEAR_SMC_SIGN:
        return (v > (gear_real_t)0) ? one : ((v < (gear_real_t)0) ? -one : (gear_real_t)0);
    case GEAR_SMC_TANH: {
        /* The same rational approximation as the fixed build (gear_smc.h), not tanhf, so that
         * both builds agree; |error| <= 0.0236. */
        if (v >= (gear_real_t)3) {
            return one;
        }
        if (v <= (gear_real_t)-3) {
            return -one;
        }
        const gear_real_t v2 = v * v;
        return v * ((gear_real_t)27 + v2) / ((gear_real_t)27 + (gear_real_t)9 * v2);
    }
    case GEAR_SMC_SAT:
    default:
        return (v > one) ? one : ((v < -one) ? -one : v);
    }
}

gear_real_t gear_smc_step(const gear_smc_t *s, gear_real_t x, gear_real_t y, uint8_t *saturated)
{
    const gear_real_t sv = y + s->lambda * x;
    const gear_real_t sw = smc_switch(s->law, sv * s->inv_phi);
    const gear_real_t u = s->c_y * y - s->k3 * x + s->k3 * x * x * x - s->k * sw;
    gear_real_t uc = u;
    if (uc > s->u_max) {
        uc = s->u_max;
    } else if (uc < -s->u_max) {
        uc = -s->u_max;
    } else {
        /* within limits (NaN is caught by gear_ctrl_step before it gets here) */
    }
    if (saturated != NULL) {
        *saturated = (uint8_t)((uc > u) || (uc < u));
    }
    return uc;
}

#endif
