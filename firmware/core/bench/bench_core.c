/* bench_core: per-step cost of gear_ctrl_step.
 *
 *   bench_core_<variant> CASE N [QP_ITER_MAX]      CASE = gpc | gpc_qp_worst | smc | sizes
 *
 * Runs N steps of CASE and prints one JSON object: ns per step (CLOCK_MONOTONIC over the N
 * steps), QP sweeps, struct sizes. Under callgrind use --toggle-collect=gear_ctrl_step: only
 * the step itself is counted, so Ir / N is the instruction count per step.
 *
 * gpc, smc: inputs cycle through a precomputed 1024-sample trajectory on the chaotic
 * attractor's scale. gpc_qp_worst: the constrained GPC with tight limits is taken to a state
 * where the QP hits its sweep budget from a cold warm start; before every step that state is
 * restored (memcpy, outside gear_ctrl_step), so each counted step is that worst case. */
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

static gear_ctrl_t ctrl;
static gear_ctrl_t snap;
static gear_ctrl_t probe;

int main(int argc, char **argv)
{
    if ((argc != 3) && (argc != 4)) {
        fprintf(stderr, "usage: %s gpc|gpc_qp_worst|smc|sizes N [QP_ITER_MAX]\n", argv[0]);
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
    int worst = 0;
    if (strcmp(which, "smc") == 0) {
        cfg.mode = GEAR_MODE_SMC;
    } else if (strcmp(which, "gpc_qp_worst") == 0) {
        cfg.gpc.constrained = 1U;
        cfg.gpc.u_max = 0.05;
        cfg.gpc.du_max = 0.002;
        if (argc == 4) {
            cfg.gpc.qp_iter_max = (uint16_t)strtol(argv[3], NULL, 10);
        }
        worst = 1;
    } else if ((strcmp(which, "gpc") != 0) && (strcmp(which, "sizes") != 0)) {
        fprintf(stderr, "unknown case %s\n", which);
        return 2;
    }
    if (gear_ctrl_init(&ctrl, &cfg) != 0) {
        fprintf(stderr, "init failed\n");
        return 1;
    }
    gear_ctrl_out_t out;
    unsigned max_it = 0U;
    if (worst) {
        /* Find a step that exhausts the budget from a cold start: walk the trajectory. */
        int found = 0;
        gear_real_t ua = 0;
        for (unsigned k = 0U; (k < 4U * NTRAJ) && !found; k++) {
            gear_ctrl_in_t in = traj[k % NTRAJ];
            in.u_applied = ua;
            snap = ctrl;
            snap.gpc.nw = 0U; /* a cold start: no warm working set */
            probe = snap;
            (void)gear_ctrl_step(&probe, &in, &out);
            if (out.iterations >= cfg.gpc.qp_iter_max) {
                traj[0] = in;
                found = 1;
            } else {
                (void)gear_ctrl_step(&ctrl, &in, &out);
                ua = out.u;
            }
        }
        if (!found) {
            fprintf(stderr, "no worst-case step found\n");
            return 1;
        }
    }
    const gear_real_t zero = 0;
    gear_real_t ua = zero;
    const double t0 = now_ns();
    for (long i = 0; i < n; i++) {
        if (worst) {
            memcpy(&ctrl, &snap, sizeof(ctrl));
            (void)gear_ctrl_step(&ctrl, &traj[0], &out);
        } else {
            gear_ctrl_in_t *in = &traj[(unsigned long)i % NTRAJ];
            in->u_applied = ua;
            (void)gear_ctrl_step(&ctrl, in, &out);
            ua = out.u;
        }
        max_it = (out.iterations > max_it) ? out.iterations : max_it;
    }
    const double t1 = now_ns();
    printf("{\"case\": \"%s\", \"fixed\": %d, \"steps\": %ld, \"ns_per_step_incl_loop\": %.2f, "
           "\"max_iterations\": %u, \"qp_iter_max\": %u, \"sizeof_gear_ctrl_t\": %u, "
           "\"sizeof_gear_gpc_t\": %u, \"sizeof_gear_smc_t\": %u, \"u_last\": %.9g}\n",
           which, GEAR_FIXED_POINT, n, (t1 - t0) / (double)n, max_it, (unsigned)cfg.gpc.qp_iter_max,
           (unsigned)sizeof(gear_ctrl_t), (unsigned)sizeof(gear_gpc_t), (unsigned)sizeof(gear_smc_t),
           gear_num_to_double(out.u));
    return 0;
}
