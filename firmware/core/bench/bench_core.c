/* bench_core: per-step cost of gear_ctrl_step.
 *
 *   bench_core_<variant> CASE N [QP_ITER_MAX]   CASE = gpc | smc | gpc_qp_loop | gpc_qp_cap | sizes
 *
 * Runs N steps of CASE and prints one JSON object: ns per step (CLOCK_MONOTONIC over the N
 * steps), QP working-set changes, struct sizes. Under callgrind use --toggle-collect=gear_ctrl_step:
 * only the step itself is counted, so Ir / N is the instruction count per step.
 *
 * gpc, smc, gpc_qp_loop: inputs cycle through a precomputed 1024-sample trajectory on the chaotic
 * attractor's scale (gpc_qp_loop: the constrained GPC with tight limits, u_max = 0.05, du_max =
 * 0.002, warm-started from step to step as in the loop). gpc_qp_cap: the same controller in a
 * state whose QP needs more working-set changes than the core's default cap, found by a
 * deterministic search over random states and inputs on the attractor's scale, each probed
 * from no working set (the ramp start, then cold), then solved with the cap QP_ITER_MAX (default
 * the default cap); before every counted step that state is restored (memcpy, outside
 * gear_ctrl_step), so each counted step is a capped one: the worst case the cap allows, and two
 * caps give the cost of one working-set change. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "gear_ctrl.h"

#define NTRAJ 1024U

static gear_ctrl_in_t traj[NTRAJ];

static double now_ns(void)
{
    struct timespec ts;
    (void)clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

/* Triangle waves: smooth, bounded, no libm. */
static double tri(unsigned k, unsigned period)
{
    const double ph = (double)(k % period) / (double)period;
    return (ph < 0.5) ? 4.0 * ph - 1.0 : 3.0 - 4.0 * ph;
}

static void make_traj(void)
{
    for (unsigned k = 0U; k < NTRAJ; k++) {
        traj[k].x = gear_num_from_double(1.2 * tri(k, 512U));
        traj[k].y = gear_num_from_double(0.3 * tri(k + 128U, 512U));
        traj[k].w = gear_num_from_double(0.001);
        traj[k].u_applied = 0;
    }
}

/* A uniform double in [lo, hi) from a 32-bit LCG (deterministic). */
static double uni(uint32_t *s, double lo, double hi)
{
    *s = *s * 1664525U + 1013904223U;
    return lo + (hi - lo) * ((double)(*s >> 8) / 16777216.0);
}

static gear_ctrl_t ctrl;
static gear_ctrl_t snap;
static gear_ctrl_t probe;

/* A capped state (see the header) into snap and its input into traj[0]; 0 when found. */
static int find_capped(const gear_ctrl_cfg_t *cfg)
{
    const double reach = cfg->gpc.u_max + cfg->gpc.du_max;
    uint32_t s = 20240610U;
    gear_ctrl_out_t out;
    for (unsigned k = 0U; k < 4U; k++) { /* primed: the history terms are used */
        (void)gear_ctrl_step(&ctrl, &traj[k], &out);
    }
    for (unsigned tries = 0U; tries < 1000000U; tries++) {
        probe = ctrl;
        probe.gpc.y_prev = gear_num_from_double(uni(&s, -0.5, 0.5));
        probe.gpc.u_prev = gear_num_from_double(uni(&s, -reach, reach));
        probe.gpc.dyh[0] = gear_num_from_double(uni(&s, -0.01, 0.01));
        probe.gpc.nw = 0U; /* no warm start: the ramp start, then cold */
        gear_ctrl_in_t in;
        in.x = gear_num_from_double(uni(&s, -2.0, 2.0));
        in.y = gear_num_from_double(gear_num_to_double(probe.gpc.y_prev) + uni(&s, -0.01, 0.01));
        in.w = gear_num_from_double(0.001);
        in.u_applied = gear_num_from_double(gear_num_to_double(probe.gpc.u_prev) + uni(&s, -0.002, 0.002));
        snap = probe;
        (void)gear_ctrl_step(&probe, &in, &out);
        if (((out.flags & GEAR_FLAG_QP_CAPPED) != 0U) && (out.iterations >= cfg->gpc.qp_iter_max)) {
            traj[0] = in;
            return 0;
        }
    }
    return 1;
}

int main(int argc, char **argv)
{
    if ((argc != 3) && (argc != 4)) {
        fprintf(stderr, "usage: %s gpc|smc|gpc_qp_loop|gpc_qp_cap|sizes N [QP_ITER_MAX]\n", argv[0]);
        return 2;
    }
    const char *which = argv[1];
    const long n = strtol(argv[2], NULL, 10);
    if (n < 1) {
        fprintf(stderr, "N must be >= 1\n");
        return 2;
    }
    make_traj();
    gear_ctrl_cfg_t cfg;
    gear_ctrl_default_cfg(&cfg);
    const int loop = (strcmp(which, "gpc_qp_loop") == 0);
    const int capped = (strcmp(which, "gpc_qp_cap") == 0);
    if (strcmp(which, "smc") == 0) {
        cfg.mode = GEAR_MODE_SMC;
    } else if (loop || capped) {
        cfg.gpc.constrained = 1U;
        cfg.gpc.u_max = 0.05;
        cfg.gpc.du_max = 0.002;
        if (argc == 4) {
            cfg.gpc.qp_iter_max = (uint16_t)strtol(argv[3], NULL, 10);
        }
    } else if ((strcmp(which, "gpc") != 0) && (strcmp(which, "sizes") != 0)) {
        fprintf(stderr, "unknown case %s\n", which);
        return 2;
    }
    if (gear_ctrl_init(&ctrl, &cfg) != 0) {
        fprintf(stderr, "init failed\n");
        return 1;
    }
    if (capped) {
        gear_ctrl_cfg_t def;
        gear_ctrl_default_cfg(&def);
        const uint16_t cap = cfg.gpc.qp_iter_max;
        cfg.gpc.qp_iter_max = def.gpc.qp_iter_max; /* the search: beyond the default cap */
        if ((gear_ctrl_init(&ctrl, &cfg) != 0) || (find_capped(&cfg) != 0)) {
            fprintf(stderr, "no capped state found\n");
            return 1;
        }
        snap.gpc.qp_iter_max = cap;
        cfg.gpc.qp_iter_max = cap;
    }
    gear_ctrl_out_t out;
    unsigned max_it = 0U;
    unsigned long sum_it = 0U;
    gear_real_t ua = 0;
    const double t0 = now_ns();
    for (long i = 0; i < n; i++) {
        if (capped) {
            memcpy(&ctrl, &snap, sizeof(ctrl));
            (void)gear_ctrl_step(&ctrl, &traj[0], &out);
        } else {
            gear_ctrl_in_t *in = &traj[(unsigned long)i % NTRAJ];
            in->u_applied = ua;
            (void)gear_ctrl_step(&ctrl, in, &out);
            ua = out.u;
        }
        max_it = (out.iterations > max_it) ? out.iterations : max_it;
        sum_it += out.iterations;
    }
    const double t1 = now_ns();
    printf("{\"case\": \"%s\", \"fixed\": %d, \"steps\": %ld, \"ns_per_step_incl_loop\": %.2f, "
           "\"max_iterations\": %u, \"mean_iterations\": %.4f, \"qp_iter_max\": %u, \"sizeof_gear_ctrl_t\": %u, "
           "\"sizeof_gear_gpc_t\": %u, \"sizeof_gear_smc_t\": %u, \"u_last\": %.9g}\n",
           which, GEAR_FIXED_POINT, n, (t1 - t0) / (double)n, max_it, (double)sum_it / (double)n,
           (unsigned)cfg.gpc.qp_iter_max, (unsigned)sizeof(gear_ctrl_t), (unsigned)sizeof(gear_gpc_t),
           (unsigned)sizeof(gear_smc_t), gear_num_to_double(out.u));
    return 0;
}
