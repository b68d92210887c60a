/* The tuning options (gear_app_opts.h): the decimal conversion against the C library's strtod and the
 * formatting against snprintf("%g") on many numbers, the table against the core's checks, and
 * gear_app_opts_apply's errors. */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "gear_app_opts.h"
#include "gear_check.h"

/* The values are compared exactly on purpose: the conversions are exact. */
#pragma GCC diagnostic ignored "-Wfloat-equal"

static uint64_t rng_state = 0x9E3779B97F4A7C15ull;

static uint64_t rng(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return rng_state;
}

/* A double of magnitude in [1e-30, 1e30], log-uniform. */
static double rng_double(void)
{
    const double u = (double)(rng() >> 11) / 9007199254740992.0;
    return pow(10.0, -30.0 + 60.0 * u);
}

static int parse_mismatches;

static void check_parse(const char *text)
{
    double got = -1.0;
    const int rc = gear_app_opt_parse_real(text, &got);
    char *end = NULL;
    const double want = strtod(text, &end);
    CHECK_EQ_INT(rc, 0);
    if (rc != 0 || memcmp(&got, &want, sizeof got) != 0) {
        if (++parse_mismatches < 10) {
            fprintf(stderr, "parse %s: got %.17g, strtod %.17g\n", text, got, want);
        }
        CHECK(0);
    }
}

static int format_mismatches;

static void check_format(double x)
{
    char got[32];
    char want[32];
    const size_t n = gear_app_opt_format_g(x, got, sizeof got);
    snprintf(want, sizeof want, "%g", x);
    CHECK_EQ_INT(n, strlen(want));
    if (strcmp(got, want) != 0) {
        if (++format_mismatches < 10) {
            fprintf(stderr, "format %.17g: got %s, printf %s\n", x, got, want);
        }
        CHECK(0);
    }
}

static void test_parse_equals_strtod(void)
{
    static const char *const edges[] = {
        "0.5", "1e-12", "1e6", "8", "1e-6", "0.01", "10", "0.02", "0.3", "0.30000000000000004", "0.1",
        "9007199254740993",   /* 2^53 + 1: a tie, to the even 2^53 */
        "9007199254740995",   /* a tie, to the even 2^53 + 4 */
        "9007199254740993.0000000000000000001", /* just above the tie */
        "1.7976931348623157e29", "1e30", "1e-30", "4.9406564584124654e-30", "123456789012345678901234567890",
        "0.000000000000000000000000000001", "1.", ".5", "+2.5", "-0.75", "5e-1", "5E+0", "00012.3400",
        "2.2250738585072014e-30", "0.1000000000000000055511151231257827021181",
    };
    for (size_t i = 0; i < sizeof edges / sizeof edges[0]; i++) {
        check_parse(edges[i]);
    }
    static const char *const fmts[] = {"%.17g", "%.16g", "%.15g", "%.9g", "%.6g", "%.3g", "%.1g", "%.20e", "%.25f"};
    char buf[96];
    for (int i = 0; i < 20000; i++) {
        const double x = rng_double();
        const char *f = fmts[(size_t)i % (sizeof fmts / sizeof fmts[0])];
        snprintf(buf, sizeof buf, f, x);
        if (strcmp(f, "%.25f") == 0 && (x < 1e-20 || x >= 1e14)) {
            continue; /* no significant digit, or more than the parser takes */
        }
        check_parse(buf);
    }
    /* random digit strings of 1..40 digits with a random point and exponent */
    for (int i = 0; i < 20000; i++) {
        const unsigned nd = 1u + (unsigned)(rng() % 40u);
        size_t at = 0;
        const unsigned point = (unsigned)(rng() % (nd + 1u));
        for (unsigned k = 0; k < nd; k++) {
            if (k == point) {
                buf[at++] = '.';
            }
            buf[at++] = (char)('0' + (k == 0 ? 1 + (int)(rng() % 9u) : (int)(rng() % 10u)));
        }
        const int mag = (int)point - 1; /* the decimal exponent of the leading digit */
        const int e = -25 + (int)(rng() % 50u) - mag;
        snprintf(&buf[at], sizeof buf - at, "e%d", e);
        check_parse(buf);
    }
}

static void test_parse_refuses(void)
{
    static const char *const bad[] = {"", "-", "+", ".", "e5", "1e", "1e+", "0x10", "inf", "nan", " 1", "1 ",
                                      "1.2.3", "1e31", "1.0000000000001e30", "9e-31", "12345678901234567890123456789012345678901",
                                      "0.1000000000000000055511151231257827021181583404541015625"};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        double x = 42.0;
        CHECK_EQ_INT(gear_app_opt_parse_real(bad[i], &x), -GEAR_APP_OPT_ERANGE);
        CHECK(x == 42.0);
    }
    double z = 1.0;
    CHECK_EQ_INT(gear_app_opt_parse_real("0.000", &z), 0);
    CHECK(z == 0.0 && !signbit(z));
    CHECK_EQ_INT(gear_app_opt_parse_real("-0", &z), 0);
    CHECK(z == 0.0 && signbit(z));
    uint64_t n = 7u;
    CHECK_EQ_INT(gear_app_opt_parse_uint("64", 64u, &n), 0);
    CHECK_EQ_INT(n, 64);
    CHECK_EQ_INT(gear_app_opt_parse_uint("65", 64u, &n), -GEAR_APP_OPT_ERANGE);
    CHECK_EQ_INT(gear_app_opt_parse_uint("2", 1u, &n), -GEAR_APP_OPT_ERANGE);
    CHECK_EQ_INT(gear_app_opt_parse_uint("1.5", 99u, &n), -GEAR_APP_OPT_ERANGE);
    CHECK_EQ_INT(gear_app_opt_parse_uint("+1", 99u, &n), -GEAR_APP_OPT_ERANGE);
    CHECK_EQ_INT(gear_app_opt_parse_uint("", 99u, &n), -GEAR_APP_OPT_ERANGE);
    CHECK_EQ_INT(gear_app_opt_parse_uint("18446744073709551616", UINT64_MAX, &n), -GEAR_APP_OPT_ERANGE);
    CHECK_EQ_INT(n, 64);
}

static void test_format_equals_printf(void)
{
    static const double edges[] = {0.0,   -0.0,   1.0,   0.5,    1e-12, 1e6,       8.0,     1e-6,   0.01,     10.0,
                                   0.001, 1e-4,   1e-5,  999999.5, 999999.4, 1234565.0, 1234575.0, 100000.0, 123456.0,
                                   0.02,  1e30,   1e-30, 3e-7,   -2.5,  0.30000000000000004, 1e300, 1e-300, 5e-324};
    for (size_t i = 0; i < sizeof edges / sizeof edges[0]; i++) {
        if (fabs(edges[i]) > 1e30 || (edges[i] != 0.0 && fabs(edges[i]) < 1e-30)) {
            char got[32];
            CHECK(gear_app_opt_format_g(edges[i], got, sizeof got) > 0u); /* beyond: approximate only */
            continue;
        }
        check_format(edges[i]);
    }
    for (int i = 0; i < 20000; i++) {
        check_format((i % 2 == 0) ? rng_double() : -rng_double());
    }
    /* numbers with few digits, where printf's rounding ties are */
    for (int i = 0; i < 20000; i++) {
        const double x = (double)(rng() % 100000000u) * pow(10.0, (double)((int)(rng() % 40u) - 25));
        if (x == 0.0 || (x >= 1e-30 && x <= 1e30)) {
            check_format(x);
        }
    }
    char small[4];
    CHECK_EQ_INT(gear_app_opt_format_g(123456.0, small, sizeof small), 6);
    CHECK(strcmp(small, "123") == 0); /* truncated, terminated */
}

static void test_table_agrees_with_the_core(void)
{
    for (size_t i = 0; i < GEAR_APP_OPT_COUNT; i++) {
        const gear_app_opt_t *o = &gear_app_opt_table[i];
        CHECK(gear_app_opt_find(o->name) == o);
        CHECK_EQ_INT(o->id, i);
        CHECK(o->bytes == ((o->kind == GEAR_APP_OPT_REAL) ? sizeof(double) : o->bytes));
        CHECK(o->kind == GEAR_APP_OPT_REAL || o->max < (double)(1u << (8u * o->bytes))); /* fits its field */
        /* the range is inside what the conversion takes: {0} and [TINY, HUGE] */
        CHECK(o->min == 0.0 || (o->min >= GEAR_APP_OPT_TINY && o->min <= GEAR_APP_OPT_HUGE));
        CHECK(o->max >= GEAR_APP_OPT_TINY && o->max <= GEAR_APP_OPT_HUGE);
        /* each end of the range alone is one the core takes (with the defaults for the rest) */
        for (int end = 0; end < 2; end++) {
            gear_app_cfg_t cfg;
            gear_app_default_cfg(&cfg);
            char text[32];
            snprintf(text, sizeof text, o->kind == GEAR_APP_OPT_UINT ? "%.0f" : "%.17g", end ? o->max : o->min);
            CHECK_EQ_INT(gear_app_opt_set(&cfg, o, text), 0);
            CHECK(gear_app_opt_get(&cfg, o) == (end ? o->max : o->min));
        }
        gear_app_cfg_t cfg;
        gear_app_default_cfg(&cfg);
        const gear_app_cfg_t before = cfg;
        char text[32];
        snprintf(text, sizeof text, "%.17g", o->max * 2.0 + 1.0);
        CHECK_EQ_INT(gear_app_opt_set(&cfg, o, text), -GEAR_APP_OPT_ERANGE);
        CHECK(memcmp(&cfg, &before, sizeof cfg) == 0); /* untouched */
    }
    CHECK(gear_app_opt_find("gpc-lambd") == NULL);
    CHECK(gear_app_opt_find("iface") == NULL);
    gear_app_cfg_t cfg;
    gear_app_default_cfg(&cfg);
    cfg.ctrl.gpc.n1 = 3u;
    CHECK_EQ_INT(gear_app_opt_set(&cfg, gear_app_opt_find("gpc-d"), "2"), 0);
    CHECK_EQ_INT(cfg.ctrl.gpc.d, 2);
    CHECK_EQ_INT(cfg.ctrl.gpc.n1, 0); /* N1 = d + 1 */
    /* each option sets its own field and nothing else (the table's offsets) */
    static const char *const values[GEAR_APP_OPT_COUNT] = {"3", "0.125", "0.5", "1", "0.75", "0.0625", "7", "1.5", "0.25"};
    gear_app_cfg_t want;
    gear_app_default_cfg(&want);
    want.ctrl.gpc.d = 3u;
    want.ctrl.gpc.n1 = 0u;
    want.ctrl.gpc.lambda = 0.125;
    want.ctrl.gpc.x_gain = 0.5;
    want.ctrl.gpc.constrained = 1u;
    want.ctrl.gpc.u_max = 0.75;
    want.ctrl.gpc.du_max = 0.0625;
    want.ctrl.gpc.qp_iter_max = 7u;
    want.ctrl.smc.k = 1.5;
    want.ctrl.smc.phi = 0.25;
    gear_app_default_cfg(&cfg);
    for (size_t i = 0; i < GEAR_APP_OPT_COUNT; i++) {
        CHECK_EQ_INT(gear_app_opt_set(&cfg, &gear_app_opt_table[i], values[i]), 0);
    }
    CHECK(memcmp(&cfg, &want, sizeof cfg) == 0);
}

static void test_apply(void)
{
    gear_app_cfg_t cfg;
    gear_app_opt_error_t err;
    gear_app_default_cfg(&cfg);
    const char *const ok[] = {"--gpc-lambda", "0.25", "--smc-k=2.5", "--gpc-constrained", "1", "--gpc-qp-iter-max=16"};
    CHECK_EQ_INT(gear_app_opts_apply(&cfg, 6, ok, &err), 0);
    CHECK_EQ_INT(err.code, 0);
    CHECK(cfg.ctrl.gpc.lambda == 0.25 && cfg.ctrl.smc.k == 2.5);
    CHECK_EQ_INT(cfg.ctrl.gpc.constrained, 1);
    CHECK_EQ_INT(cfg.ctrl.gpc.qp_iter_max, 16);
    CHECK_EQ_INT(gear_app_opts_apply(&cfg, 0, ok, &err), 0);

    gear_app_default_cfg(&cfg);
    const char *const unknown[] = {"--gpc-lambda", "0.5", "--iface", "vcan0"};
    CHECK_EQ_INT(gear_app_opts_apply(&cfg, 4, unknown, &err), -GEAR_APP_OPT_EUNKNOWN);
    CHECK(err.code == -GEAR_APP_OPT_EUNKNOWN && strcmp(err.arg, "--iface") == 0);
    CHECK(cfg.ctrl.gpc.lambda == 0.5); /* the options before it were applied */
    const char *const bare[] = {"0.5"};
    CHECK_EQ_INT(gear_app_opts_apply(&cfg, 1, bare, &err), -GEAR_APP_OPT_EUNKNOWN);

    const char *const novalue[] = {"--smc-phi"};
    CHECK_EQ_INT(gear_app_opts_apply(&cfg, 1, novalue, &err), -GEAR_APP_OPT_EVALUE);
    CHECK(err.opt == gear_app_opt_find("smc-phi"));

    const char *const range[] = {"--gpc-lambda", "0"};
    CHECK_EQ_INT(gear_app_opts_apply(&cfg, 2, range, &err), -GEAR_APP_OPT_ERANGE);
    CHECK(err.opt == gear_app_opt_find("gpc-lambda") && strcmp(err.value, "0") == 0);

    /* in range alone, refused together: the constrained GPC needs lambda >= 1e-3 (gear_gpc.h) */
    gear_app_default_cfg(&cfg);
    const char *const together[] = {"--gpc-constrained", "1", "--gpc-lambda", "1e-12"};
    CHECK_EQ_INT(gear_app_opts_apply(&cfg, 4, together, &err), -GEAR_APP_OPT_ECONFIG);
    CHECK(err.issue.param != NULL && strcmp(err.issue.param, "gpc.lambda") == 0);
    CHECK(err.issue.value == 1e-12);
    char lo[16];
    char hi[16];
    gear_app_opt_format_g(err.issue.min, lo, sizeof lo);
    gear_app_opt_format_g(err.issue.max, hi, sizeof hi);
    CHECK(strcmp(lo, "0.001") == 0 && strcmp(hi, "1e+06") == 0);
}

int main(void)
{
    test_parse_equals_strtod();
    test_parse_refuses();
    test_format_equals_printf();
    test_table_agrees_with_the_core();
    test_apply();
    return gear_check_report("gear_app_opts");
}
