/* bench_qp_harness: the project's constrained-GPC QP (gear_gpc_qp_solve) and DAQP's C solver on
 * the same QP set, timed in one process without any Python in the loop. Built at run time by
 * tests/bench/bench_qp.py from the core's sources and DAQP's C sources (from its PyPI sdist);
 * nothing of DAQP is kept in the repository.
 *
 *   bench_qp_harness SET.bin OUT.bin MODE REPEATS     MODE = warm | cold
 *
 * SET.bin (little-endian): int32 nu, int32 n, double u_max, du_max, H[nu*nu], then per instance
 * ustar[nu], u_prev, lo[nc], hi[nc] (nc = 2nu-1; lo/hi as the core builds them).
 * OUT.bin: per instance double du_ours, du_daqp, ns_ours, ns_daqp (the minimum over REPEATS),
 * capped (1 when the project's solve was capped: GEAR_FLAG_QP_CAPPED, at its default cap), and
 * the project's working-set changes.
 * Under callgrind, --toggle-collect=solve_ours / solve_daqp counts each solver alone. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "api.h"
#include "constants.h"
#include "gear_ctrl.h"
#include "types.h"

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

static gear_ctrl_t ctrl;
static DAQPWorkspace work;
static DAQPProblem qp;
static c_float *x, *f, *bu, *bl, *lam;
static double *H;
static int nu, nc;
static uint16_t last_flags;
static uint16_t last_changes;

__attribute__((noinline)) gear_real_t solve_ours(const gear_real_t *us, gear_real_t up);
__attribute__((noinline)) gear_real_t solve_ours(const gear_real_t *us, gear_real_t up)
{
    return gear_gpc_qp_solve(&ctrl.gpc, us, up, &last_flags, &last_changes);
}

__attribute__((noinline)) double solve_daqp(const double *us, const double *lo, const double *hi);
__attribute__((noinline)) double solve_daqp(const double *us, const double *lo, const double *hi)
{
    for (int i = 0; i < nu; i++) {
        double s = 0.0;
        for (int k = 0; k < nu; k++) {
            s += H[i * nu + k] * us[k];
        }
        f[i] = -s;
    }
    for (int c = 0; c < nc; c++) {
        bu[c] = hi[c];
        bl[c] = lo[c];
    }
    daqp_update_ldp(DAQP_UPDATE_v + DAQP_UPDATE_d, &work, &qp);
    DAQPResult res = {0};
    res.x = x;
    res.lam = lam;
    daqp_solve(&res, &work);
    return (res.exitflag > 0) ? x[0] : 1e300;
}

int main(int argc, char **argv)
{
    if (argc != 5) {
        fprintf(stderr, "usage: %s SET.bin OUT.bin warm|cold REPEATS\n", argv[0]);
        return 2;
    }
    FILE *fp = fopen(argv[1], "rb");
    int32_t hdr[2];
    double lim[2];
    if (!fp || fread(hdr, 4, 2, fp) != 2 || fread(lim, 8, 2, fp) != 2) {
        return 1;
    }
    nu = hdr[0];
    const int n = hdr[1];
    nc = 2 * nu - 1;
    const int cold = strcmp(argv[3], "cold") == 0;
    const int reps = atoi(argv[4]);
    H = malloc(sizeof(double) * (size_t)(nu * nu));
    const size_t rec = (size_t)(nu + 1 + 2 * nc);
    double *data = malloc(sizeof(double) * rec * (size_t)n);
    if (fread(H, 8, (size_t)(nu * nu), fp) != (size_t)(nu * nu) || fread(data, 8, rec * (size_t)n, fp) != rec * (size_t)n) {
        return 1;
    }
    fclose(fp);
    /* ours */
    gear_ctrl_cfg_t cfg;
    gear_ctrl_default_cfg(&cfg);
    cfg.gpc.constrained = 1U;
    cfg.gpc.u_max = lim[0];
    cfg.gpc.du_max = lim[1];
    cfg.gpc.nu = (uint8_t)nu;
    if (gear_ctrl_init(&ctrl, &cfg) != 0) {
        return 1;
    }
    /* DAQP: the du rows and the merged first move are simple bounds (ms = nu), the u rows general */
    static c_float Hq[64], A[64];
    for (int i = 0; i < nu * nu; i++) {
        Hq[i] = H[i];
    }
    for (int r = 0; r < nu - 1; r++) {
        for (int k = 0; k < nu; k++) {
            A[r * nu + k] = (k <= r + 1) ? 1.0 : 0.0;
        }
    }
    x = calloc((size_t)nu, sizeof(c_float));
    f = calloc((size_t)nu, sizeof(c_float));
    bu = calloc((size_t)nc, sizeof(c_float));
    bl = calloc((size_t)nc, sizeof(c_float));
    lam = calloc((size_t)nc, sizeof(c_float));
    qp.n = nu;
    qp.m = nc;
    qp.ms = nu;
    qp.H = Hq;
    qp.f = f;
    qp.A = A;
    qp.bupper = bu;
    qp.blower = bl;
    qp.sense = calloc((size_t)nc, sizeof(int));
    for (int c = 0; c < nc; c++) {
        bu[c] = 1.0;
        bl[c] = -1.0;
    }
    c_float st = 0;
    if (setup_daqp(&qp, &work, &st) < 0) {
        fprintf(stderr, "setup_daqp failed\n");
        return 1;
    }
    double *out = malloc(sizeof(double) * 6 * (size_t)n);
    for (int k = 0; k < n; k++) {
        out[6 * k + 2] = 1e300;
        out[6 * k + 3] = 1e300;
    }
    for (int r = 0; r < reps; r++) {
        gear_gpc_reset(&ctrl.gpc);
        daqp_deactivate_constraints(&work);
        for (int k = 0; k < n; k++) {
            const double *d = data + rec * (size_t)k;
            gear_real_t us[8];
            for (int i = 0; i < nu; i++) {
                us[i] = (gear_real_t)d[i];
            }
            if (cold) {
                ctrl.gpc.nw = 0U;
                daqp_deactivate_constraints(&work);
            }
            double t0 = now_ns();
            const gear_real_t du = solve_ours(us, (gear_real_t)d[nu]);
            double t1 = now_ns();
            const double dd = solve_daqp(d, d + nu + 1, d + nu + 1 + nc);
            double t2 = now_ns();
            out[6 * k] = (double)du;
            out[6 * k + 1] = dd;
            out[6 * k + 2] = (t1 - t0 < out[6 * k + 2]) ? t1 - t0 : out[6 * k + 2];
            out[6 * k + 3] = (t2 - t1 < out[6 * k + 3]) ? t2 - t1 : out[6 * k + 3];
            out[6 * k + 4] = ((last_flags & GEAR_FLAG_QP_CAPPED) != 0U) ? 1.0 : 0.0;
            out[6 * k + 5] = (double)last_changes;
        }
    }
    /* the clock's own cost, subtracted from both */
    double ovh = 1e300;
    for (int i = 0; i < 1000; i++) {
        double a = now_ns();
        double b = now_ns();
        ovh = (b - a < ovh) ? b - a : ovh;
    }
    for (int k = 0; k < n; k++) {
        out[6 * k + 2] -= ovh;
        out[6 * k + 3] -= ovh;
    }
    fp = fopen(argv[2], "wb");
    fwrite(out, sizeof(double), 6 * (size_t)n, fp);
    fclose(fp);
    printf("{\"clock_overhead_ns\": %.1f}\n", ovh);
    return 0;
}
