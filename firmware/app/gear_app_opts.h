/*
 * gear_app_opts: the controller tuning options (--gpc-* / --smc-*) of every port that takes a tuning
 * at start: one table (name, kind, range, help) and one parse-and-apply, used by the Linux firmware
 * gear_fw (firmware/port/linux/fw_opts.c, through getopt_long) and by the PIL image
 * (firmware/port/cortexm/pil/gear_pil_main.c, from the semihosting command line). The STM32
 * application images take no options and do not link this module.
 *
 * An option's value is changed in a gear_app_cfg_t (from gear_app_default_cfg) before gear_app_init;
 * the table's ranges are the ones the core checks on each value alone (gear_gpc_init, gear_smc_init),
 * so a message can name the option. A value the core refuses given the others is found by
 * gear_app_init / gear_ctrl_cfg_check afterwards (gear_app_opts_apply does that for a caller that has
 * nothing else to check).
 *
 * Numbers: decimal text only ([+-]digits[.digits][(e|E)[+-]digits], the whole string), converted
 * exactly (the nearest double, ties to even: what strtod and Python's float() give, so the SIL, the
 * PIL and the host replay run bit-identical tunings). Why our own conversion: newlib's strtod
 * allocates (its big integers come from malloc) and the firmware has static memory only. A number of
 * magnitude below GEAR_APP_OPT_TINY or above GEAR_APP_OPT_HUGE (other than 0), or with more than
 * GEAR_APP_OPT_DIGITS_MAX significant digits, is refused as out of range: no option's range reaches
 * there (checked by the unit test). Hex floats, "inf", "nan" and blanks are refused.
 *
 * No allocation, no libc beyond <stdint.h>/<stddef.h>; not reentrant (cold start-up code only, not
 * for the 100 Hz path). Errors are negative codes.
 */
#ifndef GEAR_APP_OPTS_H
#define GEAR_APP_OPTS_H

#include <stddef.h>
#include <stdint.h>

#include "gear_app.h"

#ifdef __cplusplus
extern "C" {
#endif

#define GEAR_APP_OPT_EUNKNOWN 1 /* not a tuning option */
#define GEAR_APP_OPT_EVALUE 2   /* the option has no value */
#define GEAR_APP_OPT_ERANGE 3   /* not a number (integer) in the option's range */
#define GEAR_APP_OPT_ECONFIG 4  /* each value in range, but the core refuses them together */

#define GEAR_APP_OPT_TINY 1e-30
#define GEAR_APP_OPT_HUGE 1e30
#define GEAR_APP_OPT_DIGITS_MAX 40u

typedef enum { GEAR_APP_OPT_UINT = 0, GEAR_APP_OPT_REAL = 1 } gear_app_opt_kind_t;

typedef enum {
    GEAR_APP_OPT_GPC_D = 0,
    GEAR_APP_OPT_GPC_LAMBDA,
    GEAR_APP_OPT_GPC_X_GAIN,
    GEAR_APP_OPT_GPC_CONSTRAINED,
    GEAR_APP_OPT_GPC_U_MAX,
    GEAR_APP_OPT_GPC_DU_MAX,
    GEAR_APP_OPT_GPC_QP_ITER_MAX,
    GEAR_APP_OPT_SMC_K,
    GEAR_APP_OPT_SMC_PHI,
    GEAR_APP_OPT_COUNT
} gear_app_opt_id_t;

typedef struct {
    const char *name; /* without the leading "--", e.g. "gpc-lambda" */
    gear_app_opt_id_t id;
    gear_app_opt_kind_t kind;
    const char *metavar;
    double min; /* the allowed range, inclusive */
    double max;
    const char *help;
    size_t offset; /* the field in gear_app_cfg_t */
    uint8_t bytes; /* its size: 1 or 2 (an unsigned integer), 8 (a double) */
} gear_app_opt_t;

/* The table, in gear_fw's --help order. */
extern const gear_app_opt_t gear_app_opt_table[GEAR_APP_OPT_COUNT];

/* The option of that name (without "--"), or NULL. O(GEAR_APP_OPT_COUNT). */
const gear_app_opt_t *gear_app_opt_find(const char *name);

/* Parses text as the option's value (the whole string, inside its range) and sets it in cfg. Returns
 * 0, or -GEAR_APP_OPT_ERANGE with cfg untouched. Setting gpc-d resets n1 to 0 (N1 = d + 1). */
int gear_app_opt_set(gear_app_cfg_t *cfg, const gear_app_opt_t *opt, const char *text);

/* The option's current value in cfg (integers as exact doubles): --help prints the defaults. */
double gear_app_opt_get(const gear_app_cfg_t *cfg, const gear_app_opt_t *opt);

/* Decimal text to the nearest double (see the file comment). Returns 0, or -GEAR_APP_OPT_ERANGE for
 * text that is not such a number or lies outside [TINY, HUGE] in magnitude (0 is accepted). */
int gear_app_opt_parse_real(const char *text, double *out);

/* Decimal digits only (no sign, no blank), at most max. Returns 0 or -GEAR_APP_OPT_ERANGE. */
int gear_app_opt_parse_uint(const char *text, uint64_t max, uint64_t *out);

/* What went wrong in gear_app_opts_apply. */
typedef struct {
    int code;                  /* 0 or -GEAR_APP_OPT_E* */
    const char *arg;           /* the argument at fault (EUNKNOWN, EVALUE, ERANGE) */
    const gear_app_opt_t *opt; /* its option (EVALUE, ERANGE) */
    const char *value;         /* its value text (ERANGE) */
    gear_cfg_issue_t issue;    /* ECONFIG: the value the core refuses and its range given the others */
} gear_app_opt_error_t;

/* Applies argv[0..argc) as "--name VALUE" or "--name=VALUE" tuning options to cfg in order, then
 * checks the whole configuration (gear_ctrl_cfg_check). Returns 0, or the negative code of the first
 * error with *err describing it (cfg then holds the options before it). err non-NULL. */
int gear_app_opts_apply(gear_app_cfg_t *cfg, int argc, const char *const *argv, gear_app_opt_error_t *err);

/* x as printf's "%g" writes it (6 significant digits, trailing zeros dropped, "e+06" style), into
 * buf (NUL-terminated; at most 16 bytes with the NUL). Exact for magnitudes in [TINY, HUGE] and 0;
 * beyond, the last digit may differ. "inf" / "nan" for those. Returns the length. For the messages
 * of a port without printf (the PIL image). */
size_t gear_app_opt_format_g(double x, char *buf, size_t n);

#ifdef __cplusplus
}
#endif

#endif /* GEAR_APP_OPTS_H */
