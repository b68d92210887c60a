/* QEMU self-test image (mps2-an386 = Cortex-M4F, microbit = Cortex-M0): runs the control core,
 * compiled from the same sources as every other build, on the host-recorded vectors
 * (gear_vec_inputs.h, gear_vec_expect.h, generated at build time from the host build), checks
 * the outputs and measures instructions per step. Output: semihosting, one "key=value" line per
 * result, parsed by tests/test_arm_qemu.py and tests/bench/bench_arm.py; exit status 0 = pass.
 *
 * Instruction counts: under qemu-system-arm -icount shift=0 every instruction advances virtual
 * time by exactly 1 ns, and SysTick (processor clock: 25 MHz on mps2-an386, 16 MHz on microbit)
 * counts virtual time, so one SysTick count is 40 (62.5) instructions. A single step is too
 * short for that resolution, so every figure comes from a window of R repetitions minus the same
 * window around an empty function (2 instructions, naked asm): the quantisation error is at most
 * two counts per window, i.e. 2 * 40 / R instructions. The CALIB line checks the method on a
 * function of exactly 1000 NOPs + BX LR. A figure is the instructions executed inside the step
 * function including its return, excluding the caller's BL. */
#include <stdint.h>
#include <string.h>

#include "gear_app.h"
#include "gear_board.h"
#include "gear_cm_regs.h"
#include "gear_ctrl.h"
#include "gear_num.h"
#include "gear_selftest_cases.h"
#include "gear_semihost.h"
#include "gear_startup.h"
#include "gear_tick.h"

#include "gear_vec_inputs.h"
#include "gear_vec_expect.h"

#if GEAR_VEC_FIXED_POINT != GEAR_FIXED_POINT
#error "gear_vec_expect.h was generated for the other numeric build"
#endif

#if defined(GEAR_BOARD_MPS2_AN386)
#define NS_PER_TICK_X2 80u /* 25 MHz */
#elif defined(GEAR_BOARD_MICROBIT)
#define NS_PER_TICK_X2 125u /* 16 MHz */
#else
#error "the self-test runs on the QEMU boards only"
#endif
#define DUMMY_INSNS 2u
#define REPEAT 100u
#define REFINE_CANDIDATES 8u
#define SCAN_ALL_TICKS 100u /* 4000 (6250) instructions */

/* Float tolerance (see the test): one count of the torque frame (1e-5), the resolution u is sent
 * with, and a 1e-6 relative part; the measured maximum difference is reported. */
#define FLOAT_TOL_ABS 1e-5f
#define FLOAT_TOL_REL 1e-6f

typedef int (*stepper_t)(gear_ctrl_t *c, const gear_ctrl_in_t *in, gear_ctrl_out_t *out);

int gear_st_dummy(gear_ctrl_t *c, const gear_ctrl_in_t *in, gear_ctrl_out_t *out);
void gear_st_nop1000(void);
void gear_st_nop0(void);

/* Exactly two instructions (MOVS, BX LR): the baseline of every window; and a function of
 * exactly 1000 NOPs + BX LR for the calibration. File-scope assembly, so the compiler adds
 * nothing (no prologue). */
#define GEAR_ST_ASM_FUNC(name, body)                                                               \
    __asm__(".pushsection .text." #name ",\"ax\",%progbits\n\t.balign 4\n\t.global " #name "\n\t.type " #name \
            ", %function\n\t.thumb_func\n" #name ":\n\t" body "\n\t.size " #name ", . - " #name "\n\t.popsection")
GEAR_ST_ASM_FUNC(gear_st_dummy, "movs r0, #0\n\tbx lr");
GEAR_ST_ASM_FUNC(gear_st_nop0, "movs r0, #0\n\tbx lr");
GEAR_ST_ASM_FUNC(gear_st_nop1000, ".rept 1000\n\tnop\n\t.endr\n\tbx lr");

static gear_ctrl_t ctrl;
static gear_ctrl_t snapshot;
static uint16_t step_ticks[GEAR_VEC_STEPS];
static uint32_t failures;

static void timer_start(void)
{
    SYST_CSR = 0u;
    SYST_RVR = SYST_RVR_MAX;
    SYST_CVR = 0u;
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_ENABLE; /* no interrupt: the self-test polls */
}

/* An up-counting 24-bit tick; differences are taken modulo 2^24 (every window is far shorter
 * than 2^24 ticks: 0.67 s of virtual time = 6.7e8 instructions on the M4 board). */
static inline uint32_t now_ticks(void) { return SYST_RVR_MAX - SYST_CVR; }
static inline uint32_t ticks_between(uint32_t a, uint32_t b) { return (b - a) & SYST_RVR_MAX; }

/* Instructions x100 from a tick difference over n repetitions. */
static uint32_t insn_x100(uint32_t ticks, uint32_t n) { return (uint32_t)(((uint64_t)ticks * NS_PER_TICK_X2 * 50u) / n); }

static void put_kv_u(const char *key, uint32_t v)
{
    gear_semihost_puts(" ");
    gear_semihost_puts(key);
    gear_semihost_puts("=");
    gear_semihost_put_u32(v);
}

static void to_input(const int32_t raw[GEAR_VEC_INPUTS], gear_ctrl_in_t *in)
{
    in->x = gear_num_from_raw(raw[GEAR_VEC_X]);
    in->y = gear_num_from_raw(raw[GEAR_VEC_Y]);
    in->w = gear_num_from_raw(raw[GEAR_VEC_W]);
    in->u_applied = gear_num_from_raw(raw[GEAR_VEC_U_APPLIED]);
}

#if GEAR_FIXED_POINT
static uint32_t bits_of(gear_real_t u)
{
    uint32_t b;
    memcpy(&b, &u, sizeof b);
    return b;
}
#endif

static int init_case(unsigned k)
{
    gear_ctrl_cfg_t cfg;
    gear_selftest_case_cfg(k, &cfg);
    return gear_ctrl_init(&ctrl, &cfg);
}

static void calibrate(void)
{
    uint32_t t0 = now_ticks();
    for (uint32_t r = 0u; r < REPEAT; r++) {
        gear_st_nop1000();
    }
    uint32_t t1 = now_ticks();
    for (uint32_t r = 0u; r < REPEAT; r++) {
        gear_st_nop0();
    }
    uint32_t t2 = now_ticks();
    uint32_t with = ticks_between(t0, t1);
    uint32_t base = ticks_between(t1, t2);
    gear_semihost_puts("CALIB");
    put_kv_u("expected_x100", 100000u + 100u); /* 1000 NOPs + BX LR */
    put_kv_u("measured_x100", insn_x100(with - base, REPEAT) + 100u * DUMMY_INSNS);
    put_kv_u("resolution_x100", insn_x100(2u, REPEAT));
    gear_semihost_puts("\n");
}

/* Exact instructions (x100) of one step from the state in `snapshot`: REPEAT replays of the
 * step from a copy of the snapshot, minus REPEAT replays around the empty function. Inlined into
 * each caller: the static stack bound (tests/bench/arm_size.py) takes an indirect call as a call
 * of any function not yet on the path, so an out-of-line copy would look recursive. */
static inline __attribute__((always_inline)) uint32_t measure_from_snapshot(const gear_ctrl_in_t *in)
{
    gear_ctrl_out_t out;
    stepper_t volatile fns[2] = {gear_ctrl_step, gear_st_dummy};
    uint32_t ticks[2];
    for (unsigned f = 0u; f < 2u; f++) {
        stepper_t fn = fns[f];
        uint32_t t0 = now_ticks();
        for (uint32_t r = 0u; r < REPEAT; r++) {
            ctrl = snapshot;
            (void)fn(&ctrl, in, &out);
        }
        ticks[f] = ticks_between(t0, now_ticks());
    }
    return insn_x100(ticks[0] - ticks[1], REPEAT) + 100u * DUMMY_INSNS;
}

/* The worst step of case k, exactly: one pass over the vector that, at each step marked in
 * step_ticks (non-zero), measures it from a snapshot of the state before it. */
static uint32_t worst_marked_step(unsigned k, uint32_t *worst_step)
{
    uint32_t worst = 0u;
    (void)init_case(k);
    for (uint32_t i = 0u; i < GEAR_VEC_STEPS; i++) {
        gear_ctrl_in_t in;
        gear_ctrl_out_t out;
        to_input(gear_vec_inputs[k][i], &in);
        if (step_ticks[i] != 0u) {
            snapshot = ctrl;
            uint32_t x = measure_from_snapshot(&in);
            ctrl = snapshot;
            if (x > worst) {
                worst = x;
                *worst_step = i;
            }
        }
        (void)gear_ctrl_step(&ctrl, &in, &out);
    }
    return worst;
}

/* Mean instructions (x100) per step over the vector: the whole run minus the same loop around
 * the empty function (input conversion and loop overhead cancel). */
static uint32_t mean_steps(unsigned k)
{
    stepper_t volatile fns[2] = {gear_ctrl_step, gear_st_dummy};
    uint32_t ticks[2];
    for (unsigned f = 0u; f < 2u; f++) {
        stepper_t fn = fns[f];
        gear_ctrl_in_t in;
        gear_ctrl_out_t out;
        (void)init_case(k);
        uint32_t t0 = now_ticks();
        for (uint32_t i = 0u; i < GEAR_VEC_STEPS; i++) {
            to_input(gear_vec_inputs[k][i], &in);
            (void)fn(&ctrl, &in, &out);
        }
        ticks[f] = ticks_between(t0, now_ticks());
    }
    return insn_x100(ticks[0] - ticks[1], GEAR_VEC_STEPS) + 100u * DUMMY_INSNS;
}

static bool output_matches(const gear_ctrl_out_t *out, const gear_vec_expect_t *e, float *abs_err)
{
#if GEAR_FIXED_POINT
    *abs_err = 0.0f;
    return (bits_of(out->u) == e->u_bits) && (out->flags == e->flags) && (out->iterations == e->iterations);
#else
    float want;
    memcpy(&want, &e->u_bits, sizeof want);
    float d = out->u - want;
    d = (d < 0.0f) ? -d : d;
    float mag = (want < 0.0f) ? -want : want;
    *abs_err = d;
    /* flags and iterations may legitimately differ by one sweep near a convergence threshold
     * in float; only u is compared, with the tolerance. */
    return d <= FLOAT_TOL_ABS + FLOAT_TOL_REL * mag;
#endif
}

static void run_case(unsigned k)
{
    uint32_t t0 = now_ticks();
    int rc = init_case(k);
    uint32_t init_ticks = ticks_between(t0, now_ticks());
    if (rc != 0) {
        gear_semihost_puts("ERROR gear_ctrl_init failed case=");
        gear_semihost_puts(gear_selftest_case_name(k));
        gear_semihost_puts("\n");
        failures++;
        return;
    }
    /* Pass A: check every output, time each step coarsely to find the worst candidates. */
    uint32_t mismatches = 0u, first_bad = UINT32_MAX, max_iter = 0u, qp_active = 0u;
    float max_err = 0.0f;
    for (uint32_t i = 0u; i < GEAR_VEC_STEPS; i++) {
        gear_ctrl_in_t in;
        gear_ctrl_out_t out;
        to_input(gear_vec_inputs[k][i], &in);
        uint32_t a = now_ticks();
        int src = gear_ctrl_step(&ctrl, &in, &out);
        uint32_t d = ticks_between(a, now_ticks());
        step_ticks[i] = (uint16_t)((d > 0xFFFFu) ? 0xFFFFu : d);
        float err = 0.0f;
        if ((src != 0) || !output_matches(&out, &gear_vec_expect[k][i], &err)) {
            mismatches++;
            if (first_bad == UINT32_MAX) {
                first_bad = i;
            }
        }
        if (err > max_err) {
            max_err = err;
        }
        if (out.iterations > max_iter) {
            max_iter = out.iterations;
        }
        if ((out.flags & GEAR_FLAG_QP_ACTIVE) != 0u) {
            qp_active++;
        }
    }
    /* Worst step, exactly. Cheap steps (coarse time below SCAN_ALL_TICKS) are all measured:
     * their counts differ by a few instructions, below the coarse resolution. Expensive ones
     * (the constrained QP) differ by whole sweeps, so the coarse times rank them and only the
     * REFINE_CANDIDATES slowest are measured. */
    uint32_t coarse_max = 0u;
    for (uint32_t i = 0u; i < GEAR_VEC_STEPS; i++) {
        coarse_max = (step_ticks[i] > coarse_max) ? step_ticks[i] : coarse_max;
    }
    if (coarse_max <= SCAN_ALL_TICKS) {
        for (uint32_t i = 0u; i < GEAR_VEC_STEPS; i++) {
            step_ticks[i] = 1u;
        }
    } else {
        static uint8_t keep[GEAR_VEC_STEPS];
        memset(keep, 0, sizeof keep);
        for (uint32_t c = 0u; c < REFINE_CANDIDATES; c++) {
            uint32_t best = UINT32_MAX;
            for (uint32_t i = 0u; i < GEAR_VEC_STEPS; i++) {
                if ((keep[i] == 0u) && ((best == UINT32_MAX) || (step_ticks[i] > step_ticks[best]))) {
                    best = i;
                }
            }
            keep[best] = 1u;
        }
        for (uint32_t i = 0u; i < GEAR_VEC_STEPS; i++) {
            step_ticks[i] = keep[i];
        }
    }
    uint32_t worst_step = 0u;
    uint32_t worst_x100 = worst_marked_step(k, &worst_step);
    uint32_t mean_x100 = mean_steps(k);

    gear_semihost_puts("RESULT");
    gear_semihost_puts(" case=");
    gear_semihost_puts(gear_selftest_case_name(k));
    gear_semihost_puts(" numeric=");
    gear_semihost_puts(GEAR_FIXED_POINT ? "fixed" : "float");
    put_kv_u("steps", GEAR_VEC_STEPS);
    put_kv_u("mismatches", mismatches);
    put_kv_u("first_mismatch", (first_bad == UINT32_MAX) ? 0u : first_bad);
    put_kv_u("max_abs_err_e9", (uint32_t)(max_err * 1e9f));
    put_kv_u("qp_active_steps", qp_active);
    put_kv_u("max_iterations", max_iter);
    put_kv_u("insn_mean_x100", mean_x100);
    put_kv_u("insn_max_x100", worst_x100);
    put_kv_u("insn_max_step", worst_step);
    put_kv_u("init_insn", insn_x100(init_ticks, 1u) / 100u);
    gear_semihost_puts("\n");
    if (mismatches != 0u) {
        failures++;
    }
}

/* The constrained case's worst step at its cap (gear_selftest_cases.h: the capped step the host
 * generator found): checked against the host build like every step, and measured exactly from
 * its snapshot. Reported as case gpc_qp_cap with one step. */
static void run_cap(void)
{
    int rc = init_case(GEAR_ST_GPC_CON);
    for (uint32_t i = 0u; (rc == 0) && (i < GEAR_VEC_CAP_PRIME); i++) {
        gear_ctrl_in_t in;
        gear_ctrl_out_t out;
        to_input(gear_vec_inputs[GEAR_ST_GPC_CON][i], &in);
        rc = gear_ctrl_step(&ctrl, &in, &out);
    }
    if (rc != 0) {
        gear_semihost_puts("ERROR the capped step's set-up failed\n");
        failures++;
        return;
    }
    gear_selftest_cap_state(&ctrl, gear_vec_cap_state);
    snapshot = ctrl;
    gear_ctrl_in_t in;
    gear_ctrl_out_t out;
    to_input(&gear_vec_cap_state[GEAR_VEC_CAP_IN], &in);
    float err = 0.0f;
    const int src = gear_ctrl_step(&ctrl, &in, &out);
    const uint32_t mismatches = ((src != 0) || !output_matches(&out, &gear_vec_cap_expect, &err)) ? 1u : 0u;
    const uint32_t x100 = measure_from_snapshot(&in);
    gear_semihost_puts("RESULT case=gpc_qp_cap numeric=");
    gear_semihost_puts(GEAR_FIXED_POINT ? "fixed" : "float");
    put_kv_u("steps", 1u);
    put_kv_u("mismatches", mismatches);
    put_kv_u("first_mismatch", 0u);
    put_kv_u("max_abs_err_e9", (uint32_t)(err * 1e9f));
    put_kv_u("qp_active_steps", ((out.flags & GEAR_FLAG_QP_ACTIVE) != 0u) ? 1u : 0u);
    put_kv_u("max_iterations", out.iterations);
    put_kv_u("capped", ((out.flags & GEAR_FLAG_QP_CAPPED) != 0u) ? 1u : 0u);
    put_kv_u("insn_mean_x100", x100);
    put_kv_u("insn_max_x100", x100);
    put_kv_u("insn_max_step", 0u);
    put_kv_u("init_insn", 0u);
    gear_semihost_puts("\n");
    if (mismatches != 0u) {
        failures++;
    }
}

/* The image's double comparisons (init code; on ARMv6-M the core's own __aeabi_dcmp* helpers,
 * gear_gpc.c) against the order of a table: every pair of the values below, each of <, <=, >=,
 * >, == and !=, read through volatile so the compiler calls the helpers. rank: the order (equal
 * ranks are equal values, -0 and +0), -1 for NaN, which compares false (!= true) with anything. */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wfloat-equal" /* exact equality is what is tested */
static void dcmp_test(void)
{
    /* infinities and NaNs from GCC's builtins (1.0 / 0.0 and 0.0 / 0.0 are cppcheck findings) */
    static const double v[] = {-__builtin_inf(), -1e300, -1.0, -0x1p-1074, -0.0, 0.0, 0x1p-1074, 0x1p-1022,
                               1.0, 1.0 + 0x1p-52, 1e300, __builtin_inf(), __builtin_nan(""), -__builtin_nan("")};
    static const int rank[] = {0, 1, 2, 3, 4, 4, 5, 6, 7, 8, 9, 10, -1, -1};
    const unsigned n = (unsigned)(sizeof rank / sizeof rank[0]);
    uint32_t bad = 0u;
    for (unsigned i = 0u; i < n; i++) {
        for (unsigned j = 0u; j < n; j++) {
            const double a = *(const volatile double *)&v[i]; /* v itself in flash */
            const double b = *(const volatile double *)&v[j];
            const bool ord = (rank[i] >= 0) && (rank[j] >= 0);
            const unsigned got = (unsigned)(a < b) | ((unsigned)(a <= b) << 1) | ((unsigned)(a >= b) << 2) |
                                 ((unsigned)(a > b) << 3) | ((unsigned)(a == b) << 4) | ((unsigned)(a != b) << 5);
            const unsigned want = !ord ? (1u << 5)
                                       : ((unsigned)(rank[i] < rank[j]) | ((unsigned)(rank[i] <= rank[j]) << 1) |
                                          ((unsigned)(rank[i] >= rank[j]) << 2) | ((unsigned)(rank[i] > rank[j]) << 3) |
                                          ((unsigned)(rank[i] == rank[j]) << 4) | ((unsigned)(rank[i] != rank[j]) << 5));
            bad += (got != want) ? 1u : 0u;
        }
    }
    gear_semihost_puts("DCMP");
    put_kv_u("pairs", n * n);
    put_kv_u("mismatches", bad);
    gear_semihost_puts("\n");
    if (bad != 0u) {
        failures++;
    }
}
#pragma GCC diagnostic pop

/* The SMC case on its boundary-layer grid (gear_selftest_cases.h) against the host build:
 * the saturation law inside the layer and beyond it (the image's own clamp: on the M4F the VCVT
 * pair, gear_step_inl.h), bit for bit in fixed point, within the tolerance in float. */
static void smc_layer_test(void)
{
    uint32_t bad = 0u;
    float max_err = 0.0f;
    int rc = init_case(GEAR_ST_SMC);
    for (unsigned i = 0u; (rc == 0) && (i < GEAR_VEC_SMC_LAYER); i++) {
        int32_t raw[GEAR_VEC_INPUTS];
        gear_selftest_smc_layer_input(i, raw);
        gear_ctrl_in_t in;
        gear_ctrl_out_t out;
        to_input(raw, &in);
        float err = 0.0f;
        if ((gear_ctrl_step(&ctrl, &in, &out) != 0) || !output_matches(&out, &gear_vec_smc_layer_expect[i], &err)) {
            bad++;
        }
        max_err = (err > max_err) ? err : max_err;
    }
    gear_semihost_puts("SMCLAYER");
    put_kv_u("points", (rc == 0) ? GEAR_VEC_SMC_LAYER : 0u);
    put_kv_u("mismatches", bad);
    put_kv_u("max_abs_err_e9", (uint32_t)(max_err * 1e9f));
    gear_semihost_puts("\n");
    if ((rc != 0) || (bad != 0u)) {
        failures++;
    }
}

/* About us microseconds of virtual time (1 ns per instruction): calls of the 1001-instruction
 * function plus a few instructions of loop each. */
static void busy_us(uint32_t us)
{
    for (uint32_t i = 0u; i < us; i++) {
        gear_st_nop1000();
    }
}

/* The 100 Hz tick and its deadline monitoring (gear_tick.c, the module of the STM32 images) on
 * the emulated SysTick: four periods with steps of about 2, 7, 23 and 2 ms against a 5 ms
 * deadline must give two deadline misses and one overrun (the 23 ms step spans two period
 * starts, so one period is never served). */
static void tick_test(void)
{
    const gear_tick_cfg_t cfg = {GEAR_BOARD_CORE_HZ, 10000u, 5000u};
    static const uint32_t work_us[] = {2000u, 7000u, 23000u, 2000u};
    if (gear_tick_start(&cfg) != 0) {
        gear_semihost_puts("ERROR gear_tick_start\n");
        failures++;
        return;
    }
    gear_irq_enable();
    for (uint32_t i = 0u; i < sizeof work_us / sizeof work_us[0]; i++) {
        (void)gear_tick_wait();
        gear_tick_begin();
        busy_us(work_us[i]);
        (void)gear_tick_end();
    }
    gear_irq_disable();
    SYST_CSR = 0u;
    gear_tick_stats_t st;
    gear_tick_stats(&st);
    gear_semihost_puts("TICK");
    put_kv_u("steps", st.steps);
    put_kv_u("deadline_misses", st.deadline_misses);
    put_kv_u("overruns", st.overruns);
    put_kv_u("max_us", st.max_us);
    put_kv_u("last_us", st.last_us);
    put_kv_u("periods", st.periods);
    gear_semihost_puts("\n");
    if ((st.steps != 4u) || (st.deadline_misses != 2u) || (st.overruns != 1u)) {
        failures++;
    }
}

/* The whole application period on the target: gear_app_on_frame (state frame; the command
 * frame every tenth period, as the host sends it at 10 Hz) + gear_app_tick (supervision, GPC,
 * torque and status frames), default configuration, GPC selected. Frames are packed outside the
 * timed windows. Each window is timed coarsely (+-1 count); the quantisation errors of the 400
 * windows are independent, so the mean is good to a few instructions. */
static gear_app_t app;

static void app_test(void)
{
    gear_app_cfg_t cfg;
    gear_app_default_cfg(&cfg);
    if (gear_app_init(&app, &cfg) != 0) {
        gear_semihost_puts("ERROR gear_app_init\n");
        failures++;
        return;
    }
    uint32_t empty = 0u;
    for (uint32_t r = 0u; r < REPEAT; r++) {
        uint32_t a = now_ticks();
        empty += ticks_between(a, now_ticks());
    }
    uint32_t total = 0u, worst = 0u, nonzero = 0u, rejected = 0u;
    uint64_t now_us = 0u;
    for (uint32_t i = 0u; i < GEAR_VEC_STEPS; i++) {
        const int32_t *raw = gear_vec_inputs[GEAR_ST_GPC_UNC][i];
        uint8_t state[GEAR_CAN_DLC], command[GEAR_CAN_DLC];
        const gear_can_plant_state_t sm = {.alive_counter = (uint8_t)(i % 16u),
                                           .x = raw[GEAR_VEC_X],
                                           .y = raw[GEAR_VEC_Y],
                                           .sample_counter = (uint16_t)(i % 4096u)};
        const gear_can_command_t cm = {.alive_counter = (uint8_t)((i / 10u) % 16u),
                                       .controller = GEAR_DBC_GEAR_COMMAND_CONTROLLER_GPC_CHOICE,
                                       .enable = 1u,
                                       .reference = raw[GEAR_VEC_W],
                                       .command_sequence = (uint16_t)((i / 10u) % 4096u)};
        if ((gear_can_pack_plant_state(&sm, state) != 0) || (gear_can_pack_command(&cm, command) != 0)) {
            failures++;
            return;
        }
        gear_app_out_t out;
        uint32_t a = now_ticks();
        int rc = 0;
        if ((i % 10u) == 0u) {
            rc |= gear_app_on_frame(&app, GEAR_CAN_ID_COMMAND, command, GEAR_CAN_DLC, now_us);
        }
        rc |= gear_app_on_frame(&app, GEAR_CAN_ID_PLANT_STATE, state, GEAR_CAN_DLC, now_us);
        int n = gear_app_tick(&app, now_us, &out);
        uint32_t d = ticks_between(a, now_ticks());
        total += d;
        worst = (d > worst) ? d : worst;
        now_us += 10000u;
        gear_can_torque_cmd_t t;
        if ((rc != 0) || (n < 1) || (gear_can_unpack_torque_cmd(&t, out.torque.data, out.torque.dlc) != 0)) {
            rejected++;
        } else if (t.torque != 0) {
            nonzero++;
        }
    }
    uint32_t mean_x100 = insn_x100(total, GEAR_VEC_STEPS) - insn_x100(empty, REPEAT);
    gear_semihost_puts("APP");
    put_kv_u("periods", GEAR_VEC_STEPS);
    put_kv_u("rejected", rejected);
    put_kv_u("torque_nonzero", nonzero);
    put_kv_u("insn_mean_x100", mean_x100);
    put_kv_u("insn_max_coarse", insn_x100(worst, 1u) / 100u);
    put_kv_u("sizeof_app", (uint32_t)sizeof(gear_app_t));
    gear_semihost_puts("\n");
    if ((rejected != 0u) || (nonzero == 0u)) {
        failures++;
    }
}

__attribute__((noreturn)) void gear_port_fault(uint32_t exception_number)
{
    gear_semihost_puts("FAULT exception=");
    gear_semihost_put_u32(exception_number);
    gear_semihost_puts("\n");
    gear_semihost_exit(3u);
}

int main(void)
{
    timer_start();
    gear_semihost_puts("GEAR-SELFTEST board=" GEAR_BOARD_NAME);
    gear_semihost_puts(GEAR_FIXED_POINT ? " numeric=fixed" : " numeric=float");
    put_kv_u("sizeof_ctrl", (uint32_t)sizeof(gear_ctrl_t));
    gear_semihost_puts("\n");
    calibrate();
    for (unsigned k = 0u; k < GEAR_ST_CASES; k++) {
        run_case(k);
    }
    run_cap();
    app_test();
    tick_test();
    dcmp_test();
    smc_layer_test();
    gear_semihost_puts("STACK");
    put_kv_u("used", gear_stack_used_bytes());
    put_kv_u("size", gear_stack_size_bytes());
    gear_semihost_puts("\n");
    gear_semihost_puts(failures == 0u ? "SELFTEST PASS\n" : "SELFTEST FAIL\n");
    gear_semihost_exit(failures == 0u ? 0u : 1u);
}
