/* fw_opts: see fw_opts.h. */
#define _GNU_SOURCE
#include "fw_opts.h"
#include "gear_app_opts.h"

#include <errno.h>
#include <getopt.h>
#include <inttypes.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* The tuning options (--gpc-* / --smc-*) are firmware/app/gear_app_opts.h's table, shared with the
 * PIL image: getopt_long knows them as OPT_TUNING + their index there. */
typedef enum {
    OPT_IFACE = 256,
    OPT_MODE,
    OPT_CYCLES,
    OPT_DURATION_S,
    OPT_STATS,
    OPT_PERIOD_US,
    OPT_PRIO,
    OPT_NO_RT,
    OPT_NO_PHASE_LOCK,
    OPT_DEADLINE_MARGIN_US,
    OPT_RX_BUDGET,
    OPT_STALE_MS,
    OPT_IDLE_TIMEOUT_S,
    OPT_QUIET,
    OPT_PHASE_LEAD_US, /* removed: a clear error */
    OPT_TUNING,        /* .. OPT_TUNING + GEAR_APP_OPT_COUNT - 1: gear_app_opt_table */
    OPT_HELP = 'h'
} opt_id_t;

typedef enum { KIND_FLAG, KIND_UINT, KIND_REAL, KIND_TEXT, KIND_CHOICE } opt_kind_t;

typedef struct {
    const char *name;
    opt_id_t id;
    opt_kind_t kind;
    const char *metavar;
    double min; /* KIND_UINT, KIND_REAL: the allowed range, inclusive */
    double max;
    const char *help;
} opt_spec_t;

static const opt_spec_t SPECS[] = {
    {"iface", OPT_IFACE, KIND_TEXT, "IF", 0, 0, "CAN interface (required), e.g. vcan0"},
    {"mode", OPT_MODE, KIND_CHOICE, "realtime|lockstep", 0, 0,
     "realtime: 100 Hz real-time loop; lockstep: one tick per SilTick frame, virtual time"},
    {"cycles", OPT_CYCLES, KIND_UINT, "N", 0, 1.8e19, "stop after N ticks (0: no limit)"},
    {"duration-s", OPT_DURATION_S, KIND_REAL, "S", 0, 1e9, "stop after S seconds (0: no limit)"},
    {"stats", OPT_STATS, KIND_TEXT, "PATH", 0, 0, "statistics JSON, written at every exit"},
    {"period-us", OPT_PERIOD_US, KIND_UINT, "US", 100, 1000000, "control period"},
    {"prio", OPT_PRIO, KIND_UINT, "P", 1, 99, "SCHED_FIFO priority in real time"},
    {"no-rt", OPT_NO_RT, KIND_FLAG, NULL, 0, 0, "no SCHED_FIFO, no mlockall"},
    {"no-phase-lock", OPT_NO_PHASE_LOCK, KIND_FLAG, NULL, 0, 0,
     "real time: a free-running periodic tick instead of the tick on the state frame's arrival"},
    {"deadline-margin-us", OPT_DEADLINE_MARGIN_US, KIND_UINT, "US", 100, 1000000,
     "real time: a stale tick runs this long after the expected arrival of a state frame that did not "
     "come (below --period-us)"},
    {"rx-budget", OPT_RX_BUDGET, KIND_UINT, "N", 1, 4096,
     "real time: frames read at most between two ticks (a flood cannot starve the step)"},
    {"stale-ms", OPT_STALE_MS, KIND_UINT, "MS", 1, 60000, "lock-step: look at the idle timeout every MS"},
    {"idle-timeout-s", OPT_IDLE_TIMEOUT_S, KIND_REAL, "S", 0, 1e9,
     "lock-step: end (exit 5) after S seconds without a frame (0: wait forever)"},
    {"quiet", OPT_QUIET, KIND_FLAG, NULL, 0, 0, "no start and end lines on stderr"},
    {"phase-lead-us", OPT_PHASE_LEAD_US, KIND_UINT, "US", 0, 0, NULL},
    {"help", OPT_HELP, KIND_FLAG, NULL, 0, 0, "this text"},
};
#define N_SPECS (sizeof SPECS / sizeof SPECS[0])

void fw_opts_default(fw_opts_t *o)
{
    memset(o, 0, sizeof *o);
    o->mode = FW_MODE_REALTIME;
    o->period_us = 10000u;
    o->prio = 80;
    o->rt = true;
    o->trigger = FW_TRIGGER_FRAME;
    o->deadline_margin_us = 0u; /* resolved to 0.8 x period_us after parsing */
    /* 64 frames per tick: more than a saturated 500 kbit/s bus carries in a period (8-byte frames
     * of at least 111 + 3 bits: at most 4386 frames/s, 44 per 10 ms), so on a real bus every frame
     * is read; only a virtual bus (vcan, 90 000 frames/s under cangen in the guest) exceeds it. */
    o->rx_budget = 64u;
    o->stale_ms = 100u;
    o->idle_timeout_s = 30.0;
    gear_app_default_cfg(&o->app);
}

/* The current value of an option as text (for --help: the defaults). */
static void value_text(const fw_opts_t *o, opt_id_t id, char *buf, size_t n)
{
    switch (id) {
    case OPT_STATS:
        snprintf(buf, n, "none");
        break;
    case OPT_MODE:
        snprintf(buf, n, "%s", o->mode == FW_MODE_LOCKSTEP ? "lockstep" : "realtime");
        break;
    case OPT_CYCLES:
        snprintf(buf, n, "%" PRIu64, o->cycles);
        break;
    case OPT_DURATION_S:
        snprintf(buf, n, "%g", o->duration_s);
        break;
    case OPT_PERIOD_US:
        snprintf(buf, n, "%" PRIu32, o->period_us);
        break;
    case OPT_PRIO:
        snprintf(buf, n, "%d", o->prio);
        break;
    case OPT_DEADLINE_MARGIN_US:
        snprintf(buf, n, "0.8 x --period-us (%" PRIu32 ")", o->period_us / 5u * 4u);
        break;
    case OPT_RX_BUDGET:
        snprintf(buf, n, "%" PRIu32, o->rx_budget);
        break;
    case OPT_STALE_MS:
        snprintf(buf, n, "%" PRIu32, o->stale_ms);
        break;
    case OPT_IDLE_TIMEOUT_S:
        snprintf(buf, n, "%g", o->idle_timeout_s);
        break;
    case OPT_IFACE:
    case OPT_NO_RT:
    case OPT_NO_PHASE_LOCK:
    case OPT_QUIET:
    case OPT_PHASE_LEAD_US:
    case OPT_TUNING:
    case OPT_HELP:
    default:
        buf[0] = '\0';
        break;
    }
}

static void help_line(FILE *out, const char *name, const char *metavar, const char *help, bool ranged, double min,
                      double max, const char *value)
{
    char head[64];
    snprintf(head, sizeof head, "--%s%s%s", name, metavar != NULL ? " " : "", metavar != NULL ? metavar : "");
    fprintf(out, "  %-26s %s", head, help);
    if (ranged) {
        fprintf(out, "; range [%g, %g]", min, max);
    }
    if (value[0] != '\0') {
        fprintf(out, "; default %s", value);
    }
    fprintf(out, "\n");
}

void fw_opts_help(const char *prog, FILE *out)
{
    fw_opts_t d;
    fw_opts_default(&d);
    fprintf(out, "usage: %s --iface IF [options]\n\n", prog);
    fprintf(out, "The gear firmware as a Linux SocketCAN process (see firmware/port/linux/gear_fw.c).\n\n");
    for (size_t i = 0; i < N_SPECS; i++) {
        const opt_spec_t *s = &SPECS[i];
        char value[48];
        if (s->id == OPT_HELP) { /* the tuning options before --help */
            for (size_t t = 0; t < GEAR_APP_OPT_COUNT; t++) {
                const gear_app_opt_t *a = &gear_app_opt_table[t];
                const double v = gear_app_opt_get(&d.app, a);
                if (a->kind == GEAR_APP_OPT_UINT) {
                    snprintf(value, sizeof value, "%u", (unsigned)v);
                } else {
                    snprintf(value, sizeof value, "%g", v);
                }
                help_line(out, a->name, a->metavar, a->help, true, a->min, a->max, value);
            }
        }
        if (s->help == NULL) {
            continue; /* removed options are not listed */
        }
        value_text(&d, s->id, value, sizeof value);
        help_line(out, s->name, s->metavar, s->help, s->kind == KIND_UINT || s->kind == KIND_REAL, s->min, s->max,
                  value);
    }
    fprintf(out, "\nExit status: 0 done, 2 bad usage, 3 set-up failed, 4 the bus failed, 5 the plant was silent.\n");
}

static const opt_spec_t *spec_of(int id)
{
    for (size_t i = 0; i < N_SPECS; i++) {
        if ((int)SPECS[i].id == id) {
            return &SPECS[i];
        }
    }
    return NULL;
}

static const gear_app_opt_t *tuning_of(int id)
{
    if (id < OPT_TUNING || id >= OPT_TUNING + (int)GEAR_APP_OPT_COUNT) {
        return NULL;
    }
    return &gear_app_opt_table[id - OPT_TUNING];
}

static int range_error(FILE *err, const char *prog, const char *name, bool integer, double min, double max,
                       const char *v)
{
    fprintf(err, "%s: --%s %s: not %s in [%g, %g]\n", prog, name, v, integer ? "an integer" : "a number", min, max);
    fprintf(err, "(%s --help lists every option with its range and default)\n", prog);
    return FW_EXIT_USAGE;
}

/* strtoull / strtod with the whole string consumed and the value inside the spec's range. */
static bool parse_uint(const char *v, const opt_spec_t *s, uint64_t *out)
{
    char *end = NULL;
    errno = 0;
    unsigned long long n = strtoull(v, &end, 10);
    if (errno != 0 || end == v || *end != '\0' || v[0] == '-' || v[0] == '+' || (double)n < s->min ||
        (double)n > s->max) {
        return false;
    }
    *out = (uint64_t)n;
    return true;
}

static bool parse_real(const char *v, const opt_spec_t *s, double *out)
{
    char *end = NULL;
    errno = 0;
    double x = strtod(v, &end);
    if (errno != 0 || end == v || *end != '\0' || !isfinite(x) || !(x >= s->min) || !(x <= s->max)) {
        return false;
    }
    *out = x;
    return true;
}

int fw_opts_parse(int argc, char **argv, fw_opts_t *o, FILE *out, FILE *err)
{
    static struct option longopts[N_SPECS + GEAR_APP_OPT_COUNT + 1u];
    for (size_t i = 0; i < N_SPECS; i++) {
        longopts[i] = (struct option){SPECS[i].name, SPECS[i].kind == KIND_FLAG ? no_argument : required_argument,
                                      NULL, (int)SPECS[i].id};
    }
    for (size_t i = 0; i < GEAR_APP_OPT_COUNT; i++) {
        longopts[N_SPECS + i] = (struct option){gear_app_opt_table[i].name, required_argument, NULL, OPT_TUNING + (int)i};
    }
    longopts[N_SPECS + GEAR_APP_OPT_COUNT] = (struct option){NULL, 0, NULL, 0};
    const char *prog = argv[0];
    fw_opts_default(o);
    opterr = 0; /* our own messages, with the range */
    optind = 1;
    int c;
    while ((c = getopt_long(argc, argv, "h", longopts, NULL)) != -1) {
        const gear_app_opt_t *t = tuning_of(c);
        if (t != NULL) {
            if (gear_app_opt_set(&o->app, t, optarg) != 0) {
                return range_error(err, prog, t->name, t->kind == GEAR_APP_OPT_UINT, t->min, t->max, optarg);
            }
            continue;
        }
        const opt_spec_t *s = spec_of(c);
        if (c == '?' || c == ':' || s == NULL) {
            const char *bad = (optind > 0 && optind <= argc) ? argv[optind - 1] : "?";
            if (optopt != 0 && (spec_of(optopt) != NULL || tuning_of(optopt) != NULL)) {
                fprintf(err, "%s: --%s needs a value\n", prog,
                        spec_of(optopt) != NULL ? spec_of(optopt)->name : tuning_of(optopt)->name);
            } else {
                fprintf(err, "%s: unknown option %s\n", prog, bad);
            }
            fprintf(err, "(%s --help lists every option with its range and default)\n", prog);
            return FW_EXIT_USAGE;
        }
        const char *v = optarg;
        uint64_t n = 0;
        double x = 0.0;
        if ((s->kind == KIND_UINT && s->id != OPT_PHASE_LEAD_US && !parse_uint(v, s, &n)) ||
            (s->kind == KIND_REAL && !parse_real(v, s, &x))) {
            return range_error(err, prog, s->name, s->kind == KIND_UINT, s->min, s->max, v);
        }
        switch (s->id) {
        case OPT_HELP:
            fw_opts_help(prog, out);
            return -1;
        case OPT_IFACE:
            o->iface = v;
            break;
        case OPT_STATS:
            o->stats_path = v;
            break;
        case OPT_MODE:
            if (strcmp(v, "realtime") == 0) {
                o->mode = FW_MODE_REALTIME;
            } else if (strcmp(v, "lockstep") == 0) {
                o->mode = FW_MODE_LOCKSTEP;
            } else {
                fprintf(err, "%s: --mode %s: allowed values are realtime and lockstep\n", prog, v);
                return FW_EXIT_USAGE;
            }
            break;
        case OPT_CYCLES:
            o->cycles = n;
            break;
        case OPT_DURATION_S:
            o->duration_s = x;
            break;
        case OPT_PERIOD_US:
            o->period_us = (uint32_t)n;
            break;
        case OPT_PRIO:
            o->prio = (int)n;
            break;
        case OPT_NO_RT:
            o->rt = false;
            break;
        case OPT_NO_PHASE_LOCK:
            o->trigger = FW_TRIGGER_PERIODIC;
            break;
        case OPT_DEADLINE_MARGIN_US:
            o->deadline_margin_us = (uint32_t)n;
            break;
        case OPT_RX_BUDGET:
            o->rx_budget = (uint32_t)n;
            break;
        case OPT_STALE_MS:
            o->stale_ms = (uint32_t)n;
            break;
        case OPT_IDLE_TIMEOUT_S:
            o->idle_timeout_s = x;
            break;
        case OPT_QUIET:
            o->quiet = true;
            break;
        case OPT_PHASE_LEAD_US:
            fprintf(err,
                    "%s: --phase-lead-us was removed: the real-time tick now runs on the state frame's arrival, "
                    "with a stale tick --deadline-margin-us after its expected arrival\n",
                    prog);
            return FW_EXIT_USAGE;
        case OPT_TUNING: /* handled above */
        default:
            return FW_EXIT_USAGE;
        }
    }
    if (optind < argc) {
        fprintf(err, "%s: unexpected argument %s (every option is --name VALUE)\n", prog, argv[optind]);
        return FW_EXIT_USAGE;
    }
    if (o->iface == NULL) {
        fprintf(err, "%s: --iface is required (e.g. --iface vcan0)\n", prog);
        return FW_EXIT_USAGE;
    }
    if (o->deadline_margin_us == 0u) {
        o->deadline_margin_us = o->period_us / 5u * 4u;
    }
    if (o->deadline_margin_us >= o->period_us) {
        fprintf(err, "%s: --deadline-margin-us %" PRIu32 ": must be below --period-us (%" PRIu32 ")\n", prog,
                o->deadline_margin_us, o->period_us);
        return FW_EXIT_USAGE;
    }
    return FW_EXIT_OK;
}
