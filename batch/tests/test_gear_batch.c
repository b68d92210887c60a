/* C unit tests of the batch kernel: its mirror of gear_app (supervision of the state channel, the
 * command channel, the mode changes, the controller call and the torque clamp) against gear_app
 * itself, frame for frame, under random and bursty loss of state frames; the configuration check;
 * the generator and hypot helpers. The comparison with the Python rig is tests/test_batch_kernel.py. */
#include <math.h>
#include <string.h>

#include "gear_app.h"
#include "gear_batch.h"
#include "gear_check.h"

#define TICKS 6000u
#define ENGAGE_K 200u

static gear_app_t g_app;
static gear_ctrl_t g_ctrl;
static gear_batch_fw_t g_fw;
static double g_work[(1u << 17) / sizeof(double)];

static uint32_t g_lcg = 12345u;
static uint32_t lcg(void)
{
    g_lcg = g_lcg * 1664525u + 1013904223u;
    return g_lcg >> 8u;
}

/* gear_app and the mirror see the same frames: a command frame every 10 ticks (GPC or SMC, Enable
 * from ENGAGE_K on), the state frame of each tick unless it is lost. */
static void mirror_against_gear_app(uint8_t controller, unsigned loss_per_mille)
{
    gear_app_cfg_t cfg;
    gear_app_default_cfg(&cfg);
    CHECK_EQ_INT(gear_app_init(&g_app, &cfg), 0);
    gear_ctrl_cfg_t cc;
    gear_ctrl_default_cfg(&cc);
    CHECK_EQ_INT(gear_ctrl_init(&g_ctrl, &cc), 0); /* as the kernel: no set_mode(OFF) first */
    gear_batch_fw_init(&g_fw, cfg.state.timeout_ticks, cfg.state.resume_frames);

    const int32_t w_raw = 100;
    uint8_t cmd_counter = 0u;
    unsigned mismatches = 0u;
    unsigned nonzero = 0u;
    unsigned lost = 0u;
    for (uint32_t k = 0u; k < TICKS; k++) {
        const uint64_t now_us = (uint64_t)k * 10000u;
        if ((k % 10u) == 0u) {
            gear_can_command_t m = {
                .alive_counter = cmd_counter,
                .controller = controller,
                .enable = (k >= ENGAGE_K) ? 1u : 0u,
                .reference = w_raw,
                .command_sequence = (uint16_t)((k / 10u) % 4096u)};
            uint8_t f[8];
            CHECK_EQ_INT(gear_can_pack_command(&m, f), 0);
            CHECK_EQ_INT(gear_app_on_frame(&g_app, GEAR_CAN_ID_COMMAND, f, 8u, now_us), 0);
            cmd_counter = (uint8_t)((cmd_counter + 1u) % 16u);
        }
        /* Random single losses, and a burst of 3..6 every 500 ticks (a timeout); every 2000 ticks one
         * of 17 (the alive counter wraps and fits again: the SampleCounter sequence must catch it). */
        const bool burst = ((k % 500u) >= 250u) && ((k % 500u) < 250u + 3u + (k / 500u) % 4u);
        const bool long_burst = ((k % 2000u) >= 1100u) && ((k % 2000u) < 1117u);
        const bool drop = burst || long_burst || ((lcg() % 1000u) < loss_per_mille);
        const double t = (double)k * 0.01;
        const int32_t x_raw = (int32_t)(30000.0 * sin(0.7 * t)) + (int32_t)(lcg() % 200u) - 100;
        const int32_t y_raw = (int32_t)(21000.0 * cos(0.7 * t)) + (int32_t)(lcg() % 200u) - 100;
        if (!drop) {
            gear_can_plant_state_t m = {
                .alive_counter = (uint8_t)(k & 0x0Fu), .x = x_raw, .y = y_raw, .sample_counter = (uint16_t)(k % 4096u)};
            uint8_t f[8];
            CHECK_EQ_INT(gear_can_pack_plant_state(&m, f), 0);
            (void)gear_app_on_frame(&g_app, GEAR_CAN_ID_PLANT_STATE, f, 8u, now_us);
            gear_batch_fw_state_frame(&g_fw, (uint8_t)(k & 0x0Fu), (uint16_t)(k % 4096u), x_raw, y_raw);
        } else {
            lost++;
        }
        gear_app_out_t out;
        CHECK(gear_app_tick(&g_app, now_us, &out) >= 1);
        gear_can_torque_cmd_t tq;
        CHECK_EQ_INT(gear_can_unpack_torque_cmd(&tq, out.torque.data, out.torque.dlc), 0);
        const int32_t u = gear_batch_fw_tick(&g_fw, &g_ctrl, k, controller, ENGAGE_K, w_raw);
        if ((u != tq.torque) || (g_fw.mode != tq.active_controller) ||
            (((g_fw.flags & GEAR_FLAG_SATURATED) != 0u) != (tq.saturated != 0u))) {
            mismatches++;
        }
        nonzero += (u != 0) ? 1u : 0u;
    }
    CHECK_EQ_INT(mismatches, 0);
    CHECK(nonzero > TICKS / 2u); /* the controller ran most of the time */
    CHECK(lost > TICKS * loss_per_mille / 2000u);
    const gear_sup_t *s = &g_app.state_sup;
    CHECK_EQ_INT(g_fw.timeouts, s->count[GEAR_REJ_TIMEOUT]);
    CHECK_EQ_INT(g_fw.rejected, s->count[GEAR_REJ_REPEAT] + s->count[GEAR_REJ_JUMP]);
    CHECK(g_fw.timeouts >= TICKS / 500u - 1u); /* every burst timed out */
    CHECK_EQ_INT(g_fw.sup, (uint32_t)s->state);
}

static void run_and_bad_fields(void)
{
    gear_batch_cfg_t cfg;
    gear_batch_default_cfg(&cfg);
    cfg.duration_tau = 40.0;
    cfg.engage_tau = 10.0;
    cfg.window_tau = 20.0;
    CHECK((size_t)gear_batch_work_size() <= sizeof g_work);
    gear_batch_result_t res;
    CHECK_EQ_INT(gear_batch_run(&cfg, (gear_batch_work_t *)g_work, NULL, &res), 0);
    CHECK_EQ_INT(res.samples, 4000);
    CHECK_EQ_INT(res.window_samples, 2000);
    CHECK(res.lyapunov < -0.15); /* the GPC loop's contraction (about -0.2 per tau) */
    CHECK_NEAR(res.lyap_tau, 20.0, 1e-9);
    CHECK(res.x_half_pp < 0.1); /* from the chaotic attractor (about 1.4) down, 10 tau after engagement */
    CHECK(res.u_cmd_peak > 0.0);

    gear_batch_cfg_t bad = cfg;
    bad.act.damping = 0.0;
    CHECK_EQ_INT(gear_batch_run(&bad, (gear_batch_work_t *)g_work, NULL, &res), -GEAR_BATCH_EINVAL);
    CHECK(strcmp(gear_batch_field_name(res.bad_field), "damping") == 0);
    bad = cfg;
    bad.timing.jitter = (uint32_t)GEAR_BATCH_JITTER_TRACE; /* without a trace */
    CHECK_EQ_INT(gear_batch_run(&bad, (gear_batch_work_t *)g_work, NULL, &res), -GEAR_BATCH_EINVAL);
    CHECK(strcmp(gear_batch_field_name(res.bad_field), "latency_tau") == 0);
    bad = cfg;
    bad.act.bandwidth_hz = 50.0;
    bad.act.dynamics = (uint32_t)GEAR_BATCH_SECOND_ORDER;
    CHECK_EQ_INT(gear_batch_run(&bad, (gear_batch_work_t *)g_work, NULL, &res), -GEAR_BATCH_EINVAL);
    CHECK(strcmp(gear_batch_field_name(res.bad_field), "bandwidth_hz") == 0);
    bad = cfg;
    bad.gpc_lambda = 0.0; /* gear_gpc_init refuses a zero control weight */
    CHECK_EQ_INT(gear_batch_run(&bad, (gear_batch_work_t *)g_work, NULL, &res), -GEAR_BATCH_ECTRL);
}

static void helpers(void)
{
    double lo = 1.0;
    double hi = 0.0;
    for (uint32_t k = 0u; k < 10000u; k++) {
        const double u = gear_batch_uniform(42u, 0u, k);
        lo = (u < lo) ? u : lo;
        hi = (u > hi) ? u : hi;
    }
    CHECK((lo >= 0.0) && (lo < 0.001) && (hi < 1.0) && (hi > 0.999));
    CHECK(gear_batch_uniform(1u, 0u, 5u) > gear_batch_uniform(1u, 1u, 5u) ||
          gear_batch_uniform(1u, 0u, 5u) < gear_batch_uniform(1u, 1u, 5u)); /* streams differ */
    CHECK_NEAR(gear_batch_hypot(3.0, -4.0), 5.0, 0.0);
    CHECK_NEAR(gear_batch_hypot(1e-300, 1e-300), 1.4142135623730951e-300, 1e-315);
    CHECK_NEAR(gear_batch_hypot(1e300, 1e300), 1.4142135623730951e300, 1e285);
    CHECK(isinf(gear_batch_hypot(INFINITY, NAN)));
}

int main(void)
{
    mirror_against_gear_app(1u, 0u);   /* GPC, no random loss: the bursts only */
    mirror_against_gear_app(1u, 200u); /* GPC, 20 % lost */
    mirror_against_gear_app(2u, 50u);  /* SMC, 5 % lost */
    run_and_bad_fields();
    helpers();
    return gear_check_report("gear_batch");
}
