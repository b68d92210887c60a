/*
 * gear_fw: the gear firmware as a Linux process on SocketCAN (the SIL target).
 *
 *   gear_fw_float|gear_fw_fixed --iface vcan0 [--mode realtime|lockstep] [--cycles N]
 *       [--duration-s S] [--stats PATH] [--period-us 10000] [--prio 80] [--no-rt]
 *       [--phase-lead-us 500 | --no-phase-lock] [--stale-ms 100] [--idle-timeout-s 30] [--quiet]
 *       [--gpc-d N] [--gpc-lambda L] [--gpc-x-gain G] [--smc-k K] [--smc-phi P]
 *
 * The tuning options change gear_ctrl_default_cfg() before gear_app_init, which checks the ranges
 * (a value out of range: a message and exit 3, nothing sent).
 * The numeric build is the binary (float or fixed, linked to gear_app_float / gear_app_fixed); the
 * controller (OFF, GPC, SMC) is selected at run time by the host's GearCommand frames, as on the
 * microcontroller (gear_app.h: the firmware starts OFF and sends the safe torque 0 until then).
 *
 * realtime: the standard real-time pattern. SCHED_FIFO (a message and SCHED_OTHER where not
 *   permitted), mlockall(MCL_CURRENT | MCL_FUTURE), a prefaulted stack, and clock_nanosleep with
 *   TIMER_ABSTIME on CLOCK_MONOTONIC every period: drain the socket (non-blocking), run
 *   gear_app_tick, send the torque (and the status) frame. Wake latency (actual minus requested
 *   wake time), step time and deadline misses (a step that ends after its next release) are
 *   accounted and fed to the status frame (gear_app_note_timing). Phase lock (default on): the
 *   release time is steered so that the tick falls phase-lead-us after the plant's state frame
 *   arrives (its kernel timestamp), which keeps the state-to-torque latency small without
 *   giving up the periodic loop; --no-phase-lock gives a free-running tick.
 * lockstep: one tick per received state frame, as fast as the bus allows; the application's clock
 *   advances one period per tick (virtual time, deterministic). When no frame comes within
 *   --stale-ms, a stale tick runs (so a lost plant is detected and the torque goes to 0 as in real
 *   time); after --idle-timeout-s of silence the process ends (exit 5). Per step: one recvmsg, one
 *   write, one clock read (rx_to_tx_us; step_time_us stays empty in this mode).
 *
 * Ends after --cycles ticks or --duration-s, or on SIGINT/SIGTERM (exit 0 in all three). Writes
 * the statistics JSON (--stats) at every exit, also after a failure. Exit status: 0 done, 2 bad
 * usage, 3 set-up failed (no CAN, no interface, app init), 4 the bus failed mid-run (interface
 * down, socket error), 5 the plant was silent for --idle-timeout-s (lockstep).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <inttypes.h>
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

#include "fw_socketcan.h"
#include "fw_stats.h"
#include "gear_app.h"

#if GEAR_FIXED_POINT
#define FW_BUILD_NAME "fixed"
#else
#define FW_BUILD_NAME "float"
#endif

#define FW_EXIT_OK 0
#define FW_EXIT_USAGE 2
#define FW_EXIT_SETUP 3
#define FW_EXIT_BUS 4
#define FW_EXIT_SILENT 5

#define FW_PREFAULT_STACK_BYTES (64u * 1024u)

typedef enum { FW_MODE_REALTIME = 0, FW_MODE_LOCKSTEP = 1 } fw_mode_t;

typedef struct {
    const char *iface;
    fw_mode_t mode;
    uint64_t cycles;      /* 0: no limit */
    double duration_s;    /* 0: no limit */
    const char *stats_path;
    uint32_t period_us;
    int prio;
    bool rt;
    bool phase_lock;
    uint32_t phase_lead_us;
    uint32_t stale_ms;
    double idle_timeout_s; /* 0: wait forever */
    bool quiet;
    gear_app_cfg_t app; /* gear_app_default_cfg() with the --gpc-* / --smc-* overrides */
} fw_opts_t;

typedef struct {
    fw_hist_t wake_latency; /* realtime: actual - requested wake time */
    fw_hist_t step_time;    /* wake (or frame received) to torque frame written */
    fw_hist_t rx_to_tx;     /* kernel RX timestamp of the state frame used to torque written */
    uint64_t ticks;
    uint64_t stale_ticks;
    uint64_t state_rx;
    uint64_t command_rx;
    uint64_t other_rx;
    uint64_t rejected_rx;
    uint32_t dropped_rx;
    uint64_t torque_tx;
    uint64_t status_tx;
    uint64_t tx_errors;
    uint64_t deadline_misses;
    uint64_t overruns; /* periods skipped because a step ran past them */
    const char *sched_policy;
    bool mlocked;
    const char *exit_reason;
    int exit_status;
    double wall_s;
} fw_run_t;

/* Large (histograms) and shared with the signal-free exit path: static, locked by mlockall. */
static fw_run_t g_run;
static gear_app_t g_app;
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

static void write_hist(FILE *f, const char *name, const fw_hist_t *h, const char *sep)
{
    fprintf(f, "  \"%s\": ", name);
    fw_hist_write_json(h, f);
    fprintf(f, "%s\n", sep);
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
    fprintf(f, "  \"period_us\": %" PRIu32 ", \"phase_lock\": %s, \"phase_lead_us\": %" PRIu32 ",\n", o->period_us,
            (o->mode == FW_MODE_REALTIME && o->phase_lock) ? "true" : "false", o->phase_lead_us);
    fprintf(f,
            "  \"ticks\": %" PRIu64 ", \"stale_ticks\": %" PRIu64 ", \"state_rx\": %" PRIu64 ", \"command_rx\": %" PRIu64
            ", \"other_rx\": %" PRIu64 ", \"rejected_rx\": %" PRIu64 ", \"dropped_rx\": %" PRIu32 ",\n",
            r->ticks, r->stale_ticks, r->state_rx, r->command_rx, r->other_rx, r->rejected_rx, r->dropped_rx);
    fprintf(f,
            "  \"torque_tx\": %" PRIu64 ", \"status_tx\": %" PRIu64 ", \"tx_errors\": %" PRIu64
            ", \"deadline_misses\": %" PRIu64 ", \"overruns\": %" PRIu64 ",\n",
            r->torque_tx, r->status_tx, r->tx_errors, r->deadline_misses, r->overruns);
    fprintf(f,
            "  \"app\": {\"ticks\": %" PRIu32 ", \"mode\": %d, \"u_raw\": %" PRId32 ", \"state_supervision\": %d, "
            "\"command_supervision\": %d, \"state_accepted\": %" PRIu32 ", \"state_timeouts\": %" PRIu32
            ", \"state_overruns\": %" PRIu32 ", \"controller_faults\": %" PRIu32 ", \"unknown_id_frames\": %" PRIu32
            ", \"worst_step_time_us\": %" PRIu32 ", \"deadline_misses\": %" PRIu32 "},\n",
            app->ticks, (int)app->mode, app->u_raw, (int)app->state_sup.state, (int)app->cmd_sup.state,
            app->state_sup.accepted, app->state_sup.count[GEAR_REJ_TIMEOUT], app->state_overruns,
            app->controller_faults, app->unknown_id_frames, app->worst_step_time_us, app->deadline_misses);
    write_hist(f, "wake_latency_us", &r->wake_latency, ",");
    write_hist(f, "step_time_us", &r->step_time, ",");
    write_hist(f, "rx_to_tx_us", &r->rx_to_tx, "");
    fprintf(f, "}\n");
    if (fclose(f) != 0 || rename(tmp, o->stats_path) != 0) {
        fprintf(stderr, "gear_fw: cannot write %s: %s\n", o->stats_path, strerror(errno));
        return -1;
    }
    return 0;
}

/* Hands one received frame to the application and counts it. Returns true for a state frame. */
static bool deliver(fw_run_t *r, gear_app_t *app, const fw_frame_t *fr, uint64_t now_us)
{
    int rc = gear_app_on_frame(app, fr->id, fr->data, fr->dlc, now_us);
    if (rc < 0) {
        r->rejected_rx++;
    }
    if (fr->id == GEAR_CAN_ID_PLANT_STATE) {
        r->state_rx++;
        return true;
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
    fw_frame_t fr = {.id = out->torque.id, .dlc = out->torque.dlc, .rx_realtime_ns = 0};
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

static int run_realtime(int fd, const fw_opts_t *o, fw_run_t *r, gear_app_t *app)
{
    const int64_t period_ns = (int64_t)o->period_us * 1000;
    const int64_t start_ns = clock_ns(CLOCK_MONOTONIC);
    int64_t next_ns = start_ns + period_ns;
    while (g_stop_signal == 0) {
        struct timespec next_ts = ns_to_ts(next_ns);
        int sr = clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next_ts, NULL);
        if (sr == EINTR) {
            continue;
        }
        const int64_t wake_ns = clock_ns(CLOCK_MONOTONIC);
        const int64_t wake_real_ns = clock_ns(CLOCK_REALTIME);
        fw_hist_add(&r->wake_latency, wake_ns - next_ns);

        int64_t newest_state_rx_real = 0;
        fw_frame_t fr;
        for (;;) {
            int rc = fw_can_recv(fd, &fr, false, &r->dropped_rx);
            if (rc == FW_CAN_RX_NONE || rc == FW_CAN_RX_INTERRUPTED) {
                break;
            }
            if (rc == FW_CAN_RX_ERROR) {
                return bus_failure(r, o, errno, "receive");
            }
            int64_t rx_mono = fr.rx_realtime_ns != 0 ? fr.rx_realtime_ns - (wake_real_ns - wake_ns) : wake_ns;
            if (deliver(r, app, &fr, (uint64_t)rx_mono / 1000u)) {
                newest_state_rx_real = fr.rx_realtime_ns;
            }
        }
        gear_app_out_t out;
        if (gear_app_tick(app, (uint64_t)wake_ns / 1000u, &out) < 0) {
            r->exit_reason = "gear_app_tick refused its arguments";
            return FW_EXIT_SETUP;
        }
        r->ticks++;
        if (newest_state_rx_real == 0) {
            r->stale_ticks++;
        }
        int sent = send_out(fd, r, &out);
        if (sent != 0) {
            return bus_failure(r, o, -sent, "send");
        }
        const int64_t done_ns = clock_ns(CLOCK_MONOTONIC);
        const bool missed = done_ns > next_ns + period_ns;
        r->deadline_misses += missed ? 1u : 0u;
        fw_hist_add(&r->step_time, done_ns - wake_ns);
        gear_app_note_timing(app, (uint32_t)((done_ns - wake_ns) / 1000), missed);

        int64_t adjust_ns = 0;
        if (newest_state_rx_real != 0) {
            const int64_t done_real = wake_real_ns + (done_ns - wake_ns);
            fw_hist_add(&r->rx_to_tx, done_real - newest_state_rx_real);
            if (o->phase_lock) {
                /* age of the state frame at the tick; steer it towards the lead, a quarter per period,
                 * at most 5 % of a period, so the loop stays periodic and the figures stay honest */
                const int64_t age_ns = wake_real_ns - newest_state_rx_real;
                adjust_ns = -(age_ns - (int64_t)o->phase_lead_us * 1000) / 4;
                const int64_t cap = period_ns / 20;
                adjust_ns = adjust_ns > cap ? cap : (adjust_ns < -cap ? -cap : adjust_ns);
            }
        }
        next_ns += period_ns + adjust_ns;
        while (next_ns <= done_ns) {
            next_ns += period_ns;
            r->overruns++;
        }
        if (limits_reached(o, r, start_ns, done_ns)) {
            r->exit_reason = o->cycles > 0u && r->ticks >= o->cycles ? "cycles done" : "duration done";
            return FW_EXIT_OK;
        }
    }
    return FW_EXIT_OK;
}

/* The lean path: per step one blocking recvmsg, one write and one clock read (the state-to-torque
 * latency against the frame's kernel timestamp; it is also the step time given to the status
 * frame). Silence is counted in receive timeouts, without reading a clock. */
static int run_lockstep(int fd, const fw_opts_t *o, fw_run_t *r, gear_app_t *app)
{
    const int64_t start_ns = clock_ns(CLOCK_MONOTONIC);
    uint64_t vclock_us = 0;
    uint64_t silent_ms = 0;
    if (fw_can_set_rx_timeout(fd, o->stale_ms) != 0) {
        return bus_failure(r, o, errno, "SO_RCVTIMEO");
    }
    while (g_stop_signal == 0) {
        fw_frame_t fr;
        int rc = fw_can_recv(fd, &fr, true, &r->dropped_rx);
        if (rc == FW_CAN_RX_INTERRUPTED) {
            continue;
        }
        if (rc == FW_CAN_RX_ERROR) {
            return bus_failure(r, o, errno, "receive");
        }
        bool is_state = false;
        if (rc == FW_CAN_RX_FRAME) {
            silent_ms = 0;
            is_state = deliver(r, app, &fr, vclock_us);
            if (!is_state) {
                continue;
            }
        } else {
            silent_ms += o->stale_ms;
            if (o->idle_timeout_s > 0.0 && (double)silent_ms / 1000.0 >= o->idle_timeout_s) {
                static char reason[96];
                snprintf(reason, sizeof reason, "no frame from the plant for %.1f s", o->idle_timeout_s);
                fprintf(stderr, "gear_fw: %s on %s; stopping\n", reason, o->iface);
                r->exit_reason = reason;
                return FW_EXIT_SILENT;
            }
        }
        vclock_us += o->period_us;
        gear_app_out_t out;
        if (gear_app_tick(app, vclock_us, &out) < 0) {
            r->exit_reason = "gear_app_tick refused its arguments";
            return FW_EXIT_SETUP;
        }
        r->ticks++;
        r->stale_ticks += is_state ? 0u : 1u;
        int sent = send_out(fd, r, &out);
        if (sent != 0) {
            return bus_failure(r, o, -sent, "send");
        }
        if (is_state && fr.rx_realtime_ns != 0) {
            const int64_t latency_ns = clock_ns(CLOCK_REALTIME) - fr.rx_realtime_ns;
            fw_hist_add(&r->rx_to_tx, latency_ns);
            gear_app_note_timing(app, (uint32_t)(latency_ns > 0 ? latency_ns / 1000 : 0), false);
        }
        if (o->cycles > 0u && r->ticks >= o->cycles) {
            r->exit_reason = "cycles done";
            return FW_EXIT_OK;
        }
        if (o->duration_s > 0.0 && limits_reached(o, r, start_ns, clock_ns(CLOCK_MONOTONIC))) {
            r->exit_reason = "duration done";
            return FW_EXIT_OK;
        }
    }
    return FW_EXIT_OK;
}

static bool parse_u64(const char *s, uint64_t max, uint64_t *out)
{
    char *end = NULL;
    errno = 0;
    unsigned long long v = strtoull(s, &end, 10);
    if (errno != 0 || end == s || *end != '\0' || s[0] == '-' || v > max) {
        return false;
    }
    *out = (uint64_t)v;
    return true;
}

static bool parse_double(const char *s, double *out)
{
    char *end = NULL;
    errno = 0;
    double v = strtod(s, &end);
    if (errno != 0 || end == s || *end != '\0' || !(v >= 0.0) || v > 1e9) {
        return false;
    }
    *out = v;
    return true;
}

static int usage(const char *prog)
{
    fprintf(stderr,
            "usage: %s --iface IF [--mode realtime|lockstep] [--cycles N] [--duration-s S] [--stats PATH]\n"
            "       [--period-us US] [--prio P] [--no-rt] [--phase-lead-us US | --no-phase-lock]\n"
            "       [--stale-ms MS] [--idle-timeout-s S] [--quiet]\n"
            "       [--gpc-d N] [--gpc-lambda L] [--gpc-x-gain G] [--smc-k K] [--smc-phi P]\n"
            "controller tuning: defaults of gear_ctrl_default_cfg(); ranges are checked by gear_ctrl_init\n",
            prog);
    return FW_EXIT_USAGE;
}

/* Returns 0, or FW_EXIT_USAGE after a message naming the bad argument. */
static int parse_args(int argc, char **argv, fw_opts_t *o)
{
    *o = (fw_opts_t){.iface = NULL, .mode = FW_MODE_REALTIME, .period_us = 10000u, .prio = 80, .rt = true,
                     .phase_lock = true, .phase_lead_us = 500u, .stale_ms = 100u, .idle_timeout_s = 30.0};
    gear_app_default_cfg(&o->app);
    gear_gpc_cfg_t *gpc = &o->app.ctrl.gpc;
    gear_smc_cfg_t *smc = &o->app.ctrl.smc;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        uint64_t n = 0;
        bool ok = true;
        bool takes_value = true;
        if (strcmp(a, "--no-rt") == 0) {
            o->rt = false;
            takes_value = false;
        } else if (strcmp(a, "--no-phase-lock") == 0) {
            o->phase_lock = false;
            takes_value = false;
        } else if (strcmp(a, "--quiet") == 0) {
            o->quiet = true;
            takes_value = false;
        } else if (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0) {
            usage(argv[0]);
            exit(0);
        } else if (v == NULL) {
            ok = false;
        } else if (strcmp(a, "--iface") == 0) {
            o->iface = v;
        } else if (strcmp(a, "--mode") == 0) {
            ok = strcmp(v, "realtime") == 0 || strcmp(v, "lockstep") == 0;
            o->mode = strcmp(v, "lockstep") == 0 ? FW_MODE_LOCKSTEP : FW_MODE_REALTIME;
        } else if (strcmp(a, "--cycles") == 0) {
            ok = parse_u64(v, UINT64_MAX, &o->cycles);
        } else if (strcmp(a, "--duration-s") == 0) {
            ok = parse_double(v, &o->duration_s);
        } else if (strcmp(a, "--stats") == 0) {
            o->stats_path = v;
        } else if (strcmp(a, "--period-us") == 0) {
            ok = parse_u64(v, 1000000u, &n) && n >= 100u;
            o->period_us = (uint32_t)n;
        } else if (strcmp(a, "--prio") == 0) {
            ok = parse_u64(v, 99u, &n) && n >= 1u;
            o->prio = (int)n;
        } else if (strcmp(a, "--phase-lead-us") == 0) {
            ok = parse_u64(v, 1000000u, &n);
            o->phase_lead_us = (uint32_t)n;
        } else if (strcmp(a, "--stale-ms") == 0) {
            ok = parse_u64(v, 60000u, &n) && n >= 1u;
            o->stale_ms = (uint32_t)n;
        } else if (strcmp(a, "--idle-timeout-s") == 0) {
            ok = parse_double(v, &o->idle_timeout_s);
        } else if (strcmp(a, "--gpc-d") == 0) {
            ok = parse_u64(v, 255u, &n);
            gpc->d = (uint8_t)n;
            gpc->n1 = 0u; /* N1 = d + 1: cost the predictions the input can reach */
        } else if (strcmp(a, "--gpc-lambda") == 0) {
            ok = parse_double(v, &gpc->lambda);
        } else if (strcmp(a, "--gpc-x-gain") == 0) {
            ok = parse_double(v, &gpc->x_gain);
        } else if (strcmp(a, "--smc-k") == 0) {
            ok = parse_double(v, &smc->k);
        } else if (strcmp(a, "--smc-phi") == 0) {
            ok = parse_double(v, &smc->phi);
        } else {
            ok = false;
        }
        if (!ok) {
            fprintf(stderr, "%s: bad or incomplete argument: %s%s%s\n", argv[0], a, v != NULL && takes_value ? " " : "",
                    v != NULL && takes_value ? v : "");
            return usage(argv[0]);
        }
        i += takes_value ? 1 : 0;
    }
    if (o->iface == NULL) {
        fprintf(stderr, "%s: --iface is required (e.g. --iface vcan0)\n", argv[0]);
        return usage(argv[0]);
    }
    return 0;
}

int main(int argc, char **argv)
{
    fw_opts_t o;
    int status = parse_args(argc, argv, &o);
    if (status != 0) {
        return status;
    }
    fw_run_t *r = &g_run;
    fw_hist_reset(&r->wake_latency);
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
        fprintf(stderr,
                "gear_fw: the configuration was refused by gear_app_init (%d): a --gpc-* / --smc-* value is "
                "out of range (see firmware/core/gear_gpc.h, gear_smc.h)\n",
                rc);
        r->exit_reason = "gear_app_init failed";
        r->exit_status = FW_EXIT_SETUP;
        write_stats(&o, r, &g_app);
        return FW_EXIT_SETUP;
    }
    int fd = fw_can_open(o.iface);
    if (fd < 0) {
        r->exit_reason = "cannot open the CAN interface";
        r->exit_status = FW_EXIT_SETUP;
        write_stats(&o, r, &g_app);
        return FW_EXIT_SETUP;
    }
    setup_realtime(&o, r);
    if (!o.quiet) {
        fprintf(stderr, "gear_fw (%s): %s on %s, period %" PRIu32 " us, %s%s\n", FW_BUILD_NAME,
                o.mode == FW_MODE_LOCKSTEP ? "lock-step" : "real time", o.iface, o.period_us, r->sched_policy,
                r->mlocked ? ", memory locked" : "");
    }
    const int64_t t0 = clock_ns(CLOCK_MONOTONIC);
    status = o.mode == FW_MODE_LOCKSTEP ? run_lockstep(fd, &o, r, &g_app) : run_realtime(fd, &o, r, &g_app);
    r->wall_s = (double)(clock_ns(CLOCK_MONOTONIC) - t0) / 1e9;
    close(fd);
    if (r->exit_reason == NULL) {
        r->exit_reason = g_stop_signal == SIGINT ? "SIGINT" : (g_stop_signal == SIGTERM ? "SIGTERM" : "stopped");
    }
    r->exit_status = status;
    if (write_stats(&o, r, &g_app) != 0 && status == FW_EXIT_OK) {
        status = FW_EXIT_SETUP;
    }
    if (!o.quiet) {
        fprintf(stderr,
                "gear_fw: %s after %" PRIu64 " ticks (%" PRIu64 " state frames, %" PRIu64 " torque frames, %" PRIu64
                " deadline misses); wake latency p99 %.0f us, state-to-torque p99 %.0f us\n",
                r->exit_reason, r->ticks, r->state_rx, r->torque_tx, r->deadline_misses,
                fw_hist_percentile_us(&r->wake_latency, 99.0), fw_hist_percentile_us(&r->rx_to_tx, 99.0));
    }
    return status;
}
