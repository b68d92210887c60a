/*
 * gear_app: the platform-independent application step of the gear firmware.
 *
 * Frames in, frames out, time passed in (libcanard's pattern): the port hands every received frame
 * to gear_app_on_frame() and calls gear_app_tick() once per control period (100 Hz, or once per
 * state frame in lock-step mode); the tick supervises the inputs, runs the controller through the
 * core's gear_ctrl interface and builds the torque frame (and every GEAR_APP_STATUS_DIVIDER-th tick
 * the status frame) into caller-owned buffers. No clock reads, no I/O, no allocation, no floating
 * point in the fixed-point build (GEAR_FIXED_POINT=1; the CAN raw counts are converted by gear_num.h).
 *
 * Supervision (one gear_sup_t per received frame, GearPlantState and GearCommand), the rules the
 * DBC's database comment states once for every receiver (can_dbc/gear.dbc; its attributes
 * E2E_TimeoutMs and E2E_ResumeFrames are the defaults below, a test compares them):
 *   - a frame is rejected, counted by cause and otherwise ignored when its DLC is not 8 (LENGTH),
 *     its E2E CRC fails (CRC), its alive counter repeats (REPEAT) or skips (JUMP; the reference
 *     then moves to the new counter), or a value is outside the DBC range (RANGE); one cause per
 *     frame, the first failing check in that order;
 *   - a tick without an accepted frame since the previous tick is a stale tick; after
 *     cfg.timeout_ticks stale ticks in a row the channel is LOST (counted as TIMEOUT) and the
 *     torque is the safe value 0; a LOST channel forgets its counter reference;
 *   - the channel is OK again after cfg.resume_frames accepted frames in a row (RECOVERING while
 *     counting; a REPEAT, JUMP or RANGE rejection or a timeout restarts the count, a LENGTH or CRC
 *     failure does not: such a frame is not attributable to the sender, so a flood of garbage at
 *     the ID cannot hold a channel LOST). The channels start LOST.
 * The torque is computed only while both channels are OK, the command enables a controller and a
 * fresh state frame arrived; on a stale tick within the timeout the last torque is held (and
 * flagged StaleInput); in every other case it is 0 and the controller is OFF. Entering a
 * controller (at start, after a loss, on a command change) restarts it from cleared memory
 * (gear_ctrl_set_mode). Counts only increase (saturating at UINT32_MAX; in the status frame at
 * the field maximum).
 *
 * Lock-step ports: the tick also drives the timeouts, so a port that ticks on each state frame
 * must also tick when no frame came within a period, or a lost plant is never seen.
 */
#ifndef GEAR_APP_H
#define GEAR_APP_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "gear_can.h"
#include "gear_ctrl.h"

#ifdef __cplusplus
extern "C" {
#endif

/* The status frame goes out on every GEAR_APP_STATUS_DIVIDER-th tick (10 Hz at a 100 Hz tick). */
#ifndef GEAR_APP_STATUS_DIVIDER
#define GEAR_APP_STATUS_DIVIDER 10u
#endif
#if (GEAR_APP_STATUS_DIVIDER < 1) || (GEAR_APP_STATUS_DIVIDER > 1000)
#error "GEAR_APP_STATUS_DIVIDER must be in [1, 1000]"
#endif
/* Upper bound of the configurable timeout and resume counts. */
#define GEAR_APP_SUP_COUNT_MAX 10000u
/* The default supervision (gear_app_default_cfg), in ticks of the 100 Hz step and frames. */
#define GEAR_APP_TICK_MS 10u
#define GEAR_APP_STATE_TIMEOUT_TICKS 3u    /* 30 ms: the DBC's E2E_TimeoutMs of GearPlantState */
#define GEAR_APP_STATE_RESUME_FRAMES 5u    /* E2E_ResumeFrames of GearPlantState */
#define GEAR_APP_COMMAND_TIMEOUT_TICKS 50u /* 500 ms: E2E_TimeoutMs of GearCommand */
#define GEAR_APP_COMMAND_RESUME_FRAMES 2u  /* E2E_ResumeFrames of GearCommand */

/* Error codes (returned negated). */
#define GEAR_APP_EINVAL 16 /* NULL argument or configuration out of range (state untouched) */

/* gear_app_on_frame() result for a frame the application does not consume (counted when the ID is
 * not one of the firmware's own transmit IDs). */
#define GEAR_APP_RX_IGNORED 1

/* Supervision state; the values are the DBC's StateSupervision / CommandSupervision values. */
typedef enum { GEAR_SUP_OK = 0, GEAR_SUP_RECOVERING = 1, GEAR_SUP_LOST = 2 } gear_sup_state_t;

/* Rejection causes; the values are the DBC's StateLastReject / CommandLastReject values, and
 * gear_app_on_frame() returns the negated cause of a rejected frame. */
typedef enum {
    GEAR_REJ_NONE = 0,
    GEAR_REJ_LENGTH = 1,
    GEAR_REJ_CRC = 2,
    GEAR_REJ_REPEAT = 3,
    GEAR_REJ_JUMP = 4,
    GEAR_REJ_RANGE = 5,
    GEAR_REJ_TIMEOUT = 6, /* not a frame: a transition to LOST */
    GEAR_REJ_COUNT = 7
} gear_rej_cause_t;

/* The clock the firmware runs on; the values are the DBC's GearStatus.ClockSource values. */
typedef enum {
    GEAR_CLOCK_SRC_HOST = 0,        /* a hosted port (Linux): the operating system's clock */
    GEAR_CLOCK_SRC_HSE_CRYSTAL = 1, /* STM32: a crystal on OSC_IN/OSC_OUT */
    GEAR_CLOCK_SRC_HSE_BYPASS = 2,  /* STM32: an external clock on OSC_IN (a Nucleo's ST-LINK MCO) */
    GEAR_CLOCK_SRC_HSI = 3          /* STM32: the internal RC oscillator */
} gear_clock_src_t;

/* What the port reports about its CAN controller and clock (GearStatus page 5). The counts are the
 * driver's running totals (by kind: entries into error warning and error passive, bus-off events,
 * last-error-code events, frames lost before the application); the application keeps the largest
 * value seen of each, so a count in the status frame never decreases. */
typedef struct {
    uint32_t error_warning;
    uint32_t error_passive;
    uint32_t bus_off;
    uint32_t lec_events;
    uint32_t rx_dropped;
    uint8_t last_error_code; /* 0..7, bxCAN CAN_ESR.LEC values (the DBC's CanLastErrorCode) */
    gear_clock_src_t clock;
    bool clock_fallback; /* the board's HSE did not start: running on the HSI */
} gear_app_port_status_t;

typedef struct {
    uint16_t timeout_ticks; /* stale ticks in a row before LOST, 1..GEAR_APP_SUP_COUNT_MAX */
    uint16_t resume_frames; /* accepted frames in a row before OK again, 1..GEAR_APP_SUP_COUNT_MAX */
} gear_sup_cfg_t;

typedef struct {
    gear_sup_cfg_t cfg;
    gear_sup_state_t state;
    gear_e2e_rx_t rx;
    bool fresh;                 /* a frame was accepted since the last tick */
    uint16_t stale_ticks;       /* ticks in a row without an accepted frame (saturating) */
    uint16_t good_run;          /* accepted frames in a row while not OK */
    gear_rej_cause_t last_reject;
    uint32_t count[GEAR_REJ_COUNT]; /* [cause]: rejected frames; [GEAR_REJ_TIMEOUT]: timeouts */
    uint32_t accepted;
} gear_sup_t;

typedef struct {
    gear_ctrl_cfg_t ctrl;   /* the controller (its mode field is ignored: the command frame selects) */
    gear_sup_cfg_t state;   /* GearPlantState supervision */
    gear_sup_cfg_t command; /* GearCommand supervision */
} gear_app_cfg_t;

/* One CAN frame in a caller-owned buffer. */
typedef struct {
    uint32_t id;
    uint8_t dlc;
    uint8_t data[GEAR_CAN_DLC];
} gear_app_frame_t;

/* Output of one tick: always the torque frame; the status frame when status_valid. */
typedef struct {
    gear_app_frame_t torque;
    gear_app_frame_t status;
    bool status_valid;
} gear_app_out_t;

typedef struct {
    gear_ctrl_t ctrl;
    gear_sup_t state_sup;
    gear_sup_t cmd_sup;
    gear_can_plant_state_t state; /* last accepted state frame (raw counts) */
    gear_can_command_t command;   /* last accepted command frame; all zero (OFF) until one is */
    gear_mode_t mode;             /* the controller in charge this tick (OFF in the safe state) */
    int32_t u_raw;                /* last torque sent, counts of 1e-5 */
    uint16_t answered_sample;
    uint8_t tx_counter_torque;
    uint8_t tx_counter_status;
    uint32_t ticks;
    bool started; /* first tick seen */
    uint64_t first_tick_us;
    uint64_t last_tick_us;
    uint32_t cycle_time_us;      /* last tick-to-tick period */
    uint32_t worst_step_time_us; /* from gear_app_note_timing */
    uint32_t deadline_misses;    /* from gear_app_note_timing */
    uint32_t unknown_id_frames;
    uint32_t state_overruns;   /* accepted state frames replaced before a tick used them */
    uint32_t controller_faults; /* ticks whose controller output had GEAR_FLAG_FAULT */
    gear_app_port_status_t port; /* from gear_app_note_port; all zero (HOST, no counts) until then */
} gear_app_t;

/* Defaults: gear_ctrl_default_cfg(); state: timeout GEAR_APP_STATE_TIMEOUT_TICKS (3 ticks, 30 ms),
 * resume after GEAR_APP_STATE_RESUME_FRAMES (5) frames; command (10 Hz): timeout 50 ticks (500 ms),
 * resume after 2 frames. */
void gear_app_default_cfg(gear_app_cfg_t *cfg);

/* Validates cfg, initialises the controller (gear_ctrl_init) and every count. Returns 0,
 * -GEAR_APP_EINVAL, or the negative code of gear_ctrl_init; on error *app is untouched.
 * Not for the 100 Hz path (the controller design runs here). */
int gear_app_init(gear_app_t *app, const gear_app_cfg_t *cfg);

/* Hands one received frame to the application; never blocks, O(1). now_us is the reception time
 * (the port's clock, microseconds; only recorded). Returns 0 (accepted), GEAR_APP_RX_IGNORED (an ID
 * the application does not consume), -cause (gear_rej_cause_t: rejected and counted) or
 * -GEAR_APP_EINVAL (NULL app, or NULL data with dlc > 0). */
int gear_app_on_frame(gear_app_t *app, uint32_t id, const uint8_t *data, size_t dlc, uint64_t now_us);

/* One control step at time now_us (monotonic microseconds, the port's clock): supervision, then the
 * controller, then the torque frame into out->torque and, on every GEAR_APP_STATUS_DIVIDER-th tick
 * (starting with the first), one page of the status frame into out->status. Returns the number of
 * frames written (1 or 2), or -GEAR_APP_EINVAL (NULL argument; nothing written). Bounded: one
 * gear_ctrl_step plus O(1) work. */
int gear_app_tick(gear_app_t *app, uint64_t now_us, gear_app_out_t *out);

/* The port's timing figures of the last step, for the status frame: its duration and whether it
 * missed its deadline. O(1). */
void gear_app_note_timing(gear_app_t *app, uint32_t step_time_us, bool missed);

/* The port's CAN controller counts and clock, for the status frame (page 5). O(1). Returns 0, or
 * -GEAR_APP_EINVAL (NULL, last_error_code > 7, clock not a gear_clock_src_t; nothing changed).
 * A count lower than the one already noted is ignored (counts never decrease). */
int gear_app_note_port(gear_app_t *app, const gear_app_port_status_t *st);

#ifdef __cplusplus
}
#endif

#endif /* GEAR_APP_H */
