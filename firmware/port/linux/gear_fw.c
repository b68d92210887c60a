/*
 * gear_fw: the gear firmware as a Linux process on SocketCAN (the SIL target).
 *
 *   gear_fw_float|gear_fw_fixed --iface vcan0 [--mode realtime|lockstep] [options]
 *
 * `--help` lists every option with its range and default (fw_opts.c: one table gives the parser,
 * the ranges and the help). A bad option ends the process with a message naming the option and its
 * allowed range and exit 2, before the bus is opened. The tuning options change
 * gear_ctrl_default_cfg() before gear_app_init, which checks them once more (refused: exit 3).
 * The numeric build is the binary (float or fixed, linked to gear_app_float / gear_app_fixed); the
 * controller (OFF, GPC, SMC) is selected at run time by the host's GearCommand frames, as on the
 * microcontroller (gear_app.h: the firmware starts OFF and sends the safe torque 0 until then).
 *
 * Receiving. One socket per consumed ID (GearPlantState, GearCommand, in lock-step also SilTick;
 * fw_socketcan.h's receive set), each with a kernel filter for that one ID (the state socket also
 * takes the controller error frames), so a flood on any other ID never reaches the process, and a
 * flood on one of our IDs fills only that ID's queue. A flood on our own IDs is bounded by
 * --rx-budget PER SOCKET: between two ticks at most that many frames are read from each; once
 * a socket's budget is spent it is not polled until the next tick (when all are spent the process
 * sleeps until its next deadline), so the 100 Hz step always runs, and a flood at GearCommand
 * spends the command socket's budget only. Each receive queue holds about one budget of frames:
 * beyond it the kernel drops the newest (counted per socket: rx_ids, and summed: kernel_drops), so
 * what is read under a flood is at most about a tick old. The frames of the sockets reach the
 * application in kernel-timestamp order (fw_can_set_next merges the batches).
 * Only a state frame that gear_app_on_frame ACCEPTS (length, CRC, alive counter, range) is fresh:
 * a rejected frame neither triggers nor times a tick, and a tick without an accepted state frame
 * since the previous tick is a stale tick (in both modes, and the same test as gear_app's
 * StaleInput flag).
 *
 * realtime: SCHED_FIFO (a message and SCHED_OTHER where not permitted), mlockall(MCL_CURRENT |
 *   MCL_FUTURE), a prefaulted stack. The tick runs ON THE ARRIVAL of an accepted state frame, with
 *   a deadline fallback. Why: the plant samples on its own clock, and its frames reach us with the
 *   plant's wake-up jitter (UML: p99 1.5 ms, stalls of 100 ms). A tick at a fixed phase after the
 *   expected arrival must wait out that jitter (the previous phase lock ticked 0.5 ms after the
 *   expected arrival and found no fresh frame on 8.5 % of its ticks); a tick on arrival answers
 *   every sample as soon as it is there (the state-to-torque latency is the wake-up of a blocked
 *   task plus the step), as a CAN-RX-triggered task on a controller does. The deadline keeps the
 *   loop alive without the plant: when no accepted state frame came by --deadline-margin-us (8 ms
 *   by default: a sample 80 % of a period late is still answered; a lost plant is seen 3 ms later
 *   than with half a period, and no fresh frame waits for it) after its expected arrival, a stale
 *   tick runs (supervision: hold, then the safe torque 0 after the timeout), and the next one a
 *   period later. The expected arrival follows the plant's sample
 *   grid from the accepted frames' kernel timestamps (the earliest arrival, drifting later by 1/8
 *   of a late frame's lateness), so a late frame does not move the deadline of the next one.
 *   Frame-triggered ticks are at least a fifth of a period apart (a sender faster than the plant
 *   cannot drive the controller faster; newer frames meanwhile replace older ones, counted as
 *   state_overruns). --no-phase-lock: a free-running periodic tick instead (clock_nanosleep with
 *   TIMER_ABSTIME), which consumes the frames queued at each release.
 *   Accounted per tick: wake latency (actual minus requested wake: the requested wake of a frame
 *   tick is the frame's kernel receive time, of a deadline tick its deadline; the deadline ticks
 *   alone also in timer_wake_latency_us, the figure comparable with cyclictest), step time (wake
 *   to torque written), state-to-torque latency (kernel receive time of the state frame used to
 *   torque written), deadline misses (a step that ends more than a period after its release) and
 *   overruns (deadlines that passed without a tick because the process woke a period late), and
 *   missed periods (whole periods by which a tick began after the deadline in force, i.e. periods
 *   in which the loop failed to step; the figure comparable with a periodic loop's wake-ups later
 *   than a period, while deadline misses also count a state frame that waited in the queue). The stats' "stream" counts
 *   the ticks from the first to the last fresh one and the stale ones among them: the stale share
 *   while the plant was sending (not its start-up and shut-down).
 * lockstep: one tick per SilTick frame (the DBC's SIL-only lock-step tick, which the plant runner
 *   sends after each sample's other frames), as fast as the bus allows; the application's clock
 *   advances one period per tick (virtual time). Every other frame is handed to the application
 *   as it comes and never ticks, so whatever frames are lost, forged, repeated or delayed, a run
 *   is the same every time: a sample without an accepted state frame is a stale tick (the torque
 *   held, then 0 after the timeout, as in real time). A SilTick steps only when its CRC holds and
 *   both its alive counter and its Tick are the last accepted tick's + 1 (the first one sets them):
 *   the plant runner is its one sender, so a tick that fails is counted (tick_rejected) and moves
 *   no reference, and a forged tick steps the firmware with probability 2^-24, without disturbing
 *   the real ones. At start one tick runs by itself: its
 *   torque frame tells the plant that the firmware listens. After --idle-timeout-s without any
 *   frame the process ends (exit 5; --stale-ms is how often that is looked at). Per step: one
 *   recvmsg per frame, one write, one clock read (rx_to_tx_us: the tick's state frame to torque).
 *
 * Ends after --cycles ticks or --duration-s, or on SIGINT/SIGTERM (exit 0 in all three). Writes
 * the statistics JSON (--stats) at every exit, also after a failure. Exit status: 0 done, 2 bad
 * usage, 3 set-up failed (no CAN, no interface, app init), 4 the bus failed mid-run (interface
 * down, socket error), 5 the plant was silent for --idle-timeout-s (lockstep).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <inttypes.h>
#include <linux/can/error.h>
#include <sched.h>
#include <signal.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>
#include <unistd.h>

#include "fw_opts.h"
#include "fw_socketcan.h"
#include "fw_stats.h"
#include "gear_app.h"

#if GEAR_FIXED_POINT
#define FW_BUILD_NAME "fixed"
#else
#define FW_BUILD_NAME "float"
#endif

#define FW_PREFAULT_STACK_BYTES (64u * 1024u)

typedef struct {
    fw_hist_t wake_latency;       /* every real-time tick: actual - requested wake */
    fw_hist_t timer_wake_latency; /* deadline and periodic ticks only: actual - requested timer wake */
    fw_hist_t step_time;          /* wake (or frame received) to torque frame written */
    fw_hist_t rx_to_tx;           /* kernel RX timestamp of the state frame used to torque written */
    uint64_t ticks;
    uint64_t frame_ticks;    /* real time: ticks triggered by an accepted state frame */
    uint64_t deadline_ticks; /* real time: ticks at a deadline (stale, or periodic mode) */
    uint64_t stale_ticks;
    /* The stream: the ticks from the first to the last fresh one (while the plant was sending), and
     * the stale ones among them; the ticks after the last fresh one are pending until the next. */
    uint64_t stream_ticks;
    uint64_t stream_stale;
    uint64_t stream_pending;
    bool stream_started;
    uint64_t state_rx;
    uint64_t state_rejected;
    uint64_t command_rx;
    uint64_t other_rx;
    uint64_t rejected_rx;
    uint64_t tick_rejected; /* lock-step: SilTick frames that stepped nothing (CRC, counter or Tick) */
    uint64_t error_frames;
    uint32_t err_warning;  /* controller error frames by kind (CAN_ERR_CRTL_*_WARNING) */
    uint32_t err_passive;  /* CAN_ERR_CRTL_*_PASSIVE */
    uint32_t err_bus_off;  /* CAN_ERR_BUSOFF */
    uint32_t err_protocol; /* CAN_ERR_PROT / CAN_ERR_ACK */
    uint8_t last_error_code; /* the last protocol error as a bxCAN LEC value (the DBC's CanLastErrorCode) */
    uint64_t rx_budget_spent; /* tick intervals in which some socket's --rx-budget was read */
    uint32_t rx_max_per_tick; /* most frames read between two ticks (all sockets) */
    uint64_t torque_tx;
    uint64_t status_tx;
    uint64_t tx_errors;
    uint64_t deadline_misses;
    uint64_t overruns; /* deadlines that passed without a tick */
    uint64_t missed_periods; /* whole periods by which ticks began after the deadline in force */
    const char *sched_policy;
    bool mlocked;
    const char *exit_reason;
    int exit_status;
    double wall_s;
} fw_run_t;

/* Large (histograms) and shared with the signal-free exit path: static, locked by mlockall. */
static fw_run_t g_run;
static gear_app_t g_app;
static fw_can_set_t g_can; /* the receive sockets (and the one we send on) */
static volatile sig_atomic_t g_stop_signal;

static void on_stop_signal(int sig)
{
    g_stop_signal = sig;
}

static int64_t clock_ns(clockid_t clk)
{
    struct timespec ts;
    clock_gettime(clk, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + (int64_t)ts.tv_nsec;
}

static struct timespec ns_to_ts(int64_t ns)
{
    struct timespec ts = {.tv_sec = (time_t)(ns / 1000000000), .tv_nsec = (long)(ns % 1000000000)};
    return ts;
}

/* Touches a stack region once so that page faults do not happen inside the loop (with MCL_FUTURE the
 * pages stay). Larger than -Wstack-usage allows on purpose: this is the one function that must be. */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wstack-usage="
static void prefault_stack(void)
{
    volatile unsigned char stack[FW_PREFAULT_STACK_BYTES];
    for (size_t i = 0; i < sizeof stack; i += 256u) {
        stack[i] = 0u;
    }
}
#pragma GCC diagnostic pop

static void setup_realtime(const fw_opts_t *o, fw_run_t *run)
{
    run->sched_policy = "SCHED_OTHER";
    if (!o->rt) {
        return;
    }
    if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0) {
        run->mlocked = true;
    } else if (!o->quiet) {
        fprintf(stderr, "gear_fw: mlockall: %s; running with pageable memory\n", strerror(errno));
    }
    prefault_stack();
    struct sched_param sp = {.sched_priority = o->prio};
    if (sched_setscheduler(0, SCHED_FIFO, &sp) == 0) {
        run->sched_policy = "SCHED_FIFO";
    } else if (!o->quiet) {
        fprintf(stderr, "gear_fw: SCHED_FIFO priority %d not permitted (%s); running SCHED_OTHER\n", o->prio,
                strerror(errno));
    }
}

/* A channel's rejections by cause and its timeouts (the DBC's reject causes, lower case). */
static void write_causes(FILE *f, const char *name, const gear_sup_t *sup)
{
    fprintf(f,
            "  \"%s\": {\"length\": %" PRIu32 ", \"crc\": %" PRIu32 ", \"repeat\": %" PRIu32 ", \"jump\": %" PRIu32
            ", \"range\": %" PRIu32 ", \"timeout\": %" PRIu32 "},\n",
            name, sup->count[GEAR_REJ_LENGTH], sup->count[GEAR_REJ_CRC], sup->count[GEAR_REJ_REPEAT],
            sup->count[GEAR_REJ_JUMP], sup->count[GEAR_REJ_RANGE], sup->count[GEAR_REJ_TIMEOUT]);
}

static void write_hist(FILE *f, const char *name, const fw_hist_t *h, const char *sep)
{
    fprintf(f, "  \"%s\": ", name);
    fw_hist_write_json(h, f);
    fprintf(f, "%s\n", sep);
}

static const char *trigger_name(const fw_opts_t *o)
{
    if (o->mode == FW_MODE_LOCKSTEP) {
        return "frame";
    }
    return o->trigger == FW_TRIGGER_FRAME ? "frame+deadline" : "periodic";
}

/* Writes the statistics JSON next to its final name and renames it, so a reader never sees half. */
static int write_stats(const fw_opts_t *o, const fw_run_t *r, const gear_app_t *app)
{
    if (o->stats_path == NULL) {
        return 0;
    }
    static char tmp[4096];
    if ((size_t)snprintf(tmp, sizeof tmp, "%s.tmp", o->stats_path) >= sizeof tmp) {
        fprintf(stderr, "gear_fw: stats path too long\n");
        return -1;
    }
    FILE *f = fopen(tmp, "w");
    if (f == NULL) {
        fprintf(stderr, "gear_fw: cannot write %s: %s\n", tmp, strerror(errno));
        return -1;
    }
    fprintf(f, "{\n  \"tool\": \"gear_fw\", \"build\": \"%s\", \"iface\": \"%s\", \"mode\": \"%s\",\n", FW_BUILD_NAME,
            o->iface, o->mode == FW_MODE_LOCKSTEP ? "lockstep" : "realtime");
    fprintf(f, "  \"exit_reason\": \"%s\", \"exit_status\": %d, \"wall_s\": %.6f,\n",
            r->exit_reason != NULL ? r->exit_reason : "running", r->exit_status, r->wall_s);
    fprintf(f, "  \"sched\": {\"policy\": \"%s\", \"priority\": %d, \"mlockall\": %s},\n", r->sched_policy,
            strcmp(r->sched_policy, "SCHED_FIFO") == 0 ? o->prio : 0, r->mlocked ? "true" : "false");
    fprintf(f,
            "  \"period_us\": %" PRIu32 ", \"trigger\": \"%s\", \"deadline_margin_us\": %" PRIu32
            ", \"rx_budget\": %" PRIu32 ", \"stale_ms\": %" PRIu32 ",\n",
            o->period_us, trigger_name(o), o->deadline_margin_us, o->rx_budget, o->stale_ms);
    fprintf(f,
            "  \"ticks\": %" PRIu64 ", \"frame_ticks\": %" PRIu64 ", \"deadline_ticks\": %" PRIu64
            ", \"stale_ticks\": %" PRIu64 ",\n"
            "  \"stream\": {\"ticks\": %" PRIu64 ", \"stale_ticks\": %" PRIu64 ", \"trailing_stale\": %" PRIu64 "},\n",
            r->ticks, r->frame_ticks, r->deadline_ticks, r->stale_ticks, r->stream_ticks, r->stream_stale,
            r->stream_pending);
    const fw_can_rx_stats_t rx = fw_can_set_totals(&g_can);
    fprintf(f,
            "  \"state_rx\": %" PRIu64 ", \"state_rejected\": %" PRIu64 ", \"command_rx\": %" PRIu64
            ", \"other_rx\": %" PRIu64 ", \"rejected_rx\": %" PRIu64 ", \"dropped_rx\": %" PRIu32
            ", \"kernel_drops\": %" PRIu32 ", \"tick_rejected\": %" PRIu64 ",\n",
            r->state_rx, r->state_rejected, r->command_rx, r->other_rx, r->rejected_rx, rx.malformed,
            rx.kernel_drops, r->tick_rejected);
    /* per receive socket (one per ID): frames read, its own kernel drops and malformed frames, the
     * ticks in which its budget ran out, and the most frames read from it between two ticks */
    fprintf(f, "  \"rx_ids\": {");
    for (size_t i = 0; i < g_can.n; i++) {
        const fw_can_sock_t *k = &g_can.sock[i];
        fprintf(f,
                "%s\"0x%03" PRIX32 "\": {\"frames\": %" PRIu64 ", \"kernel_drops\": %" PRIu32
                ", \"dropped_rx\": %" PRIu32 ", \"budget_spent\": %" PRIu64 ", \"max_per_tick\": %" PRIu32 "}",
                i == 0u ? "" : ", ", k->id, k->frames_read, k->rx.kernel_drops, k->rx.malformed, k->budget_spent,
                k->max_per_budget);
    }
    fprintf(f, "},\n");
    fprintf(f,
            "  \"rx_budget_spent\": %" PRIu64 ", \"rx_max_per_tick\": %" PRIu32 ",\n"
            "  \"bus_errors\": {\"frames\": %" PRIu64 ", \"error_warning\": %" PRIu32 ", \"error_passive\": %" PRIu32
            ", \"bus_off\": %" PRIu32 ", \"protocol\": %" PRIu32 ", \"last_error_code\": %u},\n",
            r->rx_budget_spent, r->rx_max_per_tick, r->error_frames, r->err_warning, r->err_passive, r->err_bus_off,
            r->err_protocol, (unsigned)r->last_error_code);
    fprintf(f,
            "  \"torque_tx\": %" PRIu64 ", \"status_tx\": %" PRIu64 ", \"tx_errors\": %" PRIu64
            ", \"deadline_misses\": %" PRIu64 ", \"overruns\": %" PRIu64 ", \"missed_periods\": %" PRIu64 ",\n",
            r->torque_tx, r->status_tx, r->tx_errors, r->deadline_misses, r->overruns, r->missed_periods);
    fprintf(f,
            "  \"app\": {\"ticks\": %" PRIu32 ", \"mode\": %d, \"u_raw\": %" PRId32 ", \"state_supervision\": %d, "
            "\"command_supervision\": %d, \"state_accepted\": %" PRIu32 ", \"command_accepted\": %" PRIu32
            ", \"state_timeouts\": %" PRIu32
            ", \"state_overruns\": %" PRIu32 ", \"controller_faults\": %" PRIu32 ", \"unknown_id_frames\": %" PRIu32
            ", \"worst_step_time_us\": %" PRIu32 ", \"deadline_misses\": %" PRIu32 "},\n",
            app->ticks, (int)app->mode, app->u_raw, (int)app->state_sup.state, (int)app->cmd_sup.state,
            app->state_sup.accepted, app->cmd_sup.accepted, app->state_sup.count[GEAR_REJ_TIMEOUT], app->state_overruns,
            app->controller_faults, app->unknown_id_frames, app->worst_step_time_us, app->deadline_misses);
    write_causes(f, "state_rejects", &app->state_sup);
    write_causes(f, "command_rejects", &app->cmd_sup);
    write_hist(f, "wake_latency_us", &r->wake_latency, ",");
    write_hist(f, "timer_wake_latency_us", &r->timer_wake_latency, ",");
    write_hist(f, "step_time_us", &r->step_time, ",");
    write_hist(f, "rx_to_tx_us", &r->rx_to_tx, "");
    fprintf(f, "}\n");
    if (fclose(f) != 0 || rename(tmp, o->stats_path) != 0) {
        fprintf(stderr, "gear_fw: cannot write %s: %s\n", o->stats_path, strerror(errno));
        return -1;
    }
    return 0;
}

static uint32_t inc_sat(uint32_t v) { return v == UINT32_MAX ? v : v + 1u; }

/* Counts one tick: in all, stale, and in the stream of fresh ones. */
static void count_tick(fw_run_t *r, bool fresh)
{
    r->ticks++;
    r->stale_ticks += fresh ? 0u : 1u;
    if (fresh) {
        r->stream_ticks += r->stream_pending + 1u;
        r->stream_stale += r->stream_pending;
        r->stream_pending = 0u;
        r->stream_started = true;
    } else if (r->stream_started) {
        r->stream_pending++;
    }
}

/* A controller error frame, counted by kind (linux/can/error.h). */
static void count_error_frame(fw_run_t *r, const fw_frame_t *fr)
{
    r->error_frames++;
    if ((fr->id & CAN_ERR_CRTL) != 0u) {
        if ((fr->data[1] & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING)) != 0u) {
            r->err_warning = inc_sat(r->err_warning);
        }
        if ((fr->data[1] & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE)) != 0u) {
            r->err_passive = inc_sat(r->err_passive);
        }
    }
    if ((fr->id & CAN_ERR_BUSOFF) != 0u) {
        r->err_bus_off = inc_sat(r->err_bus_off);
    }
    if ((fr->id & (CAN_ERR_PROT | CAN_ERR_ACK)) != 0u) {
        r->err_protocol = inc_sat(r->err_protocol);
        const uint8_t type = fr->data[2];
        const uint8_t where = fr->data[3];
        /* the bxCAN LEC codes: 1 stuff, 2 form, 3 acknowledgment, 4 bit recessive, 5 bit dominant,
         * 6 CRC, 7 no code (bxCAN: set by software) */
        if ((fr->id & CAN_ERR_ACK) != 0u) {
            r->last_error_code = 3u;
        } else if ((type & CAN_ERR_PROT_STUFF) != 0u) {
            r->last_error_code = 1u;
        } else if ((type & CAN_ERR_PROT_FORM) != 0u) {
            r->last_error_code = 2u;
        } else if ((type & CAN_ERR_PROT_BIT1) != 0u) {
            r->last_error_code = 4u;
        } else if ((type & CAN_ERR_PROT_BIT0) != 0u) {
            r->last_error_code = 5u;
        } else if (where == CAN_ERR_PROT_LOC_CRC_SEQ || where == CAN_ERR_PROT_LOC_CRC_DEL) {
            r->last_error_code = 6u;
        } else {
            r->last_error_code = 7u;
        }
    }
}

/* The port's figures for the status frame (page 5): the controller's errors by kind, the frames
 * the kernel or the size check dropped, and the host clock. */
static void note_port(const fw_run_t *r, gear_app_t *app)
{
    const fw_can_rx_stats_t rx = fw_can_set_totals(&g_can);
    const gear_app_port_status_t st = {
        .error_warning = r->err_warning,
        .error_passive = r->err_passive,
        .bus_off = r->err_bus_off,
        .lec_events = r->err_protocol,
        .rx_dropped = rx.kernel_drops + rx.malformed,
        .last_error_code = r->last_error_code,
        .clock = GEAR_CLOCK_SRC_HOST,
        .clock_fallback = false,
    };
    (void)gear_app_note_port(app, &st); /* valid by construction */
}

/* Hands one received frame to the application and counts it. Returns true for an ACCEPTED state
 * frame (the only kind that makes a tick fresh). */
static bool deliver(fw_run_t *r, gear_app_t *app, const fw_frame_t *fr, uint64_t now_us)
{
    if (fr->is_error) {
        count_error_frame(r, fr);
        return false;
    }
    int rc = gear_app_on_frame(app, fr->id, fr->data, fr->dlc, now_us);
    if (rc < 0) {
        r->rejected_rx++;
    }
    if (fr->id == GEAR_CAN_ID_PLANT_STATE) {
        r->state_rx++;
        r->state_rejected += rc < 0 ? 1u : 0u;
        return rc == 0;
    }
    if (fr->id == GEAR_CAN_ID_COMMAND) {
        r->command_rx++;
    } else {
        r->other_rx++;
    }
    return false;
}

/* Sends the tick's frames. Returns 0, or -errno of a failure that ends the run (not -ENOBUFS: a
 * full TX queue loses the frame, counted, as a busy bus would). */
static int send_out(int fd, fw_run_t *r, const gear_app_out_t *out)
{
    fw_frame_t fr = {.id = out->torque.id, .dlc = out->torque.dlc, .is_error = false, .rx_realtime_ns = 0};
    memcpy(fr.data, out->torque.data, sizeof fr.data);
    int rc = fw_can_send(fd, &fr);
    if (rc == 0) {
        r->torque_tx++;
    } else {
        r->tx_errors++;
        if (rc != -ENOBUFS) {
            return rc;
        }
    }
    if (out->status_valid) {
        fr.id = out->status.id;
        fr.dlc = out->status.dlc;
        memcpy(fr.data, out->status.data, sizeof fr.data);
        rc = fw_can_send(fd, &fr);
        if (rc == 0) {
            r->status_tx++;
        } else {
            r->tx_errors++;
            if (rc != -ENOBUFS) {
                return rc;
            }
        }
    }
    return 0;
}

static int bus_failure(fw_run_t *r, const fw_opts_t *o, int err, const char *what)
{
    static char reason[160];
    bool up = fw_can_iface_up(o->iface);
    snprintf(reason, sizeof reason, "%s failed on %s: %s%s", what, o->iface, strerror(err),
             up ? "" : " (the interface is down)");
    fprintf(stderr, "gear_fw: %s\n", reason);
    r->exit_reason = reason;
    return FW_EXIT_BUS;
}

static bool limits_reached(const fw_opts_t *o, const fw_run_t *r, int64_t start_ns, int64_t now_ns)
{
    if (o->cycles > 0u && r->ticks >= o->cycles) {
        return true;
    }
    return o->duration_s > 0.0 && (double)(now_ns - start_ns) / 1e9 >= o->duration_s;
}

/* ------------------------------------------------------------------------------- real time */

/* The real-time loop's state between ticks (monotonic nanoseconds). */
typedef struct {
    int64_t period_ns;
    int64_t margin_ns;
    int64_t spacing_ns;      /* frame ticks at least this far apart */
    int64_t expected_ns;     /* expected arrival of the next state frame; 0 = not known yet */
    int64_t deadline_ns;     /* the next deadline (stale tick, or periodic release) */
    int64_t last_tick_ns;    /* start of the last tick */
    int64_t real_minus_mono; /* CLOCK_REALTIME - CLOCK_MONOTONIC, refreshed every tick */
    int64_t state_rx_real;   /* kernel RX time of the newest accepted state frame not yet used */
} rt_loop_t;

/* Reads what is queued, within each socket's budget, and hands it to the application in
 * kernel-timestamp order: one batch from each socket ppoll found readable (all of them: mark_all),
 * so that the loop looks at its deadline between batches, or until every queue is empty or its
 * budget spent (drain: the periodic tick). Returns 0 or FW_CAN_RX_ERROR (errno kept). */
static int rt_receive(fw_can_set_t *set, fw_run_t *r, gear_app_t *app, rt_loop_t *L, bool mark_all, bool drain)
{
    do {
        if (mark_all || drain) {
            fw_can_set_mark_all(set);
        }
        for (;;) {
            fw_frame_t fr;
            int rc = fw_can_set_next(set, &fr);
            if (rc == FW_CAN_RX_ERROR) {
                return FW_CAN_RX_ERROR;
            }
            if (rc != FW_CAN_RX_FRAME) {
                break;
            }
            const int64_t rx_real = fr.rx_realtime_ns != 0 ? fr.rx_realtime_ns : clock_ns(CLOCK_REALTIME);
            if (deliver(r, app, &fr, (uint64_t)(rx_real - L->real_minus_mono) / 1000u)) {
                L->state_rx_real = rx_real;
            }
        }
    } while (drain && fw_can_set_maybe_more(set));
    return 0;
}

/* Moves the expected arrival after a frame tick: the earliest arrival is the plant's sample grid
 * plus its smallest delay; a later frame moves the estimate by 1/8 of its lateness only; a frame
 * more than half a period off (a restarted plant) resynchronises. */
static void rt_follow_arrival(rt_loop_t *L, int64_t arrival_ns)
{
    if (L->expected_ns == 0) {
        L->expected_ns = arrival_ns;
    } else {
        const int64_t err = arrival_ns - L->expected_ns;
        if (err < 0 || err > L->period_ns / 2) {
            L->expected_ns = arrival_ns;
        } else {
            L->expected_ns += err / 8;
        }
    }
    L->expected_ns += L->period_ns;
    L->deadline_ns = L->expected_ns + L->margin_ns;
}

/* One tick: the application step and its frames, timing accounted. release_ns: the requested wake
 * (frame arrival or deadline), wake_ns: when the tick began. */
static int rt_tick(fw_can_set_t *set, const fw_opts_t *o, fw_run_t *r, gear_app_t *app, rt_loop_t *L, bool frame_tick,
                   int64_t release_ns, int64_t wake_ns)
{
    const int64_t wake_real_ns = clock_ns(CLOCK_REALTIME);
    const int64_t wake_mono_ns = clock_ns(CLOCK_MONOTONIC);
    L->real_minus_mono = wake_real_ns - wake_mono_ns;
    fw_hist_add(&r->wake_latency, wake_ns - release_ns);
    /* Late against the deadline in force (the latest the loop wants a tick: a frame tick is
     * earlier unless the loop itself was late): whole periods late are periods the step missed. */
    if (wake_ns - L->deadline_ns >= L->period_ns) {
        r->missed_periods += (uint64_t)((wake_ns - L->deadline_ns) / L->period_ns);
    }
    if (!frame_tick) {
        fw_hist_add(&r->timer_wake_latency, wake_ns - release_ns);
    }
    const bool fresh = app->state_sup.fresh; /* the app's own StaleInput test */
    const int64_t used_rx_real = fresh ? L->state_rx_real : 0;
    note_port(r, app);
    gear_app_out_t out;
    if (gear_app_tick(app, (uint64_t)wake_mono_ns / 1000u, &out) < 0) {
        r->exit_reason = "gear_app_tick refused its arguments";
        return FW_EXIT_SETUP;
    }
    count_tick(r, fresh);
    r->frame_ticks += frame_tick ? 1u : 0u;
    r->deadline_ticks += frame_tick ? 0u : 1u;
    int sent = send_out(fw_can_set_tx_fd(set), r, &out);
    if (sent != 0) {
        return bus_failure(r, o, -sent, "send");
    }
    const int64_t done_ns = clock_ns(CLOCK_MONOTONIC);
    const bool missed = done_ns > release_ns + L->period_ns;
    r->deadline_misses += missed ? 1u : 0u;
    fw_hist_add(&r->step_time, done_ns - wake_ns);
    gear_app_note_timing(app, (uint32_t)((done_ns - wake_ns) / 1000), missed);
    if (used_rx_real != 0) {
        fw_hist_add(&r->rx_to_tx, done_ns + L->real_minus_mono - used_rx_real);
    }

    const uint32_t read = fw_can_set_read_in_budget(set);
    if (read > r->rx_max_per_tick) {
        r->rx_max_per_tick = read;
    }
    r->rx_budget_spent += fw_can_set_any_spent(set) ? 1u : 0u;
    fw_can_set_budget(set, o->rx_budget); /* every socket's budget anew */
    L->last_tick_ns = wake_ns;
    if (frame_tick) {
        rt_follow_arrival(L, used_rx_real - L->real_minus_mono);
    } else {
        if (L->expected_ns != 0) {
            L->expected_ns += L->period_ns;
        }
        L->deadline_ns += L->period_ns;
    }
    while (L->deadline_ns <= done_ns) { /* woke a period late or more: those deadlines are lost */
        L->deadline_ns += L->period_ns;
        if (L->expected_ns != 0) {
            L->expected_ns += L->period_ns;
        }
        r->overruns++;
    }
    return FW_EXIT_OK;
}

static int run_realtime(fw_can_set_t *set, const fw_opts_t *o, fw_run_t *r, gear_app_t *app)
{
    rt_loop_t L;
    memset(&L, 0, sizeof L);
    L.period_ns = (int64_t)o->period_us * 1000;
    L.margin_ns = (int64_t)o->deadline_margin_us * 1000;
    L.spacing_ns = L.period_ns / 5;
    fw_can_set_budget(set, o->rx_budget);
    L.real_minus_mono = clock_ns(CLOCK_REALTIME) - clock_ns(CLOCK_MONOTONIC);
    const int64_t start_ns = clock_ns(CLOCK_MONOTONIC);
    L.deadline_ns = start_ns + L.period_ns;
    L.last_tick_ns = start_ns - L.period_ns;
    const bool on_frame = o->trigger == FW_TRIGGER_FRAME;
    while (g_stop_signal == 0) {
        const int64_t now = clock_ns(CLOCK_MONOTONIC);
        const bool pending = on_frame && app->state_sup.fresh;
        int rc = FW_EXIT_OK;
        bool ticked = false;
        if (pending && now >= L.last_tick_ns + L.spacing_ns) {
            rc = rt_tick(set, o, r, app, &L, true, L.state_rx_real - L.real_minus_mono, now);
            ticked = true;
        } else if (now >= L.deadline_ns) {
            /* what is queued now (periodic: all of it; on the frame trigger one batch, a frame that
             * came with the deadline); an accepted state frame makes it a frame tick after all */
            if (rt_receive(set, r, app, &L, true, !on_frame) != 0) {
                return bus_failure(r, o, errno, "receive");
            }
            if (on_frame && app->state_sup.fresh) {
                rc = rt_tick(set, o, r, app, &L, true, L.state_rx_real - L.real_minus_mono, now);
            } else {
                rc = rt_tick(set, o, r, app, &L, false, L.deadline_ns, now);
            }
            ticked = true;
        }
        if (rc != FW_EXIT_OK) {
            return rc;
        }
        if (ticked) {
            if (limits_reached(o, r, start_ns, clock_ns(CLOCK_MONOTONIC))) {
                r->exit_reason = o->cycles > 0u && r->ticks >= o->cycles ? "cycles done" : "duration done";
                return FW_EXIT_OK;
            }
            continue;
        }
        int64_t wake_at = L.deadline_ns;
        if (pending && L.last_tick_ns + L.spacing_ns < wake_at) {
            wake_at = L.last_tick_ns + L.spacing_ns;
        }
        if (on_frame) {
            /* the sockets with budget left; when every budget is spent this sleeps until wake_at */
            int w = fw_can_set_poll(set, wake_at - now);
            if (w == FW_CAN_RX_ERROR) {
                return bus_failure(r, o, errno, "poll");
            }
            if (w == 1 && rt_receive(set, r, app, &L, false, false) != 0) {
                return bus_failure(r, o, errno, "receive");
            }
        } else {
            /* periodic mode: the sockets wait until the next tick */
            struct timespec ts = ns_to_ts(wake_at);
            (void)clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL); /* EINTR: the loop checks */
        }
    }
    return FW_EXIT_OK;
}

/* ------------------------------------------------------------------------------- lock-step */

/* One tick: the application's step at the next virtual time, and its frames out. */
static int lockstep_tick(int fd, const fw_opts_t *o, fw_run_t *r, gear_app_t *app, uint64_t *vclock_us,
                         int64_t state_rx_ns)
{
    const bool fresh = app->state_sup.fresh;
    *vclock_us += o->period_us;
    note_port(r, app);
    gear_app_out_t out;
    if (gear_app_tick(app, *vclock_us, &out) < 0) {
        r->exit_reason = "gear_app_tick refused its arguments";
        return FW_EXIT_SETUP;
    }
    count_tick(r, fresh);
    int sent = send_out(fd, r, &out);
    if (sent != 0) {
        return bus_failure(r, o, -sent, "send");
    }
    if (fresh && state_rx_ns != 0) {
        const int64_t latency_ns = clock_ns(CLOCK_REALTIME) - state_rx_ns;
        fw_hist_add(&r->rx_to_tx, latency_ns);
        gear_app_note_timing(app, (uint32_t)(latency_ns > 0 ? latency_ns / 1000 : 0), false);
    }
    return 0;
}

/* The plant runner's SilTick sequence: the last accepted tick's alive counter and Tick. */
typedef struct {
    bool synced;
    uint8_t counter;
    uint16_t tick;
} tick_seq_t;

/* Whether a SilTick frame steps (see the file comment); a refused one changes nothing. */
static bool tick_accept(tick_seq_t *seq, const fw_frame_t *fr)
{
    gear_can_sil_tick_t tick;
    if (gear_can_unpack_sil_tick(&tick, fr->data, fr->dlc) != 0) {
        return false;
    }
    if (seq->synced && (tick.alive_counter != (uint8_t)((seq->counter + 1u) % GEAR_E2E_COUNTER_MOD) ||
                        tick.tick != (uint16_t)((seq->tick + 1u) % GEAR_E2E_SEQ_MOD))) {
        return false;
    }
    *seq = (tick_seq_t){.synced = true, .counter = tick.alive_counter, .tick = tick.tick};
    return true;
}

/* The lock-step loop (see the file comment): frames in as they come, a tick on each SilTick. */
static int run_lockstep(fw_can_set_t *set, const fw_opts_t *o, fw_run_t *r, gear_app_t *app)
{
    const int fd = fw_can_set_tx_fd(set);
    const int64_t start_ns = clock_ns(CLOCK_MONOTONIC);
    uint64_t vclock_us = 0;
    uint64_t silent_ms = 0;
    int64_t state_rx_ns = 0;
    tick_seq_t seq = {.synced = false, .counter = 0u, .tick = 0u};
    int rc = lockstep_tick(fd, o, r, app, &vclock_us, 0); /* the hello */
    if (rc != 0) {
        return rc;
    }
    while (g_stop_signal == 0) {
        rc = fw_can_set_poll(set, (int64_t)o->stale_ms * 1000000);
        if (rc == FW_CAN_RX_INTERRUPTED) {
            continue;
        }
        if (rc == FW_CAN_RX_ERROR) {
            return bus_failure(r, o, errno, "poll");
        }
        if (rc == 0) {
            silent_ms += o->stale_ms;
            if (o->idle_timeout_s > 0.0 && (double)silent_ms / 1000.0 >= o->idle_timeout_s) {
                static char reason[96];
                snprintf(reason, sizeof reason, "no frame from the plant for %.1f s", o->idle_timeout_s);
                fprintf(stderr, "gear_fw: %s on %s; stopping\n", reason, o->iface);
                r->exit_reason = reason;
                return FW_EXIT_SILENT;
            }
            continue;
        }
        silent_ms = 0;
        /* In kernel-timestamp order across the sockets: when the tick socket is readable, the
         * state and command frames sent before that tick are already queued on their own sockets
         * (a vcan frame is queued on every socket within its sender's write), and fw_can_set_next
         * reads and hands them over before the tick, so a tick never overtakes its sample's frames. */
        for (;;) {
            fw_frame_t fr;
            rc = fw_can_set_next(set, &fr);
            if (rc == FW_CAN_RX_ERROR) {
                return bus_failure(r, o, errno, "receive");
            }
            if (rc != FW_CAN_RX_FRAME) {
                break;
            }
            if (fr.is_error || fr.id != GEAR_CAN_ID_SIL_TICK) {
                if (deliver(r, app, &fr, vclock_us)) {
                    state_rx_ns = fr.rx_realtime_ns;
                }
                continue;
            }
            if (!tick_accept(&seq, &fr)) {
                r->tick_rejected++;
                continue;
            }
            rc = lockstep_tick(fd, o, r, app, &vclock_us, state_rx_ns);
            if (rc != 0) {
                return rc;
            }
            fw_can_set_budget(set, UINT32_MAX); /* lock-step reads without a bound (no deadline) */
            if (o->cycles > 0u && r->ticks >= o->cycles) {
                r->exit_reason = "cycles done";
                return FW_EXIT_OK;
            }
            if (o->duration_s > 0.0 && limits_reached(o, r, start_ns, clock_ns(CLOCK_MONOTONIC))) {
                r->exit_reason = "duration done";
                return FW_EXIT_OK;
            }
        }
    }
    return FW_EXIT_OK;
}

int main(int argc, char **argv)
{
    fw_opts_t o;
    int status = fw_opts_parse(argc, argv, &o, stdout, stderr);
    if (status < 0) {
        return FW_EXIT_OK; /* --help */
    }
    if (status != 0) {
        return status;
    }
    fw_run_t *r = &g_run;
    fw_hist_reset(&r->wake_latency);
    fw_hist_reset(&r->timer_wake_latency);
    fw_hist_reset(&r->step_time);
    fw_hist_reset(&r->rx_to_tx);
    r->sched_policy = "SCHED_OTHER";

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_stop_signal; /* no SA_RESTART: the waits return EINTR and the loop ends */
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);

    int rc = gear_app_init(&g_app, &o.app);
    if (rc != 0) {
        gear_cfg_issue_t issue;
        memset(&issue, 0, sizeof issue);
        (void)gear_ctrl_cfg_check(&o.app.ctrl, &issue); /* which value, and its range given the others */
        if (issue.param != NULL) {
            fprintf(stderr,
                    "gear_fw: the configuration was refused by gear_app_init (%d): %s = %g, allowed [%g, %g] "
                    "(%s); see firmware/core/gear_gpc.h, gear_smc.h\n",
                    rc, issue.param, issue.value, issue.min, issue.max, issue.why != NULL ? issue.why : "");
        } else {
            fprintf(stderr, "gear_fw: the configuration was refused by gear_app_init (%d)\n", rc);
        }
        r->exit_reason = "gear_app_init failed";
        r->exit_status = FW_EXIT_SETUP;
        write_stats(&o, r, &g_app);
        return FW_EXIT_SETUP;
    }
    const uint32_t rx_ids[] = {GEAR_CAN_ID_PLANT_STATE, GEAR_CAN_ID_COMMAND, GEAR_CAN_ID_SIL_TICK};
    const size_t n_ids = (o.mode == FW_MODE_LOCKSTEP) ? 3u : 2u; /* the tick: lock-step only */
    /* a socket per ID, each queue about one budget; lock-step reads without a budget */
    if (fw_can_set_open(&g_can, o.iface, rx_ids, n_ids, o.rx_budget,
                        o.mode == FW_MODE_LOCKSTEP ? UINT32_MAX : o.rx_budget) != 0) {
        r->exit_reason = "cannot open the CAN interface";
        r->exit_status = FW_EXIT_SETUP;
        write_stats(&o, r, &g_app);
        return FW_EXIT_SETUP;
    }
    setup_realtime(&o, r);
    if (!o.quiet) {
        fprintf(stderr, "gear_fw (%s): %s on %s, period %" PRIu32 " us, tick %s, %s%s\n", FW_BUILD_NAME,
                o.mode == FW_MODE_LOCKSTEP ? "lock-step" : "real time", o.iface, o.period_us, trigger_name(&o),
                r->sched_policy, r->mlocked ? ", memory locked" : "");
    }
    const int64_t t0 = clock_ns(CLOCK_MONOTONIC);
    status = o.mode == FW_MODE_LOCKSTEP ? run_lockstep(&g_can, &o, r, &g_app) : run_realtime(&g_can, &o, r, &g_app);
    r->wall_s = (double)(clock_ns(CLOCK_MONOTONIC) - t0) / 1e9;
    if (r->exit_reason == NULL) {
        r->exit_reason = g_stop_signal == SIGINT ? "SIGINT" : (g_stop_signal == SIGTERM ? "SIGTERM" : "stopped");
    }
    r->exit_status = status;
    if (write_stats(&o, r, &g_app) != 0 && status == FW_EXIT_OK) {
        status = FW_EXIT_SETUP;
    }
    fw_can_set_close(&g_can); /* after the stats: they read its counts */
    if (!o.quiet) {
        fprintf(stderr,
                "gear_fw: %s after %" PRIu64 " ticks (%" PRIu64 " stale, %" PRIu64 " state frames, %" PRIu64
                " torque frames, %" PRIu64 " deadline misses); wake latency p99 %.0f us, state-to-torque p50/p99 "
                "%.0f/%.0f us\n",
                r->exit_reason, r->ticks, r->stale_ticks, r->state_rx, r->torque_tx, r->deadline_misses,
                fw_hist_percentile_us(&r->wake_latency, 99.0), fw_hist_percentile_us(&r->rx_to_tx, 50.0),
                fw_hist_percentile_us(&r->rx_to_tx, 99.0));
    }
    return status;
}
