/* gear_smc.c: sliding mode controller, see gear_smc.h for the law and its bounds. */
#include "gear_smc.h"

#include "gear_step_inl.h"

#include <stddef.h>
#include <string.h>

GEAR_SIZE_FN void gear_smc_default_cfg(gear_smc_cfg_t *cfg)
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

/* One row of the range table: the field, its range and what it is. */
typedef struct {
    const char *param;
    double lo, hi;
    const char *why;
} smc_range_t;

GEAR_SIZE_FN int gear_smc_cfg_check(const gear_smc_cfg_t *cfg, gear_cfg_issue_t *issue)
{
    if (issue != NULL) {
        memset(issue, 0, sizeof(*issue));
    }
    if (cfg == NULL) {
        return -GEAR_EINVAL;
    }
    /* NaN fails every comparison, so these also reject non-finite values. */
    const smc_range_t r[6] = {{"smc.lambda", 1e-6, 10.0, "surface slope"},
                              {"smc.k", 0.0, 10.0, "reaching gain"},
                              {"smc.phi", 0.01, 10.0, "boundary layer (fixed point keeps 1/phi in Q11.20)"},
                              {"smc.u_max", 1e-6, 8.0, "|u| limit (> 0)"},
                              {"smc.c", 0.0, 10.0, "nominal damping"},
                              {"smc.k3", 0.0, 1.0, "nominal backlash coefficient"}};
    const double v[6] = {cfg->lambda, cfg->k, cfg->phi, cfg->u_max, cfg->c, cfg->k3};
    for (unsigned i = 0U; i < 6U; i++) {
        if (!smc_in(v[i], r[i].lo, r[i].hi)) {
            if (issue != NULL) {
                issue->param = r[i].param;
                issue->value = v[i];
                issue->min = r[i].lo;
                issue->max = r[i].hi;
                issue->why = r[i].why;
                issue->code = -GEAR_EINVAL;
            }
            return -GEAR_EINVAL;
        }
    }
    switch (cfg->law) {
    case GEAR_SMC_SAT:
    case GEAR_SMC_TANH:
    case GEAR_SMC_SIGN:
        return 0;
    default:
        if (issue != NULL) {
            issue->param = "smc.law";
            issue->value = (double)cfg->law;
            issue->min = 0.0;
            issue->max = 2.0;
            issue->why = "0 sat, 1 tanh, 2 sign";
            issue->code = -GEAR_EINVAL;
        }
        return -GEAR_EINVAL;
    }
}

GEAR_SIZE_FN int gear_smc_init(gear_smc_t *s, const gear_smc_cfg_t *cfg)
{
    if ((s == NULL) || (gear_smc_cfg_check(cfg, NULL) != 0)) {
        return -GEAR_EINVAL;
    }
    s->k = gear_num_from_double(cfg->k);
#if GEAR_FIXED_POINT
    s->inv_phi = (int32_t)(1048576.0 / cfg->phi + 0.5);             /* Q11.20, <= 100 * 2^20 */
    s->lphi = (int32_t)(1048576.0 * cfg->lambda / cfg->phi + 0.5);  /* Q11.20, <= 1000 * 2^20 */
    /* Q31, 2^31 - 1 for k3 = 1 (2^-31 short: 5e-10) */
    const double k3q = 2147483648.0 * cfg->k3 + 0.5;
    s->k3 = (k3q >= 2147483647.0) ? INT32_MAX : (int32_t)k3q;
#else
    s->inv_phi = (gear_real_t)(1.0 / cfg->phi);
    s->lphi = (gear_real_t)(cfg->lambda / cfg->phi);
    s->k3 = gear_num_from_double(cfg->k3);
#endif
    s->u_max = gear_num_from_double(cfg->u_max);
    s->c_y = gear_num_from_double(cfg->c - cfg->lambda);
    s->law = cfg->law;
#if GEAR_FIXED_POINT
    s->bias = ((int64_t)1 << (GEAR_Q_SIG - 1)) + ((int64_t)s->u_max << GEAR_Q_SIG); /* 2^26 + u_max 2^27, Q54 */
    s->lim = (uint64_t)(2U * (uint32_t)s->u_max + 1U) << GEAR_Q_SIG; /* u_max <= 2^30: < 2^59 */
#endif
    return 0;
}

void gear_smc_reset(gear_smc_t *s) { (void)s; }

/* For size on ARMv6-M (GEAR_SIZE_FN): gear_ctrl_step's SMC with the saturation law is its own
 * inline path (gear_ctrl.c ctrl_step_smc_sat); this function serves the other laws and direct
 * callers, and compiled for speed it cost the STM32F072 image 184 B of its 32 KiB. */
GEAR_SIZE_FN gear_real_t gear_smc_step(const gear_smc_t *s, gear_real_t x, gear_real_t y, uint8_t *saturated)
{
    GEAR_ASSERT(s != NULL);
#if GEAR_FIXED_POINT
    const int64_t acc = smc_acc_inl(s, x, y, false);
    if (saturated != NULL) {
        *saturated = (uint8_t)(smc_in_range(s, acc) ? 0U : 1U);
    }
    return smc_u_of(s, acc);
#else
    const gear_real_t u = smc_u_inl(s, x, y, false);
    const bool in = gear_in_range(u, s->u_max);
    if (saturated != NULL) {
        *saturated = (uint8_t)((in || gear_nonfinite(u)) ? 0U : 1U);
    }
    return in ? u : (gear_nonfinite(u) ? u : gpc_clamp(u, s->u_max));
#endif
}
