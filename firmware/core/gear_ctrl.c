/* gear_ctrl.c: the controller interface (GPC / SMC / OFF behind one step). See gear_ctrl.h. */
#if defined(__ARM_ARCH_6M__)
#define GEAR_NUM_DEFINE_FROM_DOUBLE 1 /* the one copy of gear_num_from_double (gear_num.h) */
#endif
#include "gear_ctrl.h"

#include "gear_step_inl.h"

#include <stddef.h>
#include <string.h>

GEAR_SIZE_FN void gear_ctrl_default_cfg(gear_ctrl_cfg_t *cfg)
{
    if (cfg == NULL) {
        return;
    }
    memset(cfg, 0, sizeof(*cfg));
    cfg->mode = GEAR_MODE_GPC;
    gear_gpc_default_cfg(&cfg->gpc);
    gear_smc_default_cfg(&cfg->smc);
}

static void ctrl_update_path(gear_ctrl_t *c);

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

GEAR_SIZE_FN int gear_ctrl_init(gear_ctrl_t *c, const gear_ctrl_cfg_t *cfg)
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
    ctrl_update_path(c);
    return 0;
}

GEAR_SIZE_FN int gear_ctrl_set_mode(gear_ctrl_t *c, gear_mode_t mode)
{
    if ((c == NULL) || !ctrl_mode_ok(mode)) {
        return -GEAR_EINVAL;
    }
    if (mode != c->mode) {
        gear_gpc_reset(&c->gpc);
        gear_smc_reset(&c->smc);
        c->mode = mode;
        ctrl_update_path(c);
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
    ctrl_update_path(c);
}

GEAR_SIZE_FN int gear_ctrl_cfg_check(const gear_ctrl_cfg_t *cfg, gear_cfg_issue_t *issue)
{
    if (issue != NULL) {
        memset(issue, 0, sizeof(*issue));
    }
    if ((cfg == NULL) || !ctrl_mode_ok(cfg->mode)) {
        if (issue != NULL) {
            issue->param = "mode";
            issue->value = (cfg == NULL) ? 0.0 : (double)cfg->mode;
            issue->min = 0.0;
            issue->max = 2.0;
            issue->why = "0 OFF, 1 GPC, 2 SMC";
            issue->code = -GEAR_EINVAL;
        }
        return -GEAR_EINVAL;
    }
    const int rc = gear_smc_cfg_check(&cfg->smc, issue);
    if (rc != 0) {
        return rc;
    }
    return gear_gpc_cfg_check(&cfg->gpc, issue);
}

_Static_assert((GEAR_STEP_FLAG_SATURATED == GEAR_FLAG_SATURATED) && (GEAR_STEP_FLAG_QP_CAPPED == GEAR_FLAG_QP_CAPPED) &&
                   (GEAR_STEP_FLAG_QP_ACTIVE == GEAR_FLAG_QP_ACTIVE) && (GEAR_STEP_FLAG_FAULT == GEAR_FLAG_FAULT) &&
                   (GEAR_STEP_FLAG_INFEASIBLE == GEAR_FLAG_INFEASIBLE),
               "gear_step_inl.h's flags must be gear_ctrl.h's");

/* The step's path, one byte read first by gear_ctrl_step: the two laws that are a few
 * multiply-adds run inline without a call (and, on Cortex-M, without a stack frame); everything
 * else is one tail call. Kept by every writer of mode and of the GPC's primed/fast state. */
enum { CTRL_PATH_OTHER = 0, CTRL_PATH_GPC_FAST = 1, CTRL_PATH_SMC_SAT = 2 };

static void ctrl_update_path(gear_ctrl_t *c)
{
    uint8_t p = CTRL_PATH_OTHER;
    if ((c->mode == GEAR_MODE_GPC) && (c->gpc.fast != 0U)) {
        p = CTRL_PATH_GPC_FAST;
    } else if ((c->mode == GEAR_MODE_SMC) && (c->smc.law == GEAR_SMC_SAT)) {
        p = CTRL_PATH_SMC_SAT;
    }
    c->path = p;
}

/* The rejected-input path (float: a non-finite result), out of line: the good path does not pay
 * for its registers. Nothing of the controller's memory has been written. */
GEAR_COLD GEAR_SIZE_FN static int ctrl_reject(gear_ctrl_t *c, gear_ctrl_out_t *out)
{
    if (c->fault_count < UINT32_MAX) {
        c->fault_count++;
    }
    out->u = c->u_last_good;
    out->flags = (uint16_t)GEAR_FLAG_FAULT;
    out->iterations = 0U;
    return -GEAR_ENONFINITE;
}

/* out and the held output for an accepted step. */
static GEAR_ALWAYS_INLINE int ctrl_accept(gear_ctrl_t *c, gear_ctrl_out_t *out, gear_real_t u, unsigned flags,
                                          unsigned iterations)
{
    out->u = u;
    out->flags = (uint16_t)flags;
    out->iterations = (uint16_t)iterations;
    c->u_last_good = u;
    return 0;
}

/* Every step that is not an inline one: the GPC's general step (first step after a reset,
 * constrained, longer models), the SMC's other switching laws, OFF. */
GEAR_SIZE_FN GEAR_PATH_FN static int ctrl_step_other(gear_ctrl_t *c, const gear_ctrl_in_t *in, gear_ctrl_out_t *out)
{
    if (c->mode == GEAR_MODE_GPC) {
        uint16_t flags = 0U;
        uint16_t iterations = 0U;
        gear_real_t du_unc;
        const gear_real_t u =
            gpc_step_inl(&c->gpc, in->x, in->y, in->w, in->u_applied, &flags, &iterations, &du_unc);
        if ((flags & GEAR_STEP_FLAG_FAULT) != 0U) {
            return ctrl_reject(c, out);
        }
        ctrl_update_path(c); /* the first step after a reset primes the GPC */
        return ctrl_accept(c, out, u, flags, iterations);
    }
    if (c->mode == GEAR_MODE_SMC) {
        uint8_t sat = 0U;
        const gear_real_t u = gear_smc_step(&c->smc, in->x, in->y, &sat);
        if (gear_nonfinite(u)) {
            return ctrl_reject(c, out);
        }
        return ctrl_accept(c, out, u, (sat != 0U) ? GEAR_FLAG_SATURATED : 0U, 0U);
    }
    return ctrl_accept(c, out, 0, 0U, 0U); /* GEAR_MODE_OFF */
}

/* The cold end of the GPC's fast step: its u failed the range test. Float: a non-finite u is
 * rejected; otherwise (both builds) u is clamped, flagged, and the history committed. Four
 * arguments (dy is formed again here), so that the fast step tail-calls it without a frame. */
GEAR_COLD GEAR_SIZE_FN static int ctrl_gpc_cold(gear_ctrl_t *c, const gear_ctrl_in_t *in, gear_ctrl_out_t *out,
                                                 gear_real_t uu)
{
    gear_gpc_t *g = &c->gpc;
#if GEAR_FIXED_POINT
    const gear_real_t u = (uu < 0) ? -g->u_max : g->u_max; /* uu: the accumulator's sign */
    g->dyh[0] = gear_sub_sat(in->y, g->y_prev);
#else
    if (gear_nonfinite(uu)) {
        return ctrl_reject(c, out);
    }
    const gear_real_t u = gpc_clamp(uu, g->u_max);
    g->dyh[0] = in->y - g->y_prev;
#endif
    g->y_prev = in->y;
    g->u_prev = in->u_applied;
    return ctrl_accept(c, out, u, GEAR_FLAG_SATURATED, 0U);
}

/* The cold end of the inline SMC step: clamp (float: or reject a non-finite u). */
GEAR_COLD GEAR_SIZE_FN static int ctrl_smc_cold(gear_ctrl_t *c, gear_ctrl_out_t *out, gear_real_t uu)
{
#if GEAR_FIXED_POINT
    const gear_real_t u = (uu < 0) ? -c->smc.u_max : c->smc.u_max; /* uu: the accumulator's sign */
#else
    if (gear_nonfinite(uu)) {
        return ctrl_reject(c, out);
    }
    const gear_real_t u = gpc_clamp(uu, c->smc.u_max);
#endif
    return ctrl_accept(c, out, u, GEAR_FLAG_SATURATED, 0U);
}

/* The SMC with the saturation law: a function of its own, tail-called, so that GCC keeps it
 * free of a stack frame. */
GEAR_PATH_FN static int ctrl_step_smc_sat(gear_ctrl_t *c, const gear_ctrl_in_t *in, gear_ctrl_out_t *out)
{
#if GEAR_FIXED_POINT
    const int64_t acc = smc_acc_inl(&c->smc, in->x, in->y, true);
    if (!smc_in_range(&c->smc, acc)) {
        return ctrl_smc_cold(c, out, (acc < 0) ? -1 : 1);
    }
    return ctrl_accept(c, out, (int32_t)(acc >> GEAR_Q_SIG) - c->smc.u_max, 0U, 0U);
#else
    const gear_real_t u = smc_u_inl(&c->smc, in->x, in->y, true);
    if (!gear_in_range(u, c->smc.u_max)) {
        return ctrl_smc_cold(c, out, u);
    }
    return ctrl_accept(c, out, u, 0U, 0U);
#endif
}

/* The GPC's fast step (g->fast): compiled for speed on every target (the Cortex-M0 too,
 * where the rest of the core is compiled for size). A function of its own, tail-called, so that
 * GCC keeps it free of a stack frame. */
GEAR_PATH_FN static int ctrl_step_gpc_fast(gear_ctrl_t *c, const gear_ctrl_in_t *in, gear_ctrl_out_t *out)
{
    gear_gpc_t *g = &c->gpc;
    const gear_real_t ua = in->u_applied;
    gear_real_t dy;
#if GEAR_FIXED_POINT
    const int64_t acc = gpc_fast_acc(g, in->x, in->y, in->w, ua, &dy);
    if (!gpc_fast_in_range(g, acc)) {
        return ctrl_gpc_cold(c, in, out, (acc < 0) ? -1 : 1);
    }
    const gear_real_t u = gpc_fast_u(g, acc);
#else
    const gear_real_t u = ua + gpc_fast_du(g, in->x, in->y, in->w, ua, &dy);
    if (!gear_in_range(u, g->u_max)) {
        return ctrl_gpc_cold(c, in, out, u);
    }
#endif
    g->dyh[0] = dy;
    g->y_prev = in->y;
    g->u_prev = ua;
    return ctrl_accept(c, out, u, 0U, 0U);
}

/* The step: one byte selects the path, one tail call takes it. */
int gear_ctrl_step(gear_ctrl_t *c, const gear_ctrl_in_t *in, gear_ctrl_out_t *out)
{
    GEAR_ASSERT((c != NULL) && (in != NULL) && (out != NULL));
    const unsigned path = c->path;
    if (GEAR_LIKELY(path == CTRL_PATH_GPC_FAST)) {
        return ctrl_step_gpc_fast(c, in, out);
    }
    if (path == CTRL_PATH_SMC_SAT) {
        return ctrl_step_smc_sat(c, in, out);
    }
    return ctrl_step_other(c, in, out);
}

/* Memory vector: see gear_ctrl.h. */
static unsigned ctrl_nhist(const gear_gpc_t *g)
{
    return ((unsigned)g->na - 1U) + ((g->ndu > 0U) ? (unsigned)g->ndu - 1U : 0U);
}

unsigned gear_ctrl_memory_size(const gear_ctrl_t *c)
{
    if (c == NULL) {
        return 0U;
    }
    return 4U + ctrl_nhist(&c->gpc);
}

GEAR_SIZE_FN int gear_ctrl_memory_get(const gear_ctrl_t *c, double *v, unsigned n)
{
    if ((c == NULL) || (v == NULL) || (n != gear_ctrl_memory_size(c))) {
        return -GEAR_EINVAL;
    }
    const gear_gpc_t *g = &c->gpc;
    unsigned k = 0U;
    v[k++] = gear_num_to_double(c->u_last_good);
    v[k++] = (double)g->primed;
    v[k++] = gear_num_to_double(g->y_prev);
    v[k++] = gear_num_to_double(g->u_prev);
    for (unsigned j = 0U; j + 1U < g->na; j++) {
        v[k++] = gear_num_to_double(g->dyh[j]);
    }
    for (unsigned j = 0U; j + 1U < g->ndu; j++) {
        v[k++] = gear_num_to_double(g->dah[j]);
    }
    return 0;
}

GEAR_SIZE_FN int gear_ctrl_memory_set(gear_ctrl_t *c, const double *v, unsigned n)
{
    if ((c == NULL) || (v == NULL) || (n != gear_ctrl_memory_size(c))) {
        return -GEAR_EINVAL;
    }
    gear_gpc_t *g = &c->gpc;
    unsigned k = 0U;
    c->u_last_good = gear_num_from_double(v[k++]);
    g->primed = (v[k++] > 0.5) ? 1U : 0U;
    gpc_update_fast(g);
    ctrl_update_path(c);
    g->y_prev = gear_num_from_double(v[k++]);
    g->u_prev = gear_num_from_double(v[k++]);
    for (unsigned j = 0U; j + 1U < g->na; j++) {
        g->dyh[j] = gear_num_from_double(v[k++]);
    }
    for (unsigned j = 0U; j + 1U < g->ndu; j++) {
        g->dah[j] = gear_num_from_double(v[k++]);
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
    case 16U:
        return (uint32_t)sizeof(gear_gpc_qp_t);
    case 17U:
        return (uint32_t)sizeof(gear_cfg_issue_t);
    case 18U:
        return (uint32_t)offsetof(gear_ctrl_t, gpc);
    default:
        return 0U;
    }
}

uint32_t gear_ctrl_fault_count(const gear_ctrl_t *c) { return (c == NULL) ? 0U : c->fault_count; }
