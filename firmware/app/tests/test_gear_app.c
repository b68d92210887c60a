/* C unit tests of the application step: supervision of the state and command frames (timeout,
 * resume, counts by cause, counts only increase), the torque and status frames it builds. Runs for
 * the float and the fixed build of the core alike (the checks do not depend on the torque's value
 * except for 0 in the safe state). */
#include <string.h>

#include "gear_app.h"
#include "gear_check.h"

#define PERIOD_US 10000u

typedef struct {
    gear_app_t app;
    gear_app_out_t out;
    uint64_t now_us;
    uint8_t state_counter;
    uint8_t cmd_counter;
    uint16_t sample;
    uint16_t cmd_seq;
    gear_can_torque_cmd_t torque; /* decoded torque frame of the last tick */
} rig_t;

static gear_app_t g_app_scratch; /* large: keep it off the stack */
static rig_t g_rig;

static void state_frame(uint8_t counter, int32_t x, int32_t y, uint16_t sample, uint8_t out[8])
{
    gear_can_plant_state_t m = {.alive_counter = counter, .x = x, .y = y, .sample_counter = sample};
    CHECK_EQ_INT(gear_can_pack_plant_state(&m, out), 0);
}

static void cmd_frame_seq(uint8_t counter, uint16_t seq, uint8_t controller, uint8_t enable, int32_t w,
                          uint8_t out[8])
{
    gear_can_command_t m = {
        .alive_counter = counter, .controller = controller, .enable = enable, .reference = w, .command_sequence = seq};
    CHECK_EQ_INT(gear_can_pack_command(&m, out), 0);
}

/* A command frame with the sequence that follows the rig's (the rig keeps it in step with the counter). */
#define cmd_frame(counter, controller, enable, w, out)                                                               \
    cmd_frame_seq((counter), (uint16_t)((r->cmd_seq + (uint16_t)((counter) - r->cmd_counter)) & 0x0FFFu), (controller), \
                  (enable), (w), (out))

static int send_state(rig_t *r, int32_t x, int32_t y)
{
    uint8_t f[8];
    state_frame(r->state_counter, x, y, r->sample, f);
    r->state_counter = (uint8_t)((r->state_counter + 1u) & 0x0Fu);
    r->sample = (uint16_t)((r->sample + 1u) & 0x0FFFu);
    return gear_app_on_frame(&r->app, GEAR_CAN_ID_PLANT_STATE, f, 8u, r->now_us);
}

static int send_cmd(rig_t *r, uint8_t controller, uint8_t enable)
{
    uint8_t f[8];
    cmd_frame(r->cmd_counter, controller, enable, 0, f);
    r->cmd_counter = (uint8_t)((r->cmd_counter + 1u) & 0x0Fu);
    r->cmd_seq = (uint16_t)((r->cmd_seq + 1u) & 0x0FFFu);
    return gear_app_on_frame(&r->app, GEAR_CAN_ID_COMMAND, f, 8u, r->now_us);
}

static int tick(rig_t *r)
{
    r->now_us += PERIOD_US;
    const int n = gear_app_tick(&r->app, r->now_us, &r->out);
    CHECK(n == 1 || n == 2);
    CHECK_EQ_INT(r->out.torque.id, GEAR_CAN_ID_TORQUE_CMD);
    CHECK_EQ_INT(r->out.torque.dlc, 8);
    CHECK_EQ_INT(gear_can_unpack_torque_cmd(&r->torque, r->out.torque.data, r->out.torque.dlc), 0);
    return n;
}

static void rig_init(rig_t *r)
{
    gear_app_cfg_t cfg;
    memset(r, 0, sizeof *r);
    gear_app_default_cfg(&cfg);
    CHECK_EQ_INT(gear_app_init(&r->app, &cfg), 0);
    r->now_us = 1000000u;
}

/* Commands every tick at first so both channels come up quickly. */
static void bring_up(rig_t *r, uint8_t controller)
{
    for (int i = 0; i < 5; ++i) {
        CHECK_EQ_INT(send_cmd(r, controller, 1u), 0);
        CHECK_EQ_INT(send_state(r, 20000, -5000), 0);
        (void)tick(r);
    }
    CHECK_EQ_INT(r->app.state_sup.state, GEAR_SUP_OK);
    CHECK_EQ_INT(r->app.cmd_sup.state, GEAR_SUP_OK);
}

static void test_init_errors(void)
{
    gear_app_cfg_t cfg;
    gear_app_default_cfg(&cfg);
    memset(&g_app_scratch, 0x5A, sizeof g_app_scratch);
    cfg.state.timeout_ticks = 0u;
    CHECK_EQ_INT(gear_app_init(&g_app_scratch, &cfg), -GEAR_APP_EINVAL);
    gear_app_default_cfg(&cfg);
    cfg.command.resume_frames = (uint16_t)(GEAR_APP_SUP_COUNT_MAX + 1u);
    CHECK_EQ_INT(gear_app_init(&g_app_scratch, &cfg), -GEAR_APP_EINVAL);
    CHECK_EQ_INT(gear_app_init(NULL, &cfg), -GEAR_APP_EINVAL);
    CHECK_EQ_INT(gear_app_init(&g_app_scratch, NULL), -GEAR_APP_EINVAL);
    const uint8_t *p = (const uint8_t *)&g_app_scratch;
    int untouched = 1;
    for (size_t i = 0; i < sizeof g_app_scratch; ++i) {
        untouched &= (p[i] == 0x5Au);
    }
    CHECK(untouched);
    CHECK_EQ_INT(gear_app_tick(NULL, 0u, &g_rig.out), -GEAR_APP_EINVAL);
    CHECK_EQ_INT(gear_app_on_frame(NULL, 0x20u, NULL, 0u, 0u), -GEAR_APP_EINVAL);
}

static void test_startup_is_safe(void)
{
    rig_t *r = &g_rig;
    rig_init(r);
    CHECK_EQ_INT(tick(r), 2); /* the first tick also sends the status frame */
    CHECK_EQ_INT(r->torque.torque, 0);
    CHECK_EQ_INT(r->torque.active_controller, GEAR_MODE_OFF);
    CHECK_EQ_INT(r->torque.stale_input, 1);
    CHECK_EQ_INT(r->torque.command_stale, 1);
    CHECK_EQ_INT(r->out.status.id, GEAR_CAN_ID_STATUS);
    for (int i = 1; i < 10; ++i) {
        CHECK_EQ_INT(tick(r), 1);
    }
    CHECK_EQ_INT(tick(r), 2); /* every 10th tick */
    /* the torque frame's alive counter counts ticks mod 16 */
    CHECK_EQ_INT(r->torque.alive_counter, 10);
}

static void test_control_runs_and_stale_goes_safe(void)
{
    rig_t *r = &g_rig;
    rig_init(r);
    /* resume needs 5 state frames: the first four leave the torque at 0 */
    for (int i = 0; i < 4; ++i) {
        CHECK_EQ_INT(send_cmd(r, GEAR_MODE_SMC, 1u), 0);
        CHECK_EQ_INT(send_state(r, 20000, -5000), 0);
        (void)tick(r);
        CHECK_EQ_INT(r->app.state_sup.state, GEAR_SUP_RECOVERING);
        CHECK_EQ_INT(r->torque.torque, 0);
        CHECK_EQ_INT(r->torque.active_controller, GEAR_MODE_OFF);
    }
    CHECK_EQ_INT(send_state(r, 20000, -5000), 0);
    (void)tick(r);
    CHECK_EQ_INT(r->app.state_sup.state, GEAR_SUP_OK);
    CHECK_EQ_INT(r->torque.active_controller, GEAR_MODE_SMC);
    CHECK_EQ_INT(r->torque.stale_input, 0);
    CHECK_EQ_INT(r->torque.command_stale, 0);
    CHECK_EQ_INT(r->torque.answered_sample, (r->sample - 1u) & 0x0FFFu);
    CHECK(r->torque.torque != 0); /* x = 0.2 away from the target: the SMC pushes */
    const int32_t u_held = r->torque.torque;

    /* stale: no state frame for 1 and 2 ticks: the torque is held and flagged */
    (void)tick(r);
    CHECK_EQ_INT(r->torque.stale_input, 1);
    CHECK_EQ_INT(r->torque.torque, u_held);
    (void)tick(r);
    CHECK_EQ_INT(r->torque.torque, u_held);
    CHECK_EQ_INT(r->app.state_sup.count[GEAR_REJ_TIMEOUT], 0);
    /* the 3rd stale tick (timeout_ticks = 3): safe torque 0, LOST, counted as a timeout */
    (void)tick(r);
    CHECK_EQ_INT(r->torque.torque, 0);
    CHECK_EQ_INT(r->torque.active_controller, GEAR_MODE_OFF);
    CHECK_EQ_INT(r->torque.stale_input, 1);
    CHECK_EQ_INT(r->app.state_sup.state, GEAR_SUP_LOST);
    CHECK_EQ_INT(r->app.state_sup.count[GEAR_REJ_TIMEOUT], 1);
    CHECK_EQ_INT(r->app.state_sup.last_reject, GEAR_REJ_TIMEOUT);
    /* more stale ticks: one timeout only */
    (void)tick(r);
    CHECK_EQ_INT(r->app.state_sup.count[GEAR_REJ_TIMEOUT], 1);

    /* the status frame says why: page 1 has StateSupervision LOST and StateLastReject TIMEOUT */
    int seen_page1 = 0;
    int seen_page2 = 0;
    for (int i = 0; i < 60; ++i) {
        if ((i % 10) == 0) {
            CHECK_EQ_INT(send_cmd(r, GEAR_MODE_SMC, 1u), 0);
        }
        if (tick(r) == 2) {
            gear_can_status_t st;
            CHECK_EQ_INT(gear_can_unpack_status(&st, r->out.status.data, 8u), 0);
            if (st.page == 1u) {
                seen_page1 = 1;
                CHECK_EQ_INT(st.state_supervision, GEAR_SUP_LOST);
                CHECK_EQ_INT(st.state_last_reject, GEAR_REJ_TIMEOUT);
                CHECK_EQ_INT(st.command_supervision, GEAR_SUP_OK);
                CHECK(st.uptime > 0u);
            } else if (st.page == 2u) {
                seen_page2 = 1;
                CHECK_EQ_INT(st.state_timeouts, 1);
            }
        }
        CHECK_EQ_INT(r->torque.torque, 0);
    }
    CHECK(seen_page1);
    CHECK(seen_page2);

    /* resume after 5 good frames; a counter jump after a loss is a new reference, not a rejection */
    r->state_counter = (uint8_t)((r->state_counter + 7u) & 0x0Fu);
    for (int i = 0; i < 4; ++i) {
        CHECK_EQ_INT(send_state(r, 20000, -5000), 0);
        (void)tick(r);
        CHECK_EQ_INT(r->torque.torque, 0);
    }
    /* a frame of the stream refused restarts the count: a repeat of the last one (valid CRC) */
    uint8_t bad[8];
    state_frame((uint8_t)((r->state_counter + 15u) & 0x0Fu), 20000, -5000, (uint16_t)((r->sample + 4095u) & 0x0FFFu),
                bad);
    CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_PLANT_STATE, bad, 8u, r->now_us), -GEAR_REJ_REPEAT);
    CHECK_EQ_INT(r->app.state_sup.good_run, 0);
    /* a frame that fails the CRC or the length is not the sender's: it does not (a flood of garbage
     * at the ID cannot hold the channel LOST) */
    for (int i = 0; i < 3; ++i) {
        CHECK_EQ_INT(send_state(r, 20000, -5000), 0);
        state_frame(r->state_counter, 0, 0, r->sample, bad);
        bad[5] ^= 0x01u;
        CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_PLANT_STATE, bad, 8u, r->now_us), -GEAR_REJ_CRC);
        CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_PLANT_STATE, bad, 7u, r->now_us), -GEAR_REJ_LENGTH);
        (void)tick(r);
        CHECK_EQ_INT(r->torque.torque, 0);
        CHECK_EQ_INT(r->app.state_sup.good_run, i + 1);
    }
    for (int i = 3; i < 4; ++i) {
        CHECK_EQ_INT(send_state(r, 20000, -5000), 0);
        (void)tick(r);
        CHECK_EQ_INT(r->torque.torque, 0);
        CHECK_EQ_INT(r->app.state_sup.state, GEAR_SUP_RECOVERING);
    }
    CHECK_EQ_INT(send_state(r, 20000, -5000), 0);
    (void)tick(r);
    CHECK_EQ_INT(r->torque.active_controller, GEAR_MODE_SMC);
    CHECK(r->torque.torque != 0);
}

static void test_rejections_by_cause(void)
{
    rig_t *r = &g_rig;
    uint8_t f[8];
    rig_init(r);
    bring_up(r, GEAR_MODE_GPC);
    const gear_sup_t *s = &r->app.state_sup;
    const gear_sup_t *c = &r->app.cmd_sup;

    /* state: length */
    state_frame(r->state_counter, 0, 0, 0u, f);
    CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_PLANT_STATE, f, 7u, r->now_us), -GEAR_REJ_LENGTH);
    CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_PLANT_STATE, NULL, 0u, r->now_us), -GEAR_REJ_LENGTH);
    /* CRC */
    f[0] ^= 0xFFu;
    CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_PLANT_STATE, f, 8u, r->now_us), -GEAR_REJ_CRC);
    /* repeat: the last accepted counter again */
    state_frame((uint8_t)((r->state_counter - 1u) & 0x0Fu), 0, 0, 0u, f);
    CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_PLANT_STATE, f, 8u, r->now_us), -GEAR_REJ_REPEAT);
    /* range: x = 5.00001 (500001 counts), well-formed frame with a good CRC */
    gear_can_plant_state_t m = {.alive_counter = r->state_counter, .x = 0, .y = 0, .sample_counter = r->sample};
    CHECK_EQ_INT(gear_can_pack_plant_state(&m, f), 0);
    f[1] = (uint8_t)((f[1] & 0x0Fu) | ((500001u & 0x0Fu) << 4u));
    f[2] = (uint8_t)((500001u >> 4u) & 0xFFu);
    f[3] = (uint8_t)((500001u >> 12u) & 0xFFu);
    f[0] = gear_e2e_crc(GEAR_E2E_DATA_ID_PLANT_STATE, f);
    CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_PLANT_STATE, f, 8u, r->now_us), -GEAR_REJ_RANGE);
    /* the good frame after the range rejection (its counter and sequence were taken) */
    r->state_counter = (uint8_t)((r->state_counter + 1u) & 0x0Fu);
    r->sample = (uint16_t)((r->sample + 1u) & 0x0FFFu);
    CHECK_EQ_INT(send_state(r, 0, 0), 0);
    /* jump: skip two counters */
    r->state_counter = (uint8_t)((r->state_counter + 2u) & 0x0Fu);
    CHECK_EQ_INT(send_state(r, 0, 0), -GEAR_REJ_JUMP);
    CHECK_EQ_INT(send_state(r, 0, 0), 0); /* resynchronised on the jumped counter */
    CHECK_EQ_INT(s->count[GEAR_REJ_LENGTH], 2);
    CHECK_EQ_INT(s->count[GEAR_REJ_CRC], 1);
    CHECK_EQ_INT(s->count[GEAR_REJ_REPEAT], 1);
    CHECK_EQ_INT(s->count[GEAR_REJ_RANGE], 1);
    CHECK_EQ_INT(s->count[GEAR_REJ_JUMP], 1);
    CHECK_EQ_INT(s->count[GEAR_REJ_TIMEOUT], 0);
    CHECK_EQ_INT(s->state, GEAR_SUP_OK); /* isolated rejections within the timeout do not drop control */

    /* command: length, CRC, repeat, jump, range (Controller = 3) */
    cmd_frame(r->cmd_counter, 1u, 1u, 0, f);
    CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_COMMAND, f, 9u, r->now_us), -GEAR_REJ_LENGTH);
    f[4] ^= 0x80u;
    CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_COMMAND, f, 8u, r->now_us), -GEAR_REJ_CRC);
    cmd_frame((uint8_t)((r->cmd_counter - 1u) & 0x0Fu), 1u, 1u, 0, f);
    CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_COMMAND, f, 8u, r->now_us), -GEAR_REJ_REPEAT);
    cmd_frame(r->cmd_counter, 1u, 1u, 0, f);
    f[1] = (uint8_t)(f[1] | 0x30u);
    f[0] = gear_e2e_crc(GEAR_E2E_DATA_ID_COMMAND, f);
    CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_COMMAND, f, 8u, r->now_us), -GEAR_REJ_RANGE);
    r->cmd_counter = (uint8_t)((r->cmd_counter + 5u) & 0x0Fu);
    r->cmd_seq = (uint16_t)((r->cmd_seq + 5u) & 0x0FFFu);
    CHECK_EQ_INT(send_cmd(r, GEAR_MODE_GPC, 1u), -GEAR_REJ_JUMP);
    CHECK_EQ_INT(c->count[GEAR_REJ_LENGTH], 1);
    CHECK_EQ_INT(c->count[GEAR_REJ_CRC], 1);
    CHECK_EQ_INT(c->count[GEAR_REJ_REPEAT], 1);
    CHECK_EQ_INT(c->count[GEAR_REJ_RANGE], 1);
    CHECK_EQ_INT(c->count[GEAR_REJ_JUMP], 1);
    CHECK_EQ_INT(c->last_reject, GEAR_REJ_JUMP);
    /* the state counts did not move */
    CHECK_EQ_INT(s->count[GEAR_REJ_CRC], 1);

    /* unknown IDs are counted; the firmware's own IDs are ignored silently */
    CHECK_EQ_INT(gear_app_on_frame(&r->app, 0x123u, f, 8u, r->now_us), GEAR_APP_RX_IGNORED);
    CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_TORQUE_CMD, f, 8u, r->now_us), GEAR_APP_RX_IGNORED);
    CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_STATUS, f, 3u, r->now_us), GEAR_APP_RX_IGNORED);
    CHECK_EQ_INT(r->app.unknown_id_frames, 1);

    /* two accepted state frames before one tick: the newer is used, one overrun counted (the frames
     * sent above without a tick in between were one overrun already) */
    (void)tick(r);
    CHECK_EQ_INT(r->app.state_overruns, 1);
    CHECK_EQ_INT(send_state(r, 1000, 0), 0);
    CHECK_EQ_INT(send_state(r, 2000, 0), 0);
    (void)tick(r);
    CHECK_EQ_INT(r->app.state_overruns, 2);
    CHECK_EQ_INT(r->torque.answered_sample, (r->sample - 1u) & 0x0FFFu);

    /* the status pages carry the counts */
    int pages = 0;
    for (int i = 0; i < 10 * (int)GEAR_CAN_STATUS_PAGES; ++i) {
        CHECK_EQ_INT(send_state(r, 0, 0), 0);
        if ((i % 10) == 0) {
            CHECK_EQ_INT(send_cmd(r, GEAR_MODE_GPC, 1u), 0);
        }
        if (tick(r) == 2) {
            gear_can_status_t st;
            CHECK_EQ_INT(gear_can_unpack_status(&st, r->out.status.data, 8u), 0);
            if (st.page == 2u) {
                pages |= 1;
                CHECK_EQ_INT(st.state_rej_length, 2);
                CHECK_EQ_INT(st.state_rej_crc, 1);
                CHECK_EQ_INT(st.state_rej_repeat, 1);
                CHECK_EQ_INT(st.state_rej_jump, 1);
                CHECK_EQ_INT(st.state_rej_range, 1);
            } else if (st.page == 3u) {
                pages |= 2;
                CHECK_EQ_INT(st.command_rej_length, 1);
                CHECK_EQ_INT(st.command_rej_crc, 1);
                CHECK_EQ_INT(st.command_rej_repeat, 1);
                CHECK_EQ_INT(st.command_rej_jump, 1);
                CHECK_EQ_INT(st.command_rej_range, 1);
            } else if (st.page == 4u) {
                pages |= 4;
                CHECK_EQ_INT(st.unknown_id_frames, 1);
                CHECK_EQ_INT(st.state_overruns, 2);
            }
        }
    }
    CHECK_EQ_INT(pages, 7);
}

static void test_command_loss_and_disable(void)
{
    rig_t *r = &g_rig;
    rig_init(r);
    bring_up(r, GEAR_MODE_SMC);
    CHECK_EQ_INT(send_state(r, 20000, 0), 0);
    (void)tick(r);
    CHECK_EQ_INT(r->torque.active_controller, GEAR_MODE_SMC);
    /* Enable = 0: torque 0, OFF, while both inputs stay OK */
    CHECK_EQ_INT(send_cmd(r, GEAR_MODE_SMC, 0u), 0);
    CHECK_EQ_INT(send_state(r, 20000, 0), 0);
    (void)tick(r);
    CHECK_EQ_INT(r->torque.torque, 0);
    CHECK_EQ_INT(r->torque.active_controller, GEAR_MODE_OFF);
    CHECK_EQ_INT(r->torque.command_stale, 0);
    CHECK_EQ_INT(r->torque.answered_sample, (r->sample - 1u) & 0x0FFFu); /* answered while OFF too */
    /* switch to GPC */
    CHECK_EQ_INT(send_cmd(r, GEAR_MODE_GPC, 1u), 0);
    CHECK_EQ_INT(send_state(r, 20000, 0), 0);
    (void)tick(r);
    CHECK_EQ_INT(r->torque.active_controller, GEAR_MODE_GPC);
    /* no command for 50 ticks (timeout_ticks = 50): torque 0, CommandStale, one timeout */
    for (int i = 1; i <= 50; ++i) {
        CHECK_EQ_INT(send_state(r, 20000, 0), 0);
        (void)tick(r);
        if (i < 50) {
            CHECK_EQ_INT(r->torque.active_controller, GEAR_MODE_GPC);
        }
    }
    CHECK_EQ_INT(r->app.cmd_sup.state, GEAR_SUP_LOST);
    CHECK_EQ_INT(r->app.cmd_sup.count[GEAR_REJ_TIMEOUT], 1);
    CHECK_EQ_INT(r->torque.torque, 0);
    CHECK_EQ_INT(r->torque.active_controller, GEAR_MODE_OFF);
    CHECK_EQ_INT(r->torque.command_stale, 1);
    CHECK_EQ_INT(r->torque.stale_input, 0);
    /* resume after 2 command frames */
    CHECK_EQ_INT(send_cmd(r, GEAR_MODE_GPC, 1u), 0);
    CHECK_EQ_INT(send_state(r, 20000, 0), 0);
    (void)tick(r);
    CHECK_EQ_INT(r->torque.command_stale, 1);
    CHECK_EQ_INT(send_cmd(r, GEAR_MODE_GPC, 1u), 0);
    CHECK_EQ_INT(send_state(r, 20000, 0), 0);
    (void)tick(r);
    CHECK_EQ_INT(r->torque.command_stale, 0);
    CHECK_EQ_INT(r->torque.active_controller, GEAR_MODE_GPC);
}

static void test_timing_in_status(void)
{
    rig_t *r = &g_rig;
    rig_init(r);
    gear_app_note_timing(&r->app, 1500u, false);
    gear_app_note_timing(&r->app, 900u, true);
    gear_app_note_timing(&r->app, 70000u, true); /* saturates in the 16-bit field */
    gear_app_note_timing(NULL, 1u, true);
    (void)tick(r);
    for (int i = 0; i < 9; ++i) {
        (void)tick(r);
    }
    CHECK_EQ_INT(tick(r), 2);
    gear_can_status_t st;
    /* the 2nd status frame is page 1; run to the (pages + 1)-th (page 0 again) */
    for (int k = 0; k < 10 * ((int)GEAR_CAN_STATUS_PAGES - 1) - 1; ++k) {
        (void)tick(r);
    }
    CHECK_EQ_INT(tick(r), 2);
    CHECK_EQ_INT(gear_can_unpack_status(&st, r->out.status.data, 8u), 0);
    CHECK_EQ_INT(st.page, 0);
    CHECK_EQ_INT(st.cycle_time, PERIOD_US);
    CHECK_EQ_INT(st.worst_step_time, 65535);
    CHECK_EQ_INT(st.deadline_misses, 2);
    CHECK_EQ_INT(r->app.worst_step_time_us, 70000);
}

/* The port's CAN controller counts and clock reach page 5; counts never go down; bad input is
 * refused with nothing changed. */
static void test_port_status_in_status(void)
{
    rig_t *r = &g_rig;
    rig_init(r);
    gear_app_port_status_t p = {.error_warning = 3u, .error_passive = 2u, .bus_off = 1u, .lec_events = 300u,
                                .rx_dropped = 7u, .last_error_code = 3u, .clock = GEAR_CLOCK_SRC_HSI,
                                .clock_fallback = true};
    CHECK_EQ_INT(r->app.port.clock, GEAR_CLOCK_SRC_HOST); /* the default until a port says */
    CHECK_EQ_INT(gear_app_note_port(&r->app, &p), 0);
    gear_app_port_status_t lower = p;
    lower.error_warning = 1u; /* a lower count: ignored */
    lower.last_error_code = 5u;
    CHECK_EQ_INT(gear_app_note_port(&r->app, &lower), 0);
    gear_app_port_status_t bad = p;
    bad.last_error_code = 8u;
    CHECK_EQ_INT(gear_app_note_port(&r->app, &bad), -GEAR_APP_EINVAL);
    bad = p;
    bad.clock = (gear_clock_src_t)4;
    CHECK_EQ_INT(gear_app_note_port(&r->app, &bad), -GEAR_APP_EINVAL);
    CHECK_EQ_INT(gear_app_note_port(NULL, &p), -GEAR_APP_EINVAL);
    CHECK_EQ_INT(gear_app_note_port(&r->app, NULL), -GEAR_APP_EINVAL);
    int seen = 0;
    for (int k = 0; k < 10 * (int)GEAR_CAN_STATUS_PAGES; ++k) {
        if (tick(r) == 2) {
            gear_can_status_t st;
            CHECK_EQ_INT(gear_can_unpack_status(&st, r->out.status.data, 8u), 0);
            if (st.page == 5u) {
                seen++;
                CHECK_EQ_INT(st.can_error_warning, 3);
                CHECK_EQ_INT(st.can_error_passive, 2);
                CHECK_EQ_INT(st.can_bus_off, 1);
                CHECK_EQ_INT(st.can_last_error_events, 255); /* 300 saturates in the 8-bit field */
                CHECK_EQ_INT(st.rx_dropped, 7);
                CHECK_EQ_INT(st.can_last_error_code, 5); /* the last code, not a count */
                CHECK_EQ_INT(st.clock_source, GEAR_CLOCK_SRC_HSI);
                CHECK_EQ_INT(st.clock_fallback, 1);
            }
        }
    }
    CHECK_EQ_INT(seen, 1);
}

/* A pseudo-random mix of good, corrupted, repeated, skipped, short and foreign frames and ticks:
 * no count ever decreases, and the torque is 0 whenever the state channel is not OK. */
static void test_counts_only_increase(void)
{
    rig_t *r = &g_rig;
    uint32_t lcg = 12345u;
    uint32_t prev_s[GEAR_REJ_COUNT] = {0};
    uint32_t prev_c[GEAR_REJ_COUNT] = {0};
    uint32_t prev_unknown = 0u;
    rig_init(r);
    for (int i = 0; i < 20000; ++i) {
        lcg = lcg * 1103515245u + 12345u;
        const uint32_t k = (lcg >> 16u) % 16u;
        uint8_t f[8];
        if (k < 7u) {
            (void)send_state(r, (int32_t)((lcg >> 8u) % 20001u) - 10000, 0);
        } else if (k == 7u) {
            state_frame(r->state_counter, 0, 0, 0u, f);
            f[(lcg >> 4u) % 8u] ^= (uint8_t)(1u << ((lcg >> 12u) % 8u));
            (void)gear_app_on_frame(&r->app, GEAR_CAN_ID_PLANT_STATE, f, 8u, r->now_us);
        } else if (k == 8u) {
            r->state_counter = (uint8_t)((r->state_counter + (lcg >> 20u) % 16u) & 0x0Fu);
        } else if (k == 9u) {
            if (((lcg >> 24u) % 8u) == 0u) { /* rare enough (~40 ticks apart) for command timeouts */
                (void)send_cmd(r, (uint8_t)((lcg >> 10u) % 3u), (uint8_t)((lcg >> 14u) & 1u));
            }
        } else if (k == 10u) {
            state_frame(r->state_counter, 0, 0, 0u, f);
            (void)gear_app_on_frame(&r->app, (lcg >> 5u) % 2048u, f, (lcg >> 9u) % 9u, r->now_us);
        } else {
            (void)tick(r);
            if (r->app.state_sup.state != GEAR_SUP_OK) {
                CHECK_EQ_INT(r->torque.torque, 0);
            }
        }
        for (unsigned c = 0u; c < GEAR_REJ_COUNT; ++c) {
            CHECK(r->app.state_sup.count[c] >= prev_s[c]);
            CHECK(r->app.cmd_sup.count[c] >= prev_c[c]);
            prev_s[c] = r->app.state_sup.count[c];
            prev_c[c] = r->app.cmd_sup.count[c];
        }
        CHECK(r->app.unknown_id_frames >= prev_unknown);
        prev_unknown = r->app.unknown_id_frames;
    }
    /* the mix exercised every cause but LENGTH on the state frame (random DLCs went to random IDs) */
    CHECK(r->app.state_sup.count[GEAR_REJ_CRC] > 0u);
    CHECK(r->app.state_sup.count[GEAR_REJ_JUMP] > 0u);
    CHECK(r->app.state_sup.count[GEAR_REJ_TIMEOUT] > 0u);
    CHECK(r->app.cmd_sup.count[GEAR_REJ_TIMEOUT] > 0u);
    CHECK(r->app.unknown_id_frames > 0u);
}

/* The sequence signals (DBC rule): a frame whose alive counter fits but whose SampleCounter or
 * CommandSequence is not the last accepted + 1 is a JUMP (a forgery with a good CRC and counter);
 * both references move to it, so the next in-order frame passes; a LOST channel accepts any. */
static void test_sequence_checks(void)
{
    rig_t *r = &g_rig;
    rig_init(r);
    bring_up(r, GEAR_MODE_SMC);
    uint8_t f[8];
    const gear_sup_t *s = &r->app.state_sup;
    const uint32_t jumps = s->count[GEAR_REJ_JUMP];
    state_frame(r->state_counter, 0, 0, (uint16_t)((r->sample + 7u) & 0x0FFFu), f); /* counter ok, sample off */
    CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_PLANT_STATE, f, 8u, r->now_us), -GEAR_REJ_JUMP);
    CHECK_EQ_INT(s->count[GEAR_REJ_JUMP], jumps + 1u);
    r->state_counter = (uint8_t)((r->state_counter + 1u) & 0x0Fu);
    r->sample = (uint16_t)((r->sample + 8u) & 0x0FFFu); /* in order after the one that moved the reference */
    CHECK_EQ_INT(send_state(r, 0, 0), 0);
    const gear_sup_t *c = &r->app.cmd_sup;
    const uint32_t cjumps = c->count[GEAR_REJ_JUMP];
    cmd_frame_seq(r->cmd_counter, (uint16_t)((r->cmd_seq + 100u) & 0x0FFFu), 1u, 1u, 0, f);
    CHECK_EQ_INT(gear_app_on_frame(&r->app, GEAR_CAN_ID_COMMAND, f, 8u, r->now_us), -GEAR_REJ_JUMP);
    CHECK_EQ_INT(c->count[GEAR_REJ_JUMP], cjumps + 1u);
    CHECK_EQ_INT(r->app.command.controller, GEAR_MODE_SMC); /* the forged command did not take effect */
}

int main(void)
{
    test_sequence_checks();
    test_init_errors();
    test_startup_is_safe();
    test_control_runs_and_stale_goes_safe();
    test_rejections_by_cause();
    test_command_loss_and_disable();
    test_timing_in_status();
    test_port_status_in_status();
    test_counts_only_increase();
    return gear_check_report("test_gear_app");
}
