#include "gear_app.h"

#include <string.h>

/* The controller output is clamped to the torque field's declared range (and flagged Saturated) so
 * the codec never has to refuse a torque frame. */
#define TORQUE_RAW_MAX GEAR_CAN_TORQUE_RAW_MAX

static uint32_t inc_sat32(uint32_t v) { return (v == UINT32_MAX) ? v : v + 1u; }
static uint16_t inc_sat16(uint16_t v) { return (v == UINT16_MAX) ? v : (uint16_t)(v + 1u); }
static uint8_t sat8(uint32_t v) { return (v > UINT8_MAX) ? (uint8_t)UINT8_MAX : (uint8_t)v; }
static uint16_t sat16(uint32_t v) { return (v > UINT16_MAX) ? (uint16_t)UINT16_MAX : (uint16_t)v; }
static uint8_t bit(bool b) { return b ? (uint8_t)1u : (uint8_t)0u; }
static uint32_t sat32_u64(uint64_t v) { return (v > UINT32_MAX) ? UINT32_MAX : (uint32_t)v; }

static bool sup_cfg_ok(const gear_sup_cfg_t *c)
{
    return (c->timeout_ticks >= 1u) && (c->timeout_ticks <= GEAR_APP_SUP_COUNT_MAX) &&
           (c->resume_frames >= 1u) && (c->resume_frames <= GEAR_APP_SUP_COUNT_MAX);
}

static void sup_init(gear_sup_t *s, const gear_sup_cfg_t *cfg)
{
    memset(s, 0, sizeof *s);
    s->cfg = *cfg;
    s->state = GEAR_SUP_LOST;
    s->last_reject = GEAR_REJ_NONE;
    gear_e2e_rx_reset(&s->rx);
}

/* A frame that fails LENGTH or CRC is not attributable to the channel's sender (noise, or another
 * node): counted only. */
static int sup_count(gear_sup_t *s, gear_rej_cause_t cause)
{
    s->count[cause] = inc_sat32(s->count[cause]);
    s->last_reject = cause;
    return -(int)cause;
}

/* A frame of the stream refused (REPEAT, JUMP, RANGE) or a timeout: counted, and the resume count
 * starts again. */
static int sup_reject(gear_sup_t *s, gear_rej_cause_t cause)
{
    s->good_run = 0u;
    return sup_count(s, cause);
}

/* The codec's result, then the alive counter (its nibble is valid once length and CRC passed):
 * 0 or -cause, in the order LENGTH, CRC, REPEAT/JUMP, RANGE, so a frame out of range still moves
 * the counter reference (its sender did send that counter). */
static int sup_frame(gear_sup_t *s, int codec_rc, const uint8_t *data, int32_t seq)
{
    if (codec_rc == -GEAR_CAN_ELENGTH) {
        return sup_count(s, GEAR_REJ_LENGTH);
    }
    if (codec_rc == -GEAR_CAN_ECRC) {
        return sup_count(s, GEAR_REJ_CRC);
    }
    const uint8_t counter = gear_e2e_counter(data);
    switch ((seq >= 0) ? gear_e2e_rx_check_seq(&s->rx, counter, (uint16_t)seq) : gear_e2e_rx_check(&s->rx, counter)) {
    case GEAR_E2E_CNT_REPEAT:
        return sup_reject(s, GEAR_REJ_REPEAT);
    case GEAR_E2E_CNT_JUMP:
        return sup_reject(s, GEAR_REJ_JUMP);
    case GEAR_E2E_CNT_OK:
    case GEAR_E2E_CNT_SYNC:
    default:
        break;
    }
    if (codec_rc != 0) { /* -GEAR_CAN_ERANGE (-GEAR_CAN_EINVAL cannot happen: arguments checked) */
        return sup_reject(s, GEAR_REJ_RANGE);
    }
    s->accepted = inc_sat32(s->accepted);
    s->fresh = true;
    if (s->state != GEAR_SUP_OK) {
        s->good_run = inc_sat16(s->good_run);
        s->state = (s->good_run >= s->cfg.resume_frames) ? GEAR_SUP_OK : GEAR_SUP_RECOVERING;
    }
    return 0;
}

/* Once per tick: consumes the fresh mark and applies the timeout. Returns whether a frame was
 * accepted since the last tick. */
static bool sup_tick(gear_sup_t *s)
{
    const bool fresh = s->fresh;
    s->fresh = false;
    if (fresh) {
        s->stale_ticks = 0u;
        return true;
    }
    s->stale_ticks = inc_sat16(s->stale_ticks);
    if ((s->stale_ticks >= s->cfg.timeout_ticks) && (s->state != GEAR_SUP_LOST)) {
        (void)sup_reject(s, GEAR_REJ_TIMEOUT);
        s->state = GEAR_SUP_LOST;
        gear_e2e_rx_reset(&s->rx); /* after a loss any counter is the new reference */
    }
    return false;
}

void gear_app_default_cfg(gear_app_cfg_t *cfg)
{
    memset(cfg, 0, sizeof *cfg);
    gear_ctrl_default_cfg(&cfg->ctrl);
    cfg->state.timeout_ticks = GEAR_APP_STATE_TIMEOUT_TICKS;
    cfg->state.resume_frames = GEAR_APP_STATE_RESUME_FRAMES;
    cfg->command.timeout_ticks = GEAR_APP_COMMAND_TIMEOUT_TICKS;
    cfg->command.resume_frames = GEAR_APP_COMMAND_RESUME_FRAMES;
}

int gear_app_init(gear_app_t *app, const gear_app_cfg_t *cfg)
{
    if ((app == NULL) || (cfg == NULL) || !sup_cfg_ok(&cfg->state) || !sup_cfg_ok(&cfg->command)) {
        return -GEAR_APP_EINVAL;
    }
    /* gear_ctrl_init leaves app->ctrl untouched on error, and nothing else is written before it. */
    const int rc = gear_ctrl_init(&app->ctrl, &cfg->ctrl);
    if (rc != 0) {
        return rc;
    }
    (void)gear_ctrl_set_mode(&app->ctrl, GEAR_MODE_OFF);
    sup_init(&app->state_sup, &cfg->state);
    sup_init(&app->cmd_sup, &cfg->command);
    memset(&app->state, 0, sizeof app->state);
    memset(&app->command, 0, sizeof app->command);
    app->mode = GEAR_MODE_OFF;
    app->u_raw = 0;
    app->answered_sample = 0u;
    app->tx_counter_torque = 0u;
    app->tx_counter_status = 0u;
    app->ticks = 0u;
    app->started = false;
    app->first_tick_us = 0u;
    app->last_tick_us = 0u;
    app->cycle_time_us = 0u;
    app->worst_step_time_us = 0u;
    app->deadline_misses = 0u;
    app->unknown_id_frames = 0u;
    app->state_overruns = 0u;
    app->controller_faults = 0u;
    memset(&app->port, 0, sizeof app->port);
    app->port.clock = GEAR_CLOCK_SRC_HOST;
    return 0;
}

int gear_app_on_frame(gear_app_t *app, uint32_t id, const uint8_t *data, size_t dlc, uint64_t now_us)
{
    (void)now_us; /* reserved: the supervision counts ticks, not microseconds */
    if ((app == NULL) || ((data == NULL) && (dlc > 0u))) {
        return -GEAR_APP_EINVAL;
    }
    if (data == NULL) { /* a zero-length frame of a consumed ID is a LENGTH rejection below */
        static const uint8_t none[1] = {0u};
        data = none;
    }
    switch (id) {
    case GEAR_CAN_ID_PLANT_STATE: {
        gear_can_plant_state_t m = {0};
        const bool pending = app->state_sup.fresh;
        /* the sequence signal as sent (no range check: a frame out of range still moves it) */
        struct gear_dbc_gear_plant_state_t raw = {0};
        (void)gear_dbc_gear_plant_state_unpack(&raw, data, dlc);
        const int rc = sup_frame(&app->state_sup, gear_can_unpack_plant_state(&m, data, dlc), data,
                                 (int32_t)raw.sample_counter);
        if (rc == 0) {
            if (pending) {
                app->state_overruns = inc_sat32(app->state_overruns);
            }
            app->state = m;
        }
        return rc;
    }
    case GEAR_CAN_ID_COMMAND: {
        gear_can_command_t m = {0};
        struct gear_dbc_gear_command_t raw = {0};
        (void)gear_dbc_gear_command_unpack(&raw, data, dlc);
        const int rc = sup_frame(&app->cmd_sup, gear_can_unpack_command(&m, data, dlc), data,
                                 (int32_t)raw.command_sequence);
        if (rc == 0) {
            app->command = m;
        }
        return rc;
    }
    case GEAR_CAN_ID_TORQUE_CMD:
    case GEAR_CAN_ID_STATUS:
    case GEAR_CAN_ID_SIL_TICK: /* the lock-step port steps on it; nothing for the application */
        return GEAR_APP_RX_IGNORED; /* our own transmit IDs (e.g. a loopback): not an error */
    default:
        app->unknown_id_frames = inc_sat32(app->unknown_id_frames);
        return GEAR_APP_RX_IGNORED;
    }
}

/* The controller the inputs allow this tick. */
static gear_mode_t wanted_mode(const gear_app_t *app)
{
    if ((app->state_sup.state != GEAR_SUP_OK) || (app->cmd_sup.state != GEAR_SUP_OK) ||
        (app->command.enable == 0u)) {
        return GEAR_MODE_OFF;
    }
    switch (app->command.controller) {
    case GEAR_DBC_GEAR_COMMAND_CONTROLLER_GPC_CHOICE:
        return GEAR_MODE_GPC;
    case GEAR_DBC_GEAR_COMMAND_CONTROLLER_SMC_CHOICE:
        return GEAR_MODE_SMC;
    default:
        return GEAR_MODE_OFF;
    }
}

/* Runs the controller on the last accepted state; returns the torque in counts, clamped to the
 * frame's range, and its GEAR_FLAG_* flags. */
static int32_t control_step(gear_app_t *app, uint16_t *flags)
{
    gear_ctrl_in_t in;
    gear_ctrl_out_t out = {0};
    in.x = gear_num_from_raw(app->state.x);
    in.y = gear_num_from_raw(app->state.y);
    in.w = gear_num_from_raw(app->command.reference);
    in.u_applied = gear_num_from_raw(app->u_raw);
    const int rc = gear_ctrl_step(&app->ctrl, &in, &out);
    if ((rc != 0) && (rc != -GEAR_ENONFINITE)) {
        *flags = GEAR_FLAG_FAULT; /* cannot happen with valid arguments; safe value anyway */
        return 0;
    }
    *flags = out.flags;
    int32_t u = gear_num_to_raw(out.u);
    if (u > TORQUE_RAW_MAX) {
        u = TORQUE_RAW_MAX;
        *flags = (uint16_t)(*flags | GEAR_FLAG_SATURATED);
    } else if (u < -TORQUE_RAW_MAX) {
        u = -TORQUE_RAW_MAX;
        *flags = (uint16_t)(*flags | GEAR_FLAG_SATURATED);
    }
    return u;
}

static void build_status(const gear_app_t *app, uint64_t now_us, gear_app_frame_t *f)
{
    gear_can_status_t m;
    const gear_sup_t *s = &app->state_sup;
    const gear_sup_t *c = &app->cmd_sup;
    memset(&m, 0, sizeof m);
    m.alive_counter = app->tx_counter_status;
    m.page = (uint8_t)((app->ticks / GEAR_APP_STATUS_DIVIDER) % GEAR_CAN_STATUS_PAGES);
    m.cycle_time = sat16(app->cycle_time_us);
    m.worst_step_time = sat16(app->worst_step_time_us);
    m.deadline_misses = sat16(app->deadline_misses);
    m.uptime = sat32_u64((now_us - app->first_tick_us) / 1000u);
    m.state_supervision = (uint8_t)s->state;
    m.command_supervision = (uint8_t)c->state;
    m.state_last_reject = (uint8_t)s->last_reject;
    m.command_last_reject = (uint8_t)c->last_reject;
    m.state_rej_length = sat8(s->count[GEAR_REJ_LENGTH]);
    m.state_rej_crc = sat8(s->count[GEAR_REJ_CRC]);
    m.state_rej_repeat = sat8(s->count[GEAR_REJ_REPEAT]);
    m.state_rej_jump = sat8(s->count[GEAR_REJ_JUMP]);
    m.state_rej_range = sat8(s->count[GEAR_REJ_RANGE]);
    m.state_timeouts = sat8(s->count[GEAR_REJ_TIMEOUT]);
    m.command_rej_length = sat8(c->count[GEAR_REJ_LENGTH]);
    m.command_rej_crc = sat8(c->count[GEAR_REJ_CRC]);
    m.command_rej_repeat = sat8(c->count[GEAR_REJ_REPEAT]);
    m.command_rej_jump = sat8(c->count[GEAR_REJ_JUMP]);
    m.command_rej_range = sat8(c->count[GEAR_REJ_RANGE]);
    m.command_timeouts = sat8(c->count[GEAR_REJ_TIMEOUT]);
    m.unknown_id_frames = sat16(app->unknown_id_frames);
    m.state_overruns = sat16(app->state_overruns);
    m.controller_faults = sat16(app->controller_faults);
    m.can_error_warning = sat8(app->port.error_warning);
    m.can_error_passive = sat8(app->port.error_passive);
    m.can_bus_off = sat8(app->port.bus_off);
    m.can_last_error_code = app->port.last_error_code;
    m.clock_source = (uint8_t)app->port.clock;
    m.clock_fallback = bit(app->port.clock_fallback);
    m.can_last_error_events = sat8(app->port.lec_events);
    m.rx_dropped = sat8(app->port.rx_dropped);
    f->id = GEAR_CAN_ID_STATUS;
    f->dlc = GEAR_CAN_DLC;
    (void)gear_can_pack_status(&m, f->data); /* every field is in range by construction */
}

int gear_app_tick(gear_app_t *app, uint64_t now_us, gear_app_out_t *out)
{
    if ((app == NULL) || (out == NULL)) {
        return -GEAR_APP_EINVAL;
    }
    if (!app->started) {
        app->started = true;
        app->first_tick_us = now_us;
    } else {
        app->cycle_time_us = sat32_u64(now_us - app->last_tick_us);
    }
    app->last_tick_us = now_us;

    const bool state_fresh = sup_tick(&app->state_sup);
    (void)sup_tick(&app->cmd_sup);

    const gear_mode_t mode = wanted_mode(app);
    if (mode != app->mode) {
        (void)gear_ctrl_set_mode(&app->ctrl, mode); /* clears the entered controller's memory */
        app->mode = mode;
    }

    uint16_t flags = 0u;
    if (state_fresh) {
        app->answered_sample = app->state.sample_counter; /* also when OFF: a lock-step plant waits */
    }
    if (mode == GEAR_MODE_OFF) {
        app->u_raw = 0; /* disabled or in the safe state */
    } else if (state_fresh) {
        app->u_raw = control_step(app, &flags);
        if ((flags & GEAR_FLAG_FAULT) != 0u) {
            app->controller_faults = inc_sat32(app->controller_faults);
        }
    } else {
        /* stale tick within the timeout: hold the last torque */
    }

    gear_can_torque_cmd_t t;
    memset(&t, 0, sizeof t);
    t.alive_counter = app->tx_counter_torque;
    t.torque = app->u_raw;
    t.active_controller = (uint8_t)mode;
    t.saturated = bit((flags & GEAR_FLAG_SATURATED) != 0u);
    t.fault = bit((flags & GEAR_FLAG_FAULT) != 0u);
    t.stale_input = bit(!state_fresh);
    t.command_stale = bit(app->cmd_sup.state != GEAR_SUP_OK);
    t.answered_sample = app->answered_sample;
    out->torque.id = GEAR_CAN_ID_TORQUE_CMD;
    out->torque.dlc = GEAR_CAN_DLC;
    (void)gear_can_pack_torque_cmd(&t, out->torque.data); /* in range: u clamped, flags 0/1 */
    app->tx_counter_torque = (uint8_t)((app->tx_counter_torque + 1u) % GEAR_E2E_COUNTER_MOD);

    out->status_valid = (app->ticks % GEAR_APP_STATUS_DIVIDER) == 0u;
    if (out->status_valid) {
        build_status(app, now_us, &out->status);
        app->tx_counter_status = (uint8_t)((app->tx_counter_status + 1u) % GEAR_E2E_COUNTER_MOD);
    }
    app->ticks++; /* wraps after 2^32 ticks (497 days at 100 Hz): only the page rotation uses it */
    return out->status_valid ? 2 : 1;
}

void gear_app_note_timing(gear_app_t *app, uint32_t step_time_us, bool missed)
{
    if (app == NULL) {
        return;
    }
    if (step_time_us > app->worst_step_time_us) {
        app->worst_step_time_us = step_time_us;
    }
    if (missed) {
        app->deadline_misses = inc_sat32(app->deadline_misses);
    }
}

static uint32_t max32(uint32_t a, uint32_t b) { return (a > b) ? a : b; }

int gear_app_note_port(gear_app_t *app, const gear_app_port_status_t *st)
{
    if ((app == NULL) || (st == NULL) || (st->last_error_code > 7u)) {
        return -GEAR_APP_EINVAL;
    }
    switch (st->clock) {
    case GEAR_CLOCK_SRC_HOST:
    case GEAR_CLOCK_SRC_HSE_CRYSTAL:
    case GEAR_CLOCK_SRC_HSE_BYPASS:
    case GEAR_CLOCK_SRC_HSI:
        break;
    default:
        return -GEAR_APP_EINVAL;
    }
    gear_app_port_status_t *p = &app->port;
    p->error_warning = max32(p->error_warning, st->error_warning);
    p->error_passive = max32(p->error_passive, st->error_passive);
    p->bus_off = max32(p->bus_off, st->bus_off);
    p->lec_events = max32(p->lec_events, st->lec_events);
    p->rx_dropped = max32(p->rx_dropped, st->rx_dropped);
    p->last_error_code = st->last_error_code;
    p->clock = st->clock;
    p->clock_fallback = st->clock_fallback;
    return 0;
}
