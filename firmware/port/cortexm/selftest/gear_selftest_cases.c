/* Self-test cases, see gear_selftest_cases.h. */
#include "gear_selftest_cases.h"

const char *gear_selftest_case_name(unsigned index)
{
    switch (index) {
    case GEAR_ST_GPC_UNC:
        return "gpc_unconstrained";
    case GEAR_ST_GPC_CON:
        return "gpc_constrained";
    case GEAR_ST_SMC:
        return "smc";
    case GEAR_ST_OFF:
        return "off";
    default:
        return "?";
    }
}

void gear_selftest_case_cfg(unsigned index, gear_ctrl_cfg_t *cfg)
{
    gear_ctrl_default_cfg(cfg);
    if (index == GEAR_ST_SMC) {
        cfg->mode = GEAR_MODE_SMC;
        return;
    }
    if (index == GEAR_ST_OFF) {
        cfg->mode = GEAR_MODE_OFF;
        return;
    }
    cfg->mode = GEAR_MODE_GPC;
    if (index == GEAR_ST_GPC_CON) {
        /* The paper's plant needs |u| of about 0.1; these limits make both constraint kinds
         * bind during the transient from the chaotic attractor, so the QP runs its sweeps. */
        cfg->gpc.constrained = 1u;
        cfg->gpc.u_max = 0.05;
        cfg->gpc.du_max = 0.002;
    }
}

void gear_selftest_cap_state(gear_ctrl_t *c, const int32_t state[GEAR_VEC_CAP_STATE])
{
    c->gpc.y_prev = gear_num_from_raw(state[GEAR_VEC_CAP_Y_PREV]);
    c->gpc.u_prev = gear_num_from_raw(state[GEAR_VEC_CAP_U_PREV]);
    c->gpc.dyh[0] = gear_num_from_raw(state[GEAR_VEC_CAP_DY]);
    c->gpc.nw = 0U; /* no warm start: the ramp start, then cold */
}

/* v in raw counts, rounded half away from zero (no libm: the image has none). */
static int32_t to_raw(double v)
{
    const double c = v * (double)GEAR_RAW_PER_UNIT;
    return (int32_t)((c >= 0.0) ? (c + 0.5) : (c - 0.5));
}

void gear_selftest_smc_layer_input(unsigned index, int32_t in[GEAR_VEC_INPUTS])
{
    static const double xs[4] = {-0.8, -0.2, 0.3, 1.1};
    gear_ctrl_cfg_t cfg;
    gear_selftest_case_cfg(GEAR_ST_SMC, &cfg);
    const double x = xs[(index / 8U) % 4U];
    const double t = -1.4 + 0.4 * (double)(index % 8U); /* -1.4 .. 1.4 */
    in[GEAR_VEC_X] = to_raw(x);
    in[GEAR_VEC_Y] = to_raw(cfg.smc.phi * t - cfg.smc.lambda * x);
    in[GEAR_VEC_W] = 0;
    in[GEAR_VEC_U_APPLIED] = 0;
}
