/*
 * fw_opts: the command line of gear_fw (getopt_long), with one table of options that gives the
 * parser, the ranges and the --help text (each option's default is printed from the code's default
 * configuration, not retyped).
 *
 * Every error names the option, the value and the allowed range and is reported before anything is
 * opened (exit status FW_EXIT_USAGE = 2 for the caller). No allocation; the strings in fw_opts_t
 * point into argv.
 */
#ifndef FW_OPTS_H
#define FW_OPTS_H

#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>

#include "gear_app.h"

#define FW_EXIT_OK 0
#define FW_EXIT_USAGE 2
#define FW_EXIT_SETUP 3
#define FW_EXIT_BUS 4
#define FW_EXIT_SILENT 5

typedef enum { FW_MODE_REALTIME = 0, FW_MODE_LOCKSTEP = 1 } fw_mode_t;

/* Real-time tick source: on the state frame's arrival with a deadline fallback (the default), or
 * a free-running periodic tick that only consumes the frames (--no-phase-lock). */
typedef enum { FW_TRIGGER_FRAME = 0, FW_TRIGGER_PERIODIC = 1 } fw_trigger_t;

typedef struct {
    const char *iface;
    fw_mode_t mode;
    uint64_t cycles;   /* 0: no limit */
    double duration_s; /* 0: no limit */
    const char *stats_path;
    uint32_t period_us;
    int prio;
    bool rt;
    fw_trigger_t trigger;
    uint32_t deadline_margin_us; /* fallback tick this long after the state frame's expected arrival */
    uint32_t rx_budget;          /* frames read at most between two ticks (real time) */
    uint32_t stale_ms;
    double idle_timeout_s; /* 0: wait forever */
    bool quiet;
    gear_app_cfg_t app; /* gear_app_default_cfg() with the --gpc-* / --smc-* overrides */
} fw_opts_t;

/* The defaults (no --iface; deadline_margin_us 0 = 0.8 x period_us, resolved by fw_opts_parse). */
void fw_opts_default(fw_opts_t *o);

/* Parses argv into *o (defaults first). Returns FW_EXIT_OK, FW_EXIT_USAGE after a message on err
 * naming the option and its allowed range, or -1 after --help was printed on out (the caller
 * exits 0). */
int fw_opts_parse(int argc, char **argv, fw_opts_t *o, FILE *out, FILE *err);

/* The --help text: every option with its range and its default. */
void fw_opts_help(const char *prog, FILE *out);

#endif /* FW_OPTS_H */
