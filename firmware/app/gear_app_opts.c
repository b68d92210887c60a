/* gear_app_opts: see gear_app_opts.h. */
#include "gear_app_opts.h"

#include <stdbool.h>
#include <string.h> /* memcpy */

/* The ranges the core checks at init (gear_gpc_init: lambda in [1e-12, 1e6], x_gain in [0, 10],
 * d in [0, GEAR_GPC_D_MAX]; gear_smc_init: k in [0, 10], phi in [0.01, 10]). Checked here as well so
 * that the message names the option; gear_app_init stays the final check. */
#define GPC_LAMBDA_MIN 1e-12
#define GPC_LAMBDA_MAX 1e6

/* An option's field: its offset in gear_app_cfg_t and its size. */
#define FIELD(member) offsetof(gear_app_cfg_t, member), (uint8_t)sizeof(((gear_app_cfg_t *)0)->member)

const gear_app_opt_t gear_app_opt_table[GEAR_APP_OPT_COUNT] = {
    {"gpc-d", GEAR_APP_OPT_GPC_D, GEAR_APP_OPT_UINT, "N", 0, GEAR_GPC_D_MAX,
     "GPC model dead time d in samples (N1 = d + 1)", FIELD(ctrl.gpc.d)},
    {"gpc-lambda", GEAR_APP_OPT_GPC_LAMBDA, GEAR_APP_OPT_REAL, "L", GPC_LAMBDA_MIN, GPC_LAMBDA_MAX,
     "GPC control weight lambda", FIELD(ctrl.gpc.lambda)},
    {"gpc-x-gain", GEAR_APP_OPT_GPC_X_GAIN, GEAR_APP_OPT_REAL, "G", 0, 10, "GPC outer x gain", FIELD(ctrl.gpc.x_gain)},
    {"gpc-constrained", GEAR_APP_OPT_GPC_CONSTRAINED, GEAR_APP_OPT_UINT, "0|1", 0, 1,
     "1: the GPC's moves from the QP with |u| <= u_max and |du| <= du_max over the horizon",
     FIELD(ctrl.gpc.constrained)},
    {"gpc-u-max", GEAR_APP_OPT_GPC_U_MAX, GEAR_APP_OPT_REAL, "U", 1e-6, 8,
     "GPC torque limit u_max (a clip when unconstrained)", FIELD(ctrl.gpc.u_max)},
    {"gpc-du-max", GEAR_APP_OPT_GPC_DU_MAX, GEAR_APP_OPT_REAL, "DU", 1e-6, 8,
     "GPC torque change limit per sample du_max", FIELD(ctrl.gpc.du_max)},
    {"gpc-qp-iter-max", GEAR_APP_OPT_GPC_QP_ITER_MAX, GEAR_APP_OPT_UINT, "N", 1, GEAR_GPC_QP_ITER_MAX,
     "GPC QP working-set changes per step (beyond: a feasible move, flagged capped)", FIELD(ctrl.gpc.qp_iter_max)},
    {"smc-k", GEAR_APP_OPT_SMC_K, GEAR_APP_OPT_REAL, "K", 0, 10, "SMC reaching gain k", FIELD(ctrl.smc.k)},
    {"smc-phi", GEAR_APP_OPT_SMC_PHI, GEAR_APP_OPT_REAL, "P", 0.01, 10, "SMC boundary-layer width phi",
     FIELD(ctrl.smc.phi)},
};

/* ------------------------------------------------------------------ exact decimal <-> double */

/* Big unsigned integers of BN_LIMBS 32-bit limbs, little end first: the exact comparisons of the
 * conversions. The sizes: a parsed number is D * 10^e with D < 10^40 and |value| in [1e-30, 1e30],
 * so every operand stays below 2^300 (D shifted by at most 155 bits, or a midpoint times 5^70). */
#define BN_LIMBS 12u
typedef struct {
    uint32_t w[BN_LIMBS];
} bn_t;

static void bn_set_u64(bn_t *a, uint64_t v)
{
    for (uint32_t i = 0u; i < BN_LIMBS; i++) {
        a->w[i] = 0u;
    }
    a->w[0] = (uint32_t)v;
    a->w[1] = (uint32_t)(v >> 32);
}

static bool bn_is_zero(const bn_t *a)
{
    for (uint32_t i = 0u; i < BN_LIMBS; i++) {
        if (a->w[i] != 0u) {
            return false;
        }
    }
    return true;
}

/* a = a * m + add; false on overflow. */
static bool bn_mul_add(bn_t *a, uint32_t m, uint32_t add)
{
    uint64_t carry = add;
    for (uint32_t i = 0u; i < BN_LIMBS; i++) {
        const uint64_t t = (uint64_t)a->w[i] * m + carry;
        a->w[i] = (uint32_t)t;
        carry = t >> 32;
    }
    return carry == 0u;
}

static bool bn_mul_pow5(bn_t *a, uint32_t e)
{
    bool ok = true;
    for (; e >= 13u; e -= 13u) {
        ok = ok && bn_mul_add(a, 1220703125u, 0u); /* 5^13 */
    }
    uint32_t p = 1u;
    for (; e > 0u; e--) {
        p *= 5u;
    }
    return ok && bn_mul_add(a, p, 0u);
}

/* a <<= bits; false when a bit falls off. */
static bool bn_shl(bn_t *a, uint32_t bits)
{
    const uint32_t limbs = bits / 32u;
    const uint32_t b = bits % 32u;
    if (limbs >= BN_LIMBS) {
        return bn_is_zero(a);
    }
    for (uint32_t i = BN_LIMBS - limbs; i < BN_LIMBS; i++) {
        if (a->w[i] != 0u) {
            return false;
        }
    }
    if ((b != 0u) && ((a->w[BN_LIMBS - 1u - limbs] >> (32u - b)) != 0u)) {
        return false;
    }
    for (uint32_t i = BN_LIMBS; i-- > 0u;) {
        uint32_t v = (i >= limbs) ? (a->w[i - limbs] << b) : 0u;
        if ((b != 0u) && (i >= limbs + 1u)) {
            v |= a->w[i - limbs - 1u] >> (32u - b);
        }
        a->w[i] = v;
    }
    return true;
}

static int bn_cmp(const bn_t *a, const bn_t *b)
{
    for (uint32_t i = BN_LIMBS; i-- > 0u;) {
        if (a->w[i] != b->w[i]) {
            return (a->w[i] > b->w[i]) ? 1 : -1;
        }
    }
    return 0;
}

/* a -= b, a >= b. */
static void bn_sub(bn_t *a, const bn_t *b)
{
    uint32_t borrow = 0u;
    for (uint32_t i = 0u; i < BN_LIMBS; i++) {
        const uint64_t t = (uint64_t)a->w[i] - b->w[i] - borrow;
        a->w[i] = (uint32_t)t;
        borrow = (uint32_t)((t >> 32) & 1u);
    }
}

typedef union {
    double d;
    uint64_t u;
} dbits_t;

/* Multiplies x by 10^e (|e| small) in double: the approximation the exact comparison then corrects. */
static double scale10(double x, int32_t e)
{
    static const double p10[] = {1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11,
                                 1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21, 1e22};
    uint32_t n = (uint32_t)((e < 0) ? -e : e);
    while (n > 0u) {
        const uint32_t k = (n > 22u) ? 22u : n;
        x = (e < 0) ? (x / p10[k]) : (x * p10[k]);
        n -= k;
    }
    return x;
}

/* The sign of D * 10^e - M * 2^j (D a big integer, M < 2^55): -1, 0, 1; 2 on overflow. */
static int cmp_dec_bin(const bn_t *d, int32_t e, uint64_t m, int32_t j)
{
    bn_t l = *d;
    bn_t r;
    bn_set_u64(&r, m);
    bool ok = true;
    int32_t s; /* the power of two left on the right side after the 2^e has been moved over */
    if (e >= 0) {
        ok = bn_mul_pow5(&l, (uint32_t)e);
        s = j - e;
    } else {
        ok = bn_mul_pow5(&r, (uint32_t)-e);
        s = j - e;
    }
    if (s >= 0) {
        ok = ok && bn_shl(&r, (uint32_t)s);
    } else {
        ok = ok && bn_shl(&l, (uint32_t)-s);
    }
    return ok ? bn_cmp(&l, &r) : 2;
}

int gear_app_opt_parse_real(const char *text, double *out)
{
    if ((text == NULL) || (out == NULL)) {
        return -GEAR_APP_OPT_ERANGE;
    }
    const char *p = text;
    const bool neg = (*p == '-');
    if ((*p == '-') || (*p == '+')) {
        p++;
    }
    bn_t d;
    bn_set_u64(&d, 0u);
    uint64_t d19 = 0u; /* the first 19 significant digits: the approximation */
    uint32_t nd = 0u;  /* significant digits in d */
    uint32_t n19 = 0u;
    uint32_t zeros = 0u; /* zeros after the last nonzero digit, not yet in d */
    int32_t e = 0;
    bool any = false;
    bool dot = false;
    for (;; p++) {
        if ((*p == '.') && !dot) {
            dot = true;
            continue;
        }
        if ((*p < '0') || (*p > '9')) {
            break;
        }
        any = true;
        e -= dot ? 1 : 0;
        const uint32_t digit = (uint32_t)(*p - '0');
        if (digit == 0u) {
            zeros += (nd > 0u) ? 1u : 0u; /* leading zeros are not significant */
            continue;
        }
        for (uint32_t z = 0u; z <= zeros; z++) {
            const uint32_t v = (z == zeros) ? digit : 0u;
            if ((nd >= GEAR_APP_OPT_DIGITS_MAX) || !bn_mul_add(&d, 10u, v)) {
                return -GEAR_APP_OPT_ERANGE;
            }
            nd++;
            if (n19 < 19u) {
                d19 = d19 * 10u + v;
                n19++;
            }
        }
        zeros = 0u;
    }
    if (!any) {
        return -GEAR_APP_OPT_ERANGE;
    }
    e += (int32_t)zeros;
    if ((*p == 'e') || (*p == 'E')) {
        p++;
        const bool eneg = (*p == '-');
        if ((*p == '-') || (*p == '+')) {
            p++;
        }
        if ((*p < '0') || (*p > '9')) {
            return -GEAR_APP_OPT_ERANGE;
        }
        int32_t x = 0;
        for (; (*p >= '0') && (*p <= '9'); p++) {
            x = (x < 100000) ? (x * 10 + (int32_t)(*p - '0')) : x;
        }
        e += eneg ? -x : x;
    }
    if (*p != '\0') {
        return -GEAR_APP_OPT_ERANGE;
    }
    if (nd == 0u) {
        *out = neg ? -0.0 : 0.0;
        return 0;
    }
    const int32_t mag = e + (int32_t)nd - 1; /* the decimal exponent of the leading digit */
    if ((mag > 30) || (mag < -31)) {
        return -GEAR_APP_OPT_ERANGE;
    }
    dbits_t x;
    x.d = scale10((double)d19, e + (int32_t)(nd - n19));
    /* Correct the approximation to the nearest double (a few steps of one unit in the last place at
     * most): compare with the midpoints to the neighbours, exactly. */
    for (uint32_t guard = 0u; guard < 64u; guard++) {
        const uint64_t f = (x.u & 0xFFFFFFFFFFFFFull) | (1ull << 52); /* normal: |x| in [1e-31, 1e31] */
        const int32_t k = (int32_t)((x.u >> 52) & 0x7FFu) - 1075;
        const int hi = cmp_dec_bin(&d, e, 2u * f + 1u, k - 1);
        const int lo = (f == (1ull << 52)) ? cmp_dec_bin(&d, e, 4u * f - 1u, k - 2)
                                           : cmp_dec_bin(&d, e, 2u * f - 1u, k - 1);
        if ((hi == 2) || (lo == 2)) {
            return -GEAR_APP_OPT_ERANGE;
        }
        if ((hi > 0) || ((hi == 0) && ((f & 1u) != 0u))) {
            x.u++;
        } else if ((lo < 0) || ((lo == 0) && ((f & 1u) != 0u))) {
            x.u--;
        } else {
            if (!(x.d >= GEAR_APP_OPT_TINY) || !(x.d <= GEAR_APP_OPT_HUGE)) {
                return -GEAR_APP_OPT_ERANGE;
            }
            *out = neg ? -x.d : x.d;
            return 0;
        }
    }
    return -GEAR_APP_OPT_ERANGE;
}

int gear_app_opt_parse_uint(const char *text, uint64_t max, uint64_t *out)
{
    if ((text == NULL) || (out == NULL) || (*text == '\0')) {
        return -GEAR_APP_OPT_ERANGE;
    }
    uint64_t v = 0u;
    for (const char *p = text; *p != '\0'; p++) {
        if ((*p < '0') || (*p > '9')) {
            return -GEAR_APP_OPT_ERANGE;
        }
        const uint64_t digit = (uint64_t)(*p - '0');
        if ((digit > max) || (v > (max - digit) / 10u)) {
            return -GEAR_APP_OPT_ERANGE;
        }
        v = v * 10u + digit;
    }
    *out = v;
    return 0;
}

/* The six significant digits of |x| in [TINY, HUGE] rounded to nearest, ties to even (printf's %g):
 * q in [10^5, 10^6) and the decimal exponent of the first digit. */
static void digits6(double ax, uint32_t *q_out, int32_t *exp_out)
{
    dbits_t b;
    b.d = ax;
    const uint64_t f = (b.u & 0xFFFFFFFFFFFFFull) | (1ull << 52);
    const int32_t k = (int32_t)((b.u >> 52) & 0x7FFu) - 1075;
    int32_t e10 = 0;
    for (double y = ax; y >= 10.0; y /= 10.0) {
        e10++;
    }
    for (double y = ax; y < 1.0; y *= 10.0) {
        e10--;
    }
    for (uint32_t guard = 0u; guard < 4u; guard++) {
        /* q = f * 2^k / 10^p with p = e10 - 5, as the big fraction n / den */
        const int32_t p = e10 - 5;
        bn_t n;
        bn_t den;
        bn_set_u64(&n, f);
        bn_set_u64(&den, 1u);
        int32_t two = k - p; /* the power of two of n / den once the 5^|p| is placed */
        if (p >= 0) {
            (void)bn_mul_pow5(&den, (uint32_t)p);
        } else {
            (void)bn_mul_pow5(&n, (uint32_t)-p);
        }
        if (two >= 0) {
            (void)bn_shl(&n, (uint32_t)two);
        } else {
            (void)bn_shl(&den, (uint32_t)-two);
        }
        uint32_t q = 0u;
        for (uint32_t bit = 24u; bit-- > 0u;) { /* q < 2^24 (below 10^7) */
            bn_t t = den;
            if (bn_shl(&t, bit) && (bn_cmp(&n, &t) >= 0)) {
                bn_sub(&n, &t);
                q |= 1u << bit;
            }
        }
        /* round: the remainder n against den / 2 */
        (void)bn_shl(&n, 1u);
        const int half = bn_cmp(&n, &den);
        if ((half > 0) || ((half == 0) && ((q & 1u) != 0u))) {
            q++;
        }
        if (q >= 1000000u) {
            if (q == 1000000u) {
                *q_out = 100000u;
                *exp_out = e10 + 1;
                return;
            }
            e10++;
        } else if (q < 100000u) {
            e10--;
        } else {
            *q_out = q;
            *exp_out = e10;
            return;
        }
    }
    *q_out = 100000u;
    *exp_out = e10;
}

static size_t put_char(char *buf, size_t n, size_t at, char c)
{
    if (at + 1u < n) {
        buf[at] = c;
        buf[at + 1u] = '\0';
    }
    return at + 1u;
}

size_t gear_app_opt_format_g(double x, char *buf, size_t n)
{
    size_t at = 0u;
    if ((buf == NULL) || (n == 0u)) {
        return 0u;
    }
    buf[0] = '\0';
    dbits_t b;
    b.d = x;
    if ((b.u & 0x7FFFFFFFFFFFFFFFull) > 0x7FF0000000000000ull) { /* NaN */
        at = put_char(buf, n, at, 'n');
        at = put_char(buf, n, at, 'a');
        return put_char(buf, n, at, 'n');
    }
    if ((b.u >> 63) != 0u) {
        at = put_char(buf, n, at, '-');
        x = -x;
    }
    if (x > 1.7976931348623157e308) {
        at = put_char(buf, n, at, 'i');
        at = put_char(buf, n, at, 'n');
        return put_char(buf, n, at, 'f');
    }
    if (!(x > 0.0)) {
        return put_char(buf, n, at, '0');
    }
    int32_t shift = 0; /* beyond [TINY, HUGE]: scaled into it (inexact), see the header */
    while (x > GEAR_APP_OPT_HUGE) {
        x /= 1e30;
        shift += 30;
    }
    while (x < GEAR_APP_OPT_TINY) {
        x *= 1e30;
        shift -= 30;
    }
    uint32_t q = 0u;
    int32_t e10 = 0;
    digits6(x, &q, &e10);
    e10 += shift;
    char dig[6];
    for (uint32_t i = 6u; i-- > 0u;) {
        dig[i] = (char)('0' + (char)(q % 10u));
        q /= 10u;
    }
    uint32_t last = 5u; /* the last digit kept: trailing zeros dropped */
    while ((last > 0u) && (dig[last] == '0')) {
        last--;
    }
    if ((e10 < -4) || (e10 >= 6)) {
        at = put_char(buf, n, at, dig[0]);
        if (last > 0u) {
            at = put_char(buf, n, at, '.');
            for (uint32_t i = 1u; i <= last; i++) {
                at = put_char(buf, n, at, dig[i]);
            }
        }
        at = put_char(buf, n, at, 'e');
        at = put_char(buf, n, at, (e10 < 0) ? '-' : '+');
        uint32_t ae = (uint32_t)((e10 < 0) ? -e10 : e10);
        char ed[4];
        uint32_t ne = 0u;
        do {
            ed[ne++] = (char)('0' + (char)(ae % 10u));
            ae /= 10u;
        } while ((ae != 0u) && (ne < 4u));
        if (ne < 2u) {
            ed[ne++] = '0';
        }
        while (ne-- > 0u) {
            at = put_char(buf, n, at, ed[ne]);
        }
    } else if (e10 >= 0) {
        for (uint32_t i = 0u; i <= (uint32_t)e10; i++) {
            at = put_char(buf, n, at, dig[i]);
        }
        if (last > (uint32_t)e10) {
            at = put_char(buf, n, at, '.');
            for (uint32_t i = (uint32_t)e10 + 1u; i <= last; i++) {
                at = put_char(buf, n, at, dig[i]);
            }
        }
    } else {
        at = put_char(buf, n, at, '0');
        at = put_char(buf, n, at, '.');
        for (int32_t i = -1; i > e10; i--) {
            at = put_char(buf, n, at, '0');
        }
        for (uint32_t i = 0u; i <= last; i++) {
            at = put_char(buf, n, at, dig[i]);
        }
    }
    return at;
}

/* ------------------------------------------------------------------ the options */

static bool name_is(const char *a, const char *b, size_t len_b)
{
    size_t i = 0u;
    for (; i < len_b; i++) {
        if ((a[i] == '\0') || (a[i] != b[i])) {
            return false;
        }
    }
    return a[i] == '\0';
}

static const gear_app_opt_t *find_n(const char *name, size_t len)
{
    for (uint32_t i = 0u; i < (uint32_t)GEAR_APP_OPT_COUNT; i++) {
        if (name_is(gear_app_opt_table[i].name, name, len)) {
            return &gear_app_opt_table[i];
        }
    }
    return NULL;
}

const gear_app_opt_t *gear_app_opt_find(const char *name)
{
    if (name == NULL) {
        return NULL;
    }
    size_t len = 0u;
    while (name[len] != '\0') {
        len++;
    }
    return find_n(name, len);
}

int gear_app_opt_set(gear_app_cfg_t *cfg, const gear_app_opt_t *opt, const char *text)
{
    if ((cfg == NULL) || (opt == NULL)) {
        return -GEAR_APP_OPT_ERANGE;
    }
    uint64_t n = 0u;
    double x = 0.0;
    if (opt->kind == GEAR_APP_OPT_UINT) {
        if ((gear_app_opt_parse_uint(text, (uint64_t)opt->max, &n) != 0) || ((double)n < opt->min)) {
            return -GEAR_APP_OPT_ERANGE;
        }
    } else if ((gear_app_opt_parse_real(text, &x) != 0) || !(x >= opt->min) || !(x <= opt->max)) {
        return -GEAR_APP_OPT_ERANGE;
    }
    unsigned char *field = (unsigned char *)cfg + opt->offset;
    if (opt->bytes == sizeof(double)) {
        memcpy(field, &x, sizeof x);
    } else if (opt->bytes == sizeof(uint16_t)) {
        const uint16_t v = (uint16_t)n;
        memcpy(field, &v, sizeof v);
    } else {
        *field = (uint8_t)n;
    }
    if (opt->id == GEAR_APP_OPT_GPC_D) {
        cfg->ctrl.gpc.n1 = 0u; /* N1 = d + 1: cost the predictions the input can reach */
    }
    return 0;
}

double gear_app_opt_get(const gear_app_cfg_t *cfg, const gear_app_opt_t *opt)
{
    const unsigned char *field = (const unsigned char *)cfg + opt->offset;
    if (opt->bytes == sizeof(double)) {
        double x;
        memcpy(&x, field, sizeof x);
        return x;
    }
    if (opt->bytes == sizeof(uint16_t)) {
        uint16_t v;
        memcpy(&v, field, sizeof v);
        return (double)v;
    }
    return (double)*field;
}

int gear_app_opts_apply(gear_app_cfg_t *cfg, int argc, const char *const *argv, gear_app_opt_error_t *err)
{
    err->code = 0;
    err->arg = NULL;
    err->opt = NULL;
    err->value = NULL;
    err->issue.param = NULL;
    for (int i = 0; i < argc; i++) {
        const char *a = argv[i];
        err->arg = a;
        if ((a[0] != '-') || (a[1] != '-')) {
            err->code = -GEAR_APP_OPT_EUNKNOWN;
            return err->code;
        }
        size_t len = 0u;
        while ((a[2u + len] != '\0') && (a[2u + len] != '=')) {
            len++;
        }
        const gear_app_opt_t *opt = find_n(&a[2], len);
        if (opt == NULL) {
            err->code = -GEAR_APP_OPT_EUNKNOWN;
            return err->code;
        }
        err->opt = opt;
        const char *v = NULL;
        if (a[2u + len] == '=') {
            v = &a[3u + len];
        } else if (i + 1 < argc) {
            v = argv[++i];
        } else {
            err->code = -GEAR_APP_OPT_EVALUE;
            return err->code;
        }
        err->value = v;
        if (gear_app_opt_set(cfg, opt, v) != 0) {
            err->code = -GEAR_APP_OPT_ERANGE;
            return err->code;
        }
    }
    err->arg = NULL;
    err->opt = NULL;
    err->value = NULL;
    if (gear_ctrl_cfg_check(&cfg->ctrl, &err->issue) != 0) {
        err->code = -GEAR_APP_OPT_ECONFIG;
        return err->code;
    }
    return 0;
}
