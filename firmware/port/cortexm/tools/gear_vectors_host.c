/* Host generator of the QEMU self-test vectors: "recorded inputs made by the host build".
 *
 * Built by firmware/port/cortexm/CMakeLists.txt with the HOST C compiler and linked to the host
 * build's core library (libgear_core_fixed.a or libgear_core_float.a, GEAR_FIXED_POINT to match),
 * so the expected outputs are those of the host builds, not of a second compilation.
 *
 *   gear_vectors_host sim WARMUP STEPS INPUTS_TXT INPUTS_H EXPECT_H
 *       For each self-test case: integrates the plant of eq. (11) (paper constants, f_e = 30,
 *       x(0) = y(0) = 0.01, classical RK4 with 4 substeps per 0.01 sample, as sil/plant.py) for
 *       WARMUP samples open loop onto the chaotic attractor, then STEPS samples in closed loop
 *       with this build's controller. The inputs are quantised like the CAN frames: x, y, u in
 *       counts of 1e-5; u_applied is the last torque frame's value (held over the sample).
 *       Writes the inputs (text and C header) and this build's expected outputs; then searches
 *       the constrained case's capped step (find_cap_state) and writes it and its output too,
 *       and the SMC case's outputs on its boundary-layer grid (smc_layer).
 *   gear_vectors_host replay INPUTS_TXT EXPECT_H
 *       Runs this build's controller on recorded inputs (and the capped step, the SMC layer
 *       grid) and writes its expected outputs.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "gear_ctrl.h"
#include "gear_num.h"
#include "gear_selftest_cases.h"

#define MAX_STEPS 2000

static int32_t inputs[GEAR_ST_CASES][MAX_STEPS][GEAR_VEC_INPUTS];
static gear_vec_expect_t expect[GEAR_ST_CASES][MAX_STEPS];
static int32_t cap_state[GEAR_VEC_CAP_STATE];
static gear_vec_expect_t cap_expect;
static gear_vec_expect_t layer_expect[GEAR_VEC_SMC_LAYER];

static const double EPS = 0.01, F_M = 1.0, OMEGA_E = 0.5, MU = 9.0, F_E = 30.0, K3 = 0.1667, TS = 0.01;

static void rhs(double tau, const double s[2], double u, double d[2])
{
    d[0] = s[1];
    d[1] = -2.0 * EPS * MU * s[1] + K3 * s[0] - K3 * s[0] * s[0] * s[0] +
           EPS * (F_M + F_E * OMEGA_E * OMEGA_E * cos(OMEGA_E * tau)) + u;
}

static void rk4_sample(double *tau, double s[2], double u)
{
    const int sub = 4;
    const double h = TS / sub;
    for (int i = 0; i < sub; i++) {
        double k1[2], k2[2], k3[2], k4[2], t[2];
        rhs(*tau, s, u, k1);
        t[0] = s[0] + h / 2 * k1[0];
        t[1] = s[1] + h / 2 * k1[1];
        rhs(*tau + h / 2, t, u, k2);
        t[0] = s[0] + h / 2 * k2[0];
        t[1] = s[1] + h / 2 * k2[1];
        rhs(*tau + h / 2, t, u, k3);
        t[0] = s[0] + h * k3[0];
        t[1] = s[1] + h * k3[1];
        rhs(*tau + h, t, u, k4);
        s[0] += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]);
        s[1] += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]);
        *tau += h;
    }
}

static int32_t to_counts(double v, double lim)
{
    if (v > lim) {
        v = lim;
    }
    if (v < -lim) {
        v = -lim;
    }
    return (int32_t)lround(v * GEAR_RAW_PER_UNIT);
}

static uint32_t u_bits(gear_real_t u)
{
    uint32_t b;
    _Static_assert(sizeof(gear_real_t) == 4, "the image compares 32-bit outputs");
    memcpy(&b, &u, sizeof b);
    return b;
}

static int step(gear_ctrl_t *c, const int32_t in[GEAR_VEC_INPUTS], gear_vec_expect_t *e, int32_t *u_counts)
{
    gear_ctrl_in_t ci = {gear_num_from_raw(in[GEAR_VEC_X]), gear_num_from_raw(in[GEAR_VEC_Y]),
                         gear_num_from_raw(in[GEAR_VEC_W]), gear_num_from_raw(in[GEAR_VEC_U_APPLIED])};
    gear_ctrl_out_t co;
    int rc = gear_ctrl_step(c, &ci, &co);
    e->u_bits = u_bits(co.u);
    e->flags = co.flags;
    e->iterations = co.iterations;
    if (u_counts != NULL) {
        *u_counts = gear_num_to_raw(co.u);
    }
    return rc;
}

static int init_case(unsigned k, gear_ctrl_t *c)
{
    gear_ctrl_cfg_t cfg;
    gear_selftest_case_cfg(k, &cfg);
    int rc = gear_ctrl_init(c, &cfg);
    if (rc != 0) {
        fprintf(stderr, "gear_vectors_host: gear_ctrl_init(%s) = %d\n", gear_selftest_case_name(k), rc);
    }
    return rc;
}

static int simulate(int warmup, int steps)
{
    for (unsigned k = 0; k < GEAR_ST_CASES; k++) {
        static gear_ctrl_t c;
        if (init_case(k, &c) != 0) {
            return 1;
        }
        double tau = 0.0, s[2] = {0.01, 0.01};
        for (int i = 0; i < warmup; i++) {
            rk4_sample(&tau, s, 0.0);
        }
        int32_t u_applied = 0;
        for (int i = 0; i < steps; i++) {
            int32_t *in = inputs[k][i];
            in[GEAR_VEC_X] = to_counts(s[0], 5.0);
            in[GEAR_VEC_Y] = to_counts(s[1], 5.0);
            in[GEAR_VEC_W] = 0;
            in[GEAR_VEC_U_APPLIED] = u_applied;
            int32_t u_cmd = 0;
            if (step(&c, in, &expect[k][i], &u_cmd) != 0) {
                fprintf(stderr, "gear_vectors_host: step %d of %s failed\n", i, gear_selftest_case_name(k));
                return 1;
            }
            if (u_cmd > 400000) {
                u_cmd = 400000;
            }
            if (u_cmd < -400000) {
                u_cmd = -400000;
            }
            u_applied = u_cmd; /* the torque frame, applied over the next sample */
            rk4_sample(&tau, s, (double)u_applied / GEAR_RAW_PER_UNIT);
        }
    }
    return 0;
}

/* The constrained case primed by its first GEAR_VEC_CAP_PRIME steps, then the capped step from
 * cap_state; its output into cap_expect. Returns 0, or 1 when the step failed. */
static int cap_step(gear_ctrl_t *c)
{
    if (init_case(GEAR_ST_GPC_CON, c) != 0) {
        return 1;
    }
    for (int i = 0; i < GEAR_VEC_CAP_PRIME; i++) {
        gear_vec_expect_t e;
        if (step(c, inputs[GEAR_ST_GPC_CON][i], &e, NULL) != 0) {
            return 1;
        }
    }
    gear_selftest_cap_state(c, cap_state);
    return step(c, &cap_state[GEAR_VEC_CAP_IN], &cap_expect, NULL) != 0;
}

/* A deterministic search (32-bit LCG) over random histories and inputs on the attractor's
 * scale, in counts, for a step whose QP the cap stops (GEAR_FLAG_QP_CAPPED at qp_iter_max
 * changes): the worst case the cap allows. */
static int find_cap_state(void)
{
    static gear_ctrl_t c;
    gear_ctrl_cfg_t cfg;
    gear_selftest_case_cfg(GEAR_ST_GPC_CON, &cfg);
    const double reach = cfg.gpc.u_max + cfg.gpc.du_max;
    uint32_t s = 20240610u;
    for (long tries = 0; tries < 2000000L; tries++) {
        double r[7];
        for (int j = 0; j < 7; j++) {
            s = s * 1664525u + 1013904223u;
            r[j] = (double)(s >> 8) / 16777216.0 * 2.0 - 1.0; /* [-1, 1) */
        }
        cap_state[GEAR_VEC_CAP_Y_PREV] = (int32_t)lround(0.5 * r[0] * GEAR_RAW_PER_UNIT);
        cap_state[GEAR_VEC_CAP_U_PREV] = (int32_t)lround(reach * r[1] * GEAR_RAW_PER_UNIT);
        cap_state[GEAR_VEC_CAP_DY] = (int32_t)lround(0.01 * r[2] * GEAR_RAW_PER_UNIT);
        int32_t *in = &cap_state[GEAR_VEC_CAP_IN];
        in[GEAR_VEC_X] = (int32_t)lround(2.0 * r[3] * GEAR_RAW_PER_UNIT);
        in[GEAR_VEC_Y] = cap_state[GEAR_VEC_CAP_Y_PREV] + (int32_t)lround(0.01 * r[4] * GEAR_RAW_PER_UNIT);
        in[GEAR_VEC_W] = 0;
        in[GEAR_VEC_U_APPLIED] = cap_state[GEAR_VEC_CAP_U_PREV] + (int32_t)lround(0.002 * r[5] * GEAR_RAW_PER_UNIT);
        if (cap_step(&c) != 0) {
            return 1;
        }
        if (((cap_expect.flags & GEAR_FLAG_QP_CAPPED) != 0u) && (cap_expect.iterations >= cfg.gpc.qp_iter_max)) {
            return 0;
        }
    }
    fprintf(stderr, "gear_vectors_host: no capped step found\n");
    return 1;
}

static int replay(int steps)
{
    for (unsigned k = 0; k < GEAR_ST_CASES; k++) {
        static gear_ctrl_t c;
        if (init_case(k, &c) != 0) {
            return 1;
        }
        for (int i = 0; i < steps; i++) {
            if (step(&c, inputs[k][i], &expect[k][i], NULL) != 0) {
                return 1;
            }
        }
    }
    return 0;
}

static int write_inputs_txt(const char *path, int steps)
{
    FILE *f = fopen(path, "w");
    if (f == NULL) {
        perror(path);
        return 1;
    }
    fprintf(f, "%d\n", steps);
    for (unsigned k = 0; k < GEAR_ST_CASES; k++) {
        for (int i = 0; i < steps; i++) {
            const int32_t *in = inputs[k][i];
            fprintf(f, "%ld %ld %ld %ld\n", (long)in[0], (long)in[1], (long)in[2], (long)in[3]);
        }
    }
    for (int j = 0; j < GEAR_VEC_CAP_STATE; j++) {
        fprintf(f, "%ld%c", (long)cap_state[j], (j + 1 < GEAR_VEC_CAP_STATE) ? ' ' : '\n');
    }
    return fclose(f) != 0;
}

static int read_inputs_txt(const char *path, int *steps)
{
    FILE *f = fopen(path, "r");
    if (f == NULL) {
        perror(path);
        return 1;
    }
    if ((fscanf(f, "%d", steps) != 1) || (*steps < 1) || (*steps > MAX_STEPS)) {
        fclose(f);
        return 1;
    }
    for (unsigned k = 0; k < GEAR_ST_CASES; k++) {
        for (int i = 0; i < *steps; i++) {
            long v[4];
            if (fscanf(f, "%ld %ld %ld %ld", &v[0], &v[1], &v[2], &v[3]) != 4) {
                fclose(f);
                return 1;
            }
            for (int j = 0; j < 4; j++) {
                inputs[k][i][j] = (int32_t)v[j];
            }
        }
    }
    for (int j = 0; j < GEAR_VEC_CAP_STATE; j++) {
        long v;
        if (fscanf(f, "%ld", &v) != 1) {
            fclose(f);
            return 1;
        }
        cap_state[j] = (int32_t)v;
    }
    fclose(f);
    return 0;
}

static int write_inputs_h(const char *path, int steps)
{
    FILE *f = fopen(path, "w");
    if (f == NULL) {
        perror(path);
        return 1;
    }
    fprintf(f, "/* Generated by gear_vectors_host (host build, closed loop on the plant of eq. 11). */\n");
    fprintf(f, "#define GEAR_VEC_STEPS %d\n", steps);
    fprintf(f, "static const int32_t gear_vec_inputs[GEAR_ST_CASES][GEAR_VEC_STEPS][GEAR_VEC_INPUTS] = {\n");
    for (unsigned k = 0; k < GEAR_ST_CASES; k++) {
        fprintf(f, "{\n");
        for (int i = 0; i < steps; i++) {
            const int32_t *in = inputs[k][i];
            fprintf(f, "{%ld, %ld, %ld, %ld},\n", (long)in[0], (long)in[1], (long)in[2], (long)in[3]);
        }
        fprintf(f, "},\n");
    }
    fprintf(f, "};\n");
    fprintf(f, "static const int32_t gear_vec_cap_state[GEAR_VEC_CAP_STATE] = {");
    for (int j = 0; j < GEAR_VEC_CAP_STATE; j++) {
        fprintf(f, "%ld%s", (long)cap_state[j], (j + 1 < GEAR_VEC_CAP_STATE) ? ", " : "};\n");
    }
    return fclose(f) != 0;
}

/* The SMC case on its boundary-layer grid (gear_selftest_smc_layer_input), into layer_expect.
 * Refuses a grid that misses one of the three regions s < -phi, |s| < phi, s > phi. */
static int smc_layer(void)
{
    static gear_ctrl_t c;
    if (init_case(GEAR_ST_SMC, &c) != 0) {
        return 1;
    }
    gear_ctrl_cfg_t cfg;
    gear_selftest_case_cfg(GEAR_ST_SMC, &cfg);
    unsigned below = 0, inside = 0, above = 0;
    for (unsigned i = 0; i < GEAR_VEC_SMC_LAYER; i++) {
        int32_t in[GEAR_VEC_INPUTS];
        gear_selftest_smc_layer_input(i, in);
        const double s = ((double)in[GEAR_VEC_Y] + cfg.smc.lambda * (double)in[GEAR_VEC_X]) / GEAR_RAW_PER_UNIT;
        below += (s < -cfg.smc.phi) ? 1U : 0U;
        inside += (fabs(s) < cfg.smc.phi) ? 1U : 0U;
        above += (s > cfg.smc.phi) ? 1U : 0U;
        if (step(&c, in, &layer_expect[i], NULL) != 0) {
            fprintf(stderr, "gear_vectors_host: SMC layer point %u failed\n", i);
            return 1;
        }
    }
    if ((below == 0U) || (inside == 0U) || (above == 0U)) {
        fprintf(stderr, "gear_vectors_host: SMC layer grid: %u points below, %u inside, %u above the layer\n",
                below, inside, above);
        return 1;
    }
    return 0;
}

static int write_expect_h(const char *path, int steps)
{
    FILE *f = fopen(path, "w");
    if (f == NULL) {
        perror(path);
        return 1;
    }
    fprintf(f, "/* Generated by gear_vectors_host: outputs of the host %s build of the core. */\n",
            GEAR_FIXED_POINT ? "fixed-point" : "floating-point");
    fprintf(f, "#define GEAR_VEC_FIXED_POINT %d\n", GEAR_FIXED_POINT);
    fprintf(f, "static const gear_vec_expect_t gear_vec_expect[GEAR_ST_CASES][GEAR_VEC_STEPS] = {\n");
    for (unsigned k = 0; k < GEAR_ST_CASES; k++) {
        fprintf(f, "{\n");
        for (int i = 0; i < steps; i++) {
            const gear_vec_expect_t *e = &expect[k][i];
            fprintf(f, "{0x%08lxu, %u, %u},\n", (unsigned long)e->u_bits, (unsigned)e->flags, (unsigned)e->iterations);
        }
        fprintf(f, "},\n");
    }
    fprintf(f, "};\n");
    fprintf(f, "static const gear_vec_expect_t gear_vec_cap_expect = {0x%08lxu, %u, %u};\n",
            (unsigned long)cap_expect.u_bits, (unsigned)cap_expect.flags, (unsigned)cap_expect.iterations);
    fprintf(f, "static const gear_vec_expect_t gear_vec_smc_layer_expect[GEAR_VEC_SMC_LAYER] = {\n");
    for (unsigned i = 0; i < GEAR_VEC_SMC_LAYER; i++) {
        const gear_vec_expect_t *e = &layer_expect[i];
        fprintf(f, "{0x%08lxu, %u, %u},\n", (unsigned long)e->u_bits, (unsigned)e->flags, (unsigned)e->iterations);
    }
    fprintf(f, "};\n");
    return fclose(f) != 0;
}

int main(int argc, char **argv)
{
    if ((argc == 7) && (strcmp(argv[1], "sim") == 0)) {
        int warmup = atoi(argv[2]);
        int steps = atoi(argv[3]);
        if ((warmup < 0) || (steps < 1) || (steps > MAX_STEPS)) {
            fprintf(stderr, "gear_vectors_host: bad WARMUP/STEPS\n");
            return 2;
        }
        if ((simulate(warmup, steps) != 0) || (find_cap_state() != 0)) {
            return 1;
        }
        return write_inputs_txt(argv[4], steps) || write_inputs_h(argv[5], steps) || smc_layer() ||
               write_expect_h(argv[6], steps);
    }
    if ((argc == 4) && (strcmp(argv[1], "replay") == 0)) {
        int steps = 0;
        if (read_inputs_txt(argv[2], &steps) != 0) {
            fprintf(stderr, "gear_vectors_host: cannot read %s\n", argv[2]);
            return 1;
        }
        static gear_ctrl_t c;
        return replay(steps) || cap_step(&c) || smc_layer() || write_expect_h(argv[3], steps);
    }
    fprintf(stderr, "usage: %s sim WARMUP STEPS INPUTS_TXT INPUTS_H EXPECT_H | replay INPUTS_TXT EXPECT_H\n", argv[0]);
    return 2;
}
