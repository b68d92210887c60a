/* gear_ctrl.c: the controller interface (GPC / SMC / OFF behind one step). See gear_ctrl.h. */
#include "gear_ctrl.h"

#include "gear_step_inl.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

void gear_ctrl_default_cfg(gear_ctrl_cfg_t *cfg)
{
    if (cfg == NULL) {
        return;
    }
    memset(cfg, 0, sizeof(*cfg));
    cfg->mode = GEAR_MODE_GPC;
    gear_gpc_default_cfg(&cfg->gpc);
    gear_smc_default_cfg(&cfg->smc);
}

static bool ctrl_mode_ok(gear_mode_t mode)
{
    switch (mode) {
    case GEAR_MODE_OFF:
    case GEAR_MODE_GPC:
    case GEAR_MODE_SMC:
        return true;
    default:
        return false;
    }
}

int gear_ctrl_init(gear_ctrl_t *c, const gear_ctrl_cfg_t *cfg)
{
    if ((c == NULL) || (cfg == NULL) || !ctrl_mode_ok(cfg->mode)) {
        return -GEAR_EINVAL;
    }
    /* Validate both before touching *c: the SMC into a local; gear_gpc_init checks everything
     * before it writes, and the SMC has been checked already, so no partial update. */
    gear_smc_t smc;
    int rc = gear_smc_init(&smc, &cfg->smc);
    if (rc != 0) {
        return rc;
    }
    rc = gear_gpc_init(&c->gpc, &cfg->gpc);
    if (rc != 0) {
        return rc;
    }
    c->smc = smc;
    c->mode = cfg->mode;
    c->u_last_good = 0;
    c->fault_count = 0U;
    c->step_count = 0U;
    return 0;
}

int gear_ctrl_set_mode(gear_ctrl_t *c, gear_mode_t mode)
{
    if ((c == NULL) || !ctrl_mode_ok(mode)) {
        return -GEAR_EINVAL;
    }
    if (mode != c->mode) {
        gear_gpc_reset(&c->gpc);
        gear_smc_reset(&c->smc);
        c->mode = mode;
    }
    return 0;
}

void gear_ctrl_reset(gear_ctrl_t *c)
{
    if (c == NULL) {
        return;
    }
    gear_gpc_reset(&c->gpc);
    gear_smc_reset(&c->smc);
    c->u_last_good = 0;
}

_Static_assert((GEAR_STEP_FLAG_SATURATED == GEAR_FLAG_SATURATED) && (GEAR_STEP_FLAG_QP_CAPPED == GEAR_FLAG_QP_CAPPED) &&
                   (GEAR_STEP_FLAG_QP_ACTIVE == GEAR_FLAG_QP_ACTIVE),
               "gear_step_inl.h's flags must be gear_ctrl.h's");

/* The specialised step paths are inlined into gear_ctrl_step, except in the fixed build on
 * ARMv6-M (Cortex-M0): there every 64-bit product is a library call, the inlined copies cost
 * 1.4 KB of the image's 32 KiB flash (the m0-fixed application image was at 30.2 KiB) and the
 * call they save is a small part of a ~600-instruction step. */
#ifndef GEAR_CTRL_INLINE_STEPS
#if GEAR_FIXED_POINT && defined(__ARM_ARCH_6M__)
#define GEAR_CTRL_INLINE_STEPS 0
#else
#define GEAR_CTRL_INLINE_STEPS 1
#endif
#endif

#if !GEAR_FIXED_POINT
/* The rejected-input path, out of line: the good path does not pay for its registers. */
#if defined(__GNUC__)
__attribute__((noinline, cold))
#endif
static int ctrl_reject(gear_ctrl_t *c, gear_ctrl_out_t *out)
{
    if (c->fault_count < UINT32_MAX) {
        c->fault_count++;
    }
    out->u = c->u_last_good;
    out->flags = (uint16_t)GEAR_FLAG_FAULT;
    out->iterations = 0U;
    return -GEAR_ENONFINITE;
}
#endif

#if defined(__GNUC__)
#define CTRL_NOINLINE __attribute__((noinline))
#else
#define CTRL_NOINLINE
#endif

/* The general GPC step (first step after a reset, constrained, longer models), out of line and
 * tail-called: the fast GPC path and the SMC path then make no call and need no stack frame. */
CTRL_NOINLINE static int ctrl_step_gpc_general(gear_ctrl_t *c, const gear_ctrl_in_t *in, gear_ctrl_out_t *out)
{
    uint16_t flags = 0U;
    uint16_t iterations = 0U;
    gear_real_t du_unc;
    const gear_real_t u = gpc_step_inl(&c->gpc, in->x, in->y, in->w, in->u_applied, &flags, &iterations, &du_unc);
    out->u = u;
    out->flags = flags;
    out->iterations = iterations;
    c->u_last_good = u;
    return 0;
}

int gear_ctrl_step(gear_ctrl_t *c, const gear_ctrl_in_t *in, gear_ctrl_out_t *out)
{
    if ((c == NULL) || (in == NULL) || (out == NULL)) {
        return -GEAR_EINVAL;
    }
    c->step_count++;
    const gear_real_t x = in->x;
    const gear_real_t y = in->y;
    const gear_real_t w = in->w;
    const gear_real_t ua = in->u_applied;
#if !GEAR_FIXED_POINT
    /* One test for all four, NaN exactly when an input is NaN or +-Inf (isnan is a compiler
     * builtin, no libm). On an FPU with multiply-accumulate (Cortex-M4) the sum of v*0 (+-0 for
     * finite v) is a multiply and three multiply-adds; elsewhere the chain (v - v) + y - y ...
     * (+0 exactly for finite inputs) is as short and does not need the constant. */
#if defined(__ARM_FP)
    const gear_real_t zero = (gear_real_t)0;
    const gear_real_t probe = x * zero + y * zero + w * zero + ua * zero;
#else
    gear_real_t probe = x - x;
    probe = (probe + y) - y;
    probe = (probe + w) - w;
    probe = (probe + ua) - ua;
#endif
    if (isnan(probe)) {
        return ctrl_reject(c, out);
    }
#endif
    gear_real_t u = 0;
    uint16_t flags = 0U;
#if GEAR_CTRL_INLINE_STEPS
    if (c->mode == GEAR_MODE_GPC) {
        if (c->gpc.fast == 0U) {
            return ctrl_step_gpc_general(c, in, out);
        }
        u = gpc_step_fast_inl(&c->gpc, x, y, w, ua, &flags);
    } else if (c->mode == GEAR_MODE_SMC) {
        u = smc_step_inl(&c->smc, x, y, &flags);
    } else {
#else
    if (c->mode == GEAR_MODE_GPC) {
        return ctrl_step_gpc_general(c, in, out);
    } else if (c->mode == GEAR_MODE_SMC) {
        (void)w;
        (void)ua;
        uint8_t sat = 0U;
        u = gear_smc_step(&c->smc, x, y, &sat);
        flags = (uint16_t)((sat != 0U) ? GEAR_FLAG_SATURATED : 0U);
    } else {
#endif
        /* GEAR_MODE_OFF: u = 0 */
    }
    out->u = u;
    out->flags = flags;
    out->iterations = 0U;
    c->u_last_good = u;
    return 0;
}

/* Memory vector: [u_last_good, primed, y_prev, u_prev, st[row][0..nlag-2] for the nrows kept
 * rows, mu[0..nc-1], wv[0..nu-1] (prefix sums of the QP's primal correction, only when
 * constrained)]. */
static unsigned ctrl_nst(const gear_gpc_t *g) { return (unsigned)g->nrows * ((unsigned)g->nlag - 1U); }

unsigned gear_ctrl_memory_size(const gear_ctrl_t *c)
{
    if (c == NULL) {
        return 0U;
    }
    const gear_gpc_t *g = &c->gpc;
    return 4U + ctrl_nst(g) + (unsigned)g->nc + ((g->nc > 0U) ? (unsigned)g->nu : 0U);
}

int gear_ctrl_memory_get(const gear_ctrl_t *c, double *v, unsigned n)
{
    if ((c == NULL) || (v == NULL) || (n != gear_ctrl_memory_size(c))) {
        return -GEAR_EINVAL;
    }
    const gear_gpc_t *g = &c->gpc;
    const unsigned ns = (unsigned)g->nlag - 1U;
    unsigned k = 0U;
    v[k++] = gear_num_to_double(c->u_last_good);
    v[k++] = (double)g->primed;
    v[k++] = gear_num_to_double(g->y_prev);
    v[k++] = gear_num_to_double(g->u_prev);
    for (unsigned r = 0U; r < g->nrows; r++) {
        for (unsigned j = 0U; j < ns; j++) {
            v[k++] = gear_num_to_double(g->st[r][j]);
        }
    }
    for (unsigned i = 0U; i < g->nc; i++) {
        v[k++] = gear_num_to_double(g->mu[i]);
    }
    for (unsigned i = 0U; (g->nc > 0U) && (i < g->nu); i++) {
#if GEAR_FIXED_POINT
        v[k++] = (double)g->wv[i + 1U] / (double)((uint64_t)1 << (GEAR_Q_SIG + g->hw_shift));
#else
        v[k++] = (double)g->wv[i + 1U];
#endif
    }
    return 0;
}

int gear_ctrl_memory_set(gear_ctrl_t *c, const double *v, unsigned n)
{
    if ((c == NULL) || (v == NULL) || (n != gear_ctrl_memory_size(c))) {
        return -GEAR_EINVAL;
    }
    gear_gpc_t *g = &c->gpc;
    const unsigned ns = (unsigned)g->nlag - 1U;
    unsigned k = 0U;
    c->u_last_good = gear_num_from_double(v[k++]);
    g->primed = (v[k++] > 0.5) ? 1U : 0U;
    gpc_update_fast(g);
    g->y_prev = gear_num_from_double(v[k++]);
    g->u_prev = gear_num_from_double(v[k++]);
    for (unsigned r = 0U; r < g->nrows; r++) {
        for (unsigned j = 0U; j < ns; j++) {
            g->st[r][j] = gear_num_from_double(v[k++]);
        }
    }
    for (unsigned i = 0U; i < g->nc; i++) {
        g->mu[i] = gear_num_from_double(v[k++]);
    }
    for (unsigned i = 0U; (g->nc > 0U) && (i < g->nu); i++) {
#if GEAR_FIXED_POINT
        const double s = v[k++] * (double)((uint64_t)1 << (GEAR_Q_SIG + g->hw_shift));
        g->wv[i + 1U] = (int64_t)((s >= 0.0) ? s + 0.5 : s - 0.5);
#else
        g->wv[i + 1U] = (gear_real_t)v[k++];
#endif
    }
    return 0;
}

uint32_t gear_core_abi(unsigned what)
{
    switch (what) {
    case 0U:
        return (uint32_t)(GEAR_FIXED_POINT ? 1U : 0U) | (uint32_t)(GEAR_REAL_DOUBLE ? 2U : 0U);
    case 1U:
        return (uint32_t)sizeof(gear_ctrl_cfg_t);
    case 2U:
        return (uint32_t)sizeof(gear_ctrl_t);
    case 3U:
        return (uint32_t)sizeof(gear_ctrl_in_t);
    case 4U:
        return (uint32_t)sizeof(gear_ctrl_out_t);
    case 5U:
        return (uint32_t)sizeof(gear_gpc_design_t);
    case 6U:
        return (uint32_t)sizeof(gear_gpc_t);
    case 7U:
        return (uint32_t)sizeof(gear_smc_t);
    case 8U:
        return (uint32_t)sizeof(gear_real_t);
    case 9U:
        return GEAR_GPC_NA_MAX;
    case 10U:
        return GEAR_GPC_NB_MAX;
    case 11U:
        return GEAR_GPC_D_MAX;
    case 12U:
        return GEAR_GPC_N2_MAX;
    case 13U:
        return GEAR_GPC_NU_MAX;
    case 14U:
        return GEAR_GPC_QP_ITER_MAX;
    case 15U:
#if GEAR_FIXED_POINT
        return GEAR_Q_SIG;
#else
        return 0U;
#endif
    default:
        return 0U;
    }
}

uint32_t gear_ctrl_fault_count(const gear_ctrl_t *c) { return (c == NULL) ? 0U : c->fault_count; }
