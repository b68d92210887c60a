/* gear_batch.c: the batch closed-loop kernel (contract in gear_batch.h).
 *
 * Each numbered block repeats one Python function of the rig operation for operation; the Python
 * expression is quoted where the order of operations is not obvious. Host code: doubles and libm.
 * Floating-point equality tests are written as !(a < b) && !(a > b) (no NaN reaches them), because
 * the build refuses `==` on floats (-Wfloat-equal); they are the same test as Python's `==`. */
#define _POSIX_C_SOURCE 200809L

#include "gear_batch.h"

#include <math.h>
#include <pthread.h>
#include <stddef.h>
#include <string.h>

#define SEQ_MOD 4096u /* firmware/can/gear_e2e.h GEAR_E2E_SEQ_MOD: the sequence signals count mod 4096 */
#define SAMPLE_TIME 0.01        /* sil.model.plant.SAMPLE_TIME */
#define BACKLASH_K3 0.1667      /* sil.model.plant.BACKLASH_K3 */
#define PI 3.141592653589793    /* math.pi */
#define STATE_LSB 1e-5          /* GearPlantState X, Y: scale 1e-5 (the binding checks the DBC) */
#define STATE_RAW_MAX 500000.0  /* X, Y range +-5 in counts */
#define TORQUE_LSB 1e-5         /* GearTorqueCmd Torque: scale 1e-5 */
#define TORQUE_RAW_MAX 400000   /* gear_app.c: the torque clamp, +-4 */
#define CMD_EVERY 10u           /* the runner sends GearCommand every 10 samples */
#define SUP_OK 0u
#define SUP_RECOVERING 1u
#define SUP_LOST 2u

static bool same(double a, double b) { return !(a < b) && !(a > b); }
static bool is_zero(double a) { return same(a, 0.0); }

/* ---- 1. timing: counter-based generator (SplitMix64's finaliser of seed, stream and k) ---- */

double gear_batch_uniform(uint64_t seed, uint32_t stream, uint32_t k)
{
    uint64_t z = seed ^ ((uint64_t)stream * 0xD1B54A32D192ED03ULL);
    z += ((uint64_t)k + 1u) * 0x9E3779B97F4A7C15ULL;
    z = (z ^ (z >> 30u)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27u)) * 0x94D049BB133111EBULL;
    z ^= z >> 31u;
    return (double)(z >> 11u) * 0x1.0p-53;
}

/* ---- 2. hypot: squares and sum in double-double (fma), one Newton correction of the root ---- */

double gear_batch_hypot(double x, double y)
{
    double a = fabs(x);
    double b = fabs(y);
    if (a < b) {
        const double t = a;
        a = b;
        b = t;
    }
    if (!isfinite(a)) {
        return (isinf(a) || isinf(b)) ? INFINITY : NAN;
    }
    if (is_zero(b)) {
        return a;
    }
    /* Scale by a power of two (exact) so that the squares neither overflow nor underflow. */
    int e = 0;
    (void)frexp(a, &e);
    a = ldexp(a, -e);
    b = ldexp(b, -e);
    const double aa = a * a;
    const double aa_lo = fma(a, a, -aa);
    const double bb = b * b;
    const double bb_lo = fma(b, b, -bb);
    const double s = aa + bb; /* two-sum of the high parts */
    const double bv = s - aa;
    const double s_lo = (aa - (s - bv)) + (bb - bv) + aa_lo + bb_lo;
    const double r = sqrt(s);
    const double resid = fma(-r, r, s) + s_lo; /* s + s_lo - r^2, exactly up to the last term */
    return ldexp(r + resid / (2.0 * r), e);
}

/* ---- 3. the plant (sil/model/plant.py, PlantKernel) ---- */

typedef struct {
    double damping, bias, amp, omega, phi, step;
    bool rk4;
} plant_t;

typedef struct {
    uint64_t key;
    double val;
} cos_cache_t;

/* cos(arg), reused when arg is the same double as the last one computed (the end of one RK4 step is
 * the start of the next): bit-identical, and a third of the calls. */
static double cos_cached(cos_cache_t *c, double arg)
{
    uint64_t bits;
    memcpy(&bits, &arg, sizeof bits);
    if (bits != c->key) {
        c->key = bits;
        c->val = cos(arg);
    }
    return c->val;
}

/* PlantKernel.rk4_step */
static void rk4_step(const plant_t *p, cos_cache_t *cc, double t, double *px, double *py, double u, double h)
{
    const double c = p->damping;
    const double b = p->bias + u;
    const double a = p->amp;
    const double w = p->omega;
    const double ph = p->phi;
    const double k3 = BACKLASH_K3;
    const double x = *px;
    const double y = *py;
    const double f1 = b + a * cos_cached(cc, w * t + ph);
    const double f2 = b + a * cos_cached(cc, w * (t + h / 2.0) + ph);
    const double f4 = b + a * cos_cached(cc, w * (t + h) + ph);
    const double k1x = y;
    const double k1y = -c * y + k3 * x - k3 * x * x * x + f1;
    const double x2 = x + h / 2.0 * k1x;
    const double y2 = y + h / 2.0 * k1y;
    const double k2x = y2;
    const double k2y = -c * y2 + k3 * x2 - k3 * x2 * x2 * x2 + f2;
    const double x3 = x + h / 2.0 * k2x;
    const double y3 = y + h / 2.0 * k2y;
    const double k3x = y3;
    const double k3y = -c * y3 + k3 * x3 - k3 * x3 * x3 * x3 + f2;
    const double x4 = x + h * k3x;
    const double y4 = y + h * k3y;
    const double k4x = y4;
    const double k4y = -c * y4 + k3 * x4 - k3 * x4 * x4 * x4 + f4;
    *px = x + h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
    *py = y + h / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y);
}

/* PlantKernel.euler_step: f = bias + u + amp*cos(omega*t + phi), x^3 as (x*x)*x, in Python's order. */
static void euler_step(const plant_t *p, cos_cache_t *cc, double t, double *px, double *py, double u, double h)
{
    const double x = *px;
    const double y = *py;
    const double f = p->bias + u + p->amp * cos_cached(cc, p->omega * t + p->phi);
    *px = x + h * y;
    *py = y + h * (-p->damping * y + BACKLASH_K3 * x - BACKLASH_K3 * x * x * x + f);
}

/* PlantKernel.integrate: whole steps, then one shorter step where the duration is not whole. */
static void integrate(const plant_t *p, cos_cache_t *cc, double tau, double *x, double *y, double u,
                      double duration)
{
    const double step = p->step;
    const long n_full = (long)(duration / step + 1e-9);
    const double rest = duration - (double)n_full * step;
    double t = tau;
    for (long i = 0; i < n_full; i++) {
        if (p->rk4) {
            rk4_step(p, cc, t, x, y, u, step);
        } else {
            euler_step(p, cc, t, x, y, u, step);
        }
        t += step;
    }
    if (rest > 1e-12 * step) {
        if (p->rk4) {
            rk4_step(p, cc, t, x, y, u, rest);
        } else {
            euler_step(p, cc, t, x, y, u, rest);
        }
    }
}

/* PlantKernel.advance_sample; the changes come ordered from act_advance. */
static int advance_sample(const plant_t *p, cos_cache_t *cc, double tau, double *x, double *y,
                          double u_start, const double *off, const double *val, uint32_t n)
{
    double t0 = 0.0;
    double u = u_start;
    for (uint32_t i = 0u; i < n; i++) {
        if (!((off[i] >= 0.0) && (off[i] <= SAMPLE_TIME))) {
            return -GEAR_BATCH_EMODEL;
        }
        integrate(p, cc, tau + t0, x, y, u, off[i] - t0);
        t0 = off[i];
        u = val[i];
    }
    integrate(p, cc, tau + t0, x, y, u, SAMPLE_TIME - t0);
    return 0;
}

/* ---- 4. the actuator (sil/model/actuator.py) ---- */

typedef struct {
    double t_eff;
    double r;
} cmd_t;

typedef struct {
    double u, target, u_dot, r_slewed;
    uint32_t head, count;
    cmd_t q[GEAR_BATCH_PENDING_MAX];
} act_t;

typedef struct {
    gear_batch_act_cfg_t c;
    double tc;          /* ActuatorParams.time_constant */
    double rate_tc;     /* rate_limit * tc */
    bool rate_inf;
    double grid[GEAR_BATCH_PIECES_MAX]; /* dt * i / pieces, i = 1..pieces-1 */
    /* second order: _lag2_free's constants, as Python computes them on each call */
    double wn, zeta, sig, wd, root, wh, slow, sig_wd, wn2_wd, sig_wh, wn2_wh;
    uint32_t damping_case; /* 0 under, 1 critical, 2 over */
} act_run_t;

static cmd_t *act_at(act_t *a, uint32_t i) { return &a->q[(a->head + i) % GEAR_BATCH_PENDING_MAX]; }

/* sil.contract.dbc.to_counts: the nearest whole number of lsb, ties away from zero (the firmware's
 * gear_num_to_raw rounding), computed as Python does it: int(abs(v) / lsb + 0.5) (int() of a positive
 * double is its floor) with the sign of v; an int 0 carries no sign, so a count of zero is +0.0. */
static double to_counts(double v, double lsb)
{
    const double n = floor(fabs(v) / lsb + 0.5);
    return (v >= 0.0 || is_zero(n)) ? n : -n;
}

/* sil.contract.dbc.quantise: to_counts(value, lsb) * lsb; lsb = 0 leaves the value. */
static double quantise(double value, double lsb)
{
    return is_zero(lsb) ? value : to_counts(value, lsb) * lsb;
}

/* Actuator.shape; *clipped tells whether the force limit cut the command. */
static double act_shape(const act_run_t *ar, double u_cmd, bool *clipped)
{
    const gear_batch_act_cfg_t *p = &ar->c;
    double q = quantise(u_cmd, p->frame_lsb);
    *clipped = (q > p->u_max) || (q < -p->u_max);
    const double m = (q > -p->u_max) ? q : -p->u_max; /* max(-u_max, q) */
    q = (m < p->u_max) ? m : p->u_max;                 /* min(u_max, m) */
    q = quantise(q, p->dac_lsb);
    if (p->deadband > 0.0) {
        const double db = p->deadband;
        q = (q > db) ? q - db : ((q < -db) ? q + db : 0.0);
    }
    return q;
}

/* Actuator.command: append, and keep the queue ordered (a stable insertion, as list.sort). */
static int act_command(const act_run_t *ar, act_t *a, double t_arrival, double u_cmd, bool *clipped)
{
    const double r = act_shape(ar, u_cmd, clipped);
    const double t_eff = t_arrival + ar->c.delay;
    if (a->count >= GEAR_BATCH_PENDING_MAX) {
        return -GEAR_BATCH_EOVERFLOW;
    }
    uint32_t i = a->count;
    a->count++;
    while ((i > 0u) && (act_at(a, i - 1u)->t_eff > t_eff)) {
        *act_at(a, i) = *act_at(a, i - 1u);
        i--;
    }
    act_at(a, i)->t_eff = t_eff;
    act_at(a, i)->r = r;
    return 0;
}

/* slew_lag(u, r, dt, tc, rate): returns u at the end, *integral the integral over dt. */
static double slew_lag(const act_run_t *ar, double u, double r, double dt, double *integral)
{
    const double tc = ar->tc;
    const double rate = ar->c.rate_limit;
    const double e = r - u;
    if (is_zero(e) || (dt <= 0.0)) {
        *integral = u * dt;
        return u;
    }
    const double sign = (e > 0.0) ? 1.0 : -1.0;
    double t_ramp = 0.0;
    if (!ar->rate_inf) {
        const double v = (fabs(e) - ar->rate_tc) / rate;
        t_ramp = (v > 0.0) ? v : 0.0; /* max(0.0, v) */
    }
    if (t_ramp >= dt) {
        *integral = u * dt + sign * rate * dt * dt / 2.0;
        return u + sign * rate * dt;
    }
    const double integ = u * t_ramp + ((t_ramp > 0.0) ? sign * rate * t_ramp * t_ramp / 2.0 : 0.0);
    const double u1 = (t_ramp > 0.0) ? u + sign * rate * t_ramp : u;
    const double rest = dt - t_ramp;
    if (is_zero(tc)) {
        *integral = integ + r * rest;
        return r;
    }
    const double e1 = r - u1;
    const double decay = exp(-rest / tc);
    *integral = integ + r * rest - e1 * tc * (1.0 - decay);
    return r - e1 * decay;
}

/* _lag2_free: exp(A t) (zu, zv). */
static void lag2_free(const act_run_t *ar, double zu, double zv, double t, double *zu1, double *zv1)
{
    const double wn = ar->wn;
    const double zeta = ar->zeta;
    switch (ar->damping_case) {
    case 0u: {
        const double e = exp(-ar->sig * t);
        const double c = cos(ar->wd * t);
        const double s = sin(ar->wd * t);
        *zu1 = e * (zu * (c + ar->sig / ar->wd * s) + zv * (s / ar->wd));
        *zv1 = e * (zv * (c - ar->sig / ar->wd * s) - zu * (wn * wn / ar->wd * s));
        break;
    }
    case 1u: {
        const double e = exp(-wn * t);
        *zu1 = e * (zu * (1.0 + wn * t) + zv * t);
        *zv1 = e * (zv * (1.0 - wn * t) - zu * (wn * wn * t));
        break;
    }
    default: {
        const double e1 = exp(-(wn / (zeta + ar->root)) * t);
        const double g = expm1(-2.0 * ar->wh * t);
        const double ch = e1 * (2.0 + g) / 2.0;
        const double sh = -e1 * g / 2.0;
        *zu1 = zu * (ch + ar->sig / ar->wh * sh) + zv * (sh / ar->wh);
        *zv1 = zv * (ch - ar->sig / ar->wh * sh) - zu * (wn * wn / ar->wh * sh);
        break;
    }
    }
}

/* _lag2: returns the integral; *u, *v advanced over t. */
static double lag2(const act_run_t *ar, double *u, double *v, double r0, double slope, double t)
{
    const double wn = ar->wn;
    const double zeta = ar->zeta;
    const double lag = 2.0 * zeta * slope / wn;
    const double zu = *u - (r0 - lag);
    const double zv = *v - slope;
    double zu1 = 0.0;
    double zv1 = 0.0;
    lag2_free(ar, zu, zv, t, &zu1, &zv1);
    const double free_part = -(zv1 - zv + 2.0 * zeta * wn * (zu1 - zu)) / (wn * wn);
    const double integral = r0 * t + slope * t * t / 2.0 - lag * t + free_part;
    *u = r0 + slope * t - lag + zu1;
    *v = slope + zv1;
    return integral;
}

/* servo_lag: advances a's u, u_dot, r_slewed toward r over dt; returns the integral of u. */
static double servo_lag(const act_run_t *ar, act_t *a, double r, double dt)
{
    if (dt <= 0.0) {
        return a->u * dt;
    }
    if (same(a->r_slewed, r) || ar->rate_inf) {
        const double integral = lag2(ar, &a->u, &a->u_dot, r, 0.0, dt);
        a->r_slewed = r;
        return integral;
    }
    const double rate = ar->c.rate_limit;
    const double e = r - a->r_slewed;
    const double slope = (e > 0.0) ? rate : -rate;
    const double t_ramp = fabs(e) / rate;
    if (t_ramp >= dt) {
        const double integral = lag2(ar, &a->u, &a->u_dot, a->r_slewed, slope, dt);
        a->r_slewed = a->r_slewed + slope * dt;
        return integral;
    }
    const double first = lag2(ar, &a->u, &a->u_dot, a->r_slewed, slope, t_ramp);
    const double second = lag2(ar, &a->u, &a->u_dot, r, 0.0, dt - t_ramp);
    a->r_slewed = r;
    return first + second;
}

/* Scratch of one sample: the cut points, the piece means, and the plant's input changes. */
typedef struct {
    double grid[GEAR_BATCH_PIECES_MAX];
    double due[GEAR_BATCH_PENDING_MAX];
    double cuts[GEAR_BATCH_PIECES_MAX + GEAR_BATCH_PENDING_MAX + 1u];
    double off[GEAR_BATCH_PIECES_MAX + GEAR_BATCH_PENDING_MAX + 1u];
    double val[GEAR_BATCH_PIECES_MAX + GEAR_BATCH_PENDING_MAX + 1u];
} scratch_t;

/* Actuator.advance over [t0, t0 + SAMPLE_TIME): the plant's input as u_start and n_changes changes
 * in sc->off / sc->val; returns the mean over the sample in *mean. */
static void act_advance(const act_run_t *ar, act_t *a, scratch_t *sc, double t0, double *u_start,
                        uint32_t *n_changes, double *mean)
{
    const gear_batch_act_cfg_t *p = &ar->c;
    const double dt = SAMPLE_TIME;
    const double t1 = t0 + dt;
    const double h = p->hysteresis;
    const double u_max = p->u_max;
    /* edges = [t0 + dt * i / pieces for i in 1..pieces-1] + [te in (t0, t1)], sorted, deduplicated */
    uint32_t ng = 0u;
    for (uint32_t i = 1u; i < p->pieces; i++) {
        sc->grid[ng++] = t0 + ar->grid[i];
    }
    uint32_t nd = 0u;
    for (uint32_t i = 0u; i < a->count; i++) {
        const double te = act_at(a, i)->t_eff;
        if (!(te < t1)) {
            break; /* the queue is ordered */
        }
        if (t0 < te) {
            sc->due[nd++] = te;
        }
    }
    uint32_t nc = 0u;
    uint32_t ig = 0u;
    uint32_t id = 0u;
    while ((ig < ng) || (id < nd)) {
        double e;
        if ((id >= nd) || ((ig < ng) && !(sc->due[id] < sc->grid[ig]))) {
            e = sc->grid[ig++];
        } else {
            e = sc->due[id++];
        }
        if ((nc == 0u) || (e - sc->cuts[nc - 1u] > 1e-9 * dt)) {
            sc->cuts[nc++] = e;
        }
    }
    sc->cuts[nc++] = t1;
    double total = 0.0;
    double a0 = t0;
    double first = 0.0;
    double last = 0.0;
    uint32_t n = 0u;
    for (uint32_t i = 0u; i < nc; i++) {
        const double b = sc->cuts[i];
        while ((a->count > 0u) && (act_at(a, 0u)->t_eff <= a0 + 1e-12 * dt)) {
            double r = act_at(a, 0u)->r;
            a->head = (a->head + 1u) % GEAR_BATCH_PENDING_MAX;
            a->count--;
            if (h > 0.0) { /* play operator: min(max(target, r - h), r + h) */
                const double lo = r - h;
                const double hi = r + h;
                const double m = (lo > a->target) ? lo : a->target;
                r = (hi < m) ? hi : m;
            }
            a->target = r;
        }
        double integral;
        double m;
        if (p->dynamics == (uint32_t)GEAR_BATCH_SECOND_ORDER) {
            integral = servo_lag(ar, a, a->target, b - a0);
            m = integral / (b - a0);
            if ((m > u_max) || (m < -u_max)) {
                m = (m > u_max) ? u_max : -u_max;
                integral = m * (b - a0);
            }
        } else {
            a->u = slew_lag(ar, a->u, a->target, b - a0, &integral);
            m = integral / (b - a0);
        }
        total += integral;
        if (i == 0u) {
            first = m;
            last = m;
        } else if (!same(m, last)) {
            sc->off[n] = a0 - t0;
            sc->val[n] = m;
            n++;
            last = m;
        }
        a0 = b;
    }
    *u_start = first;
    *n_changes = n;
    *mean = total / dt;
}

/* ---- 5. the firmware (firmware/app/gear_app.c's supervision and application step) ---- */

static uint16_t inc_sat16(uint16_t v) { return (v == UINT16_MAX) ? v : (uint16_t)(v + 1u); }
static uint32_t inc_sat32(uint32_t v) { return (v == UINT32_MAX) ? v : v + 1u; }

void gear_batch_fw_init(gear_batch_fw_t *fw, uint16_t timeout_ticks, uint16_t resume_frames)
{
    memset(fw, 0, sizeof *fw);
    fw->sup = SUP_LOST;
    fw->mode = (uint32_t)GEAR_MODE_OFF;
    fw->timeout_ticks = timeout_ticks;
    fw->resume_frames = resume_frames;
}

void gear_batch_fw_state_frame(gear_batch_fw_t *fw, uint8_t counter, uint16_t seq, int32_t x_raw, int32_t y_raw)
{
    const uint8_t c = (uint8_t)(counter & 0x0Fu);
    const bool was_synced = fw->synced;
    const uint16_t want = (uint16_t)((fw->last_seq + 1u) % SEQ_MOD);
    bool in_order = true; /* SYNC or OK */
    if (fw->synced) {
        const uint8_t delta = (uint8_t)((uint8_t)(c - fw->last_counter) & 0x0Fu);
        if (delta == 0u) { /* REPEAT: the reference stays */
            fw->rejected = inc_sat32(fw->rejected);
            fw->good_run = 0u;
            return;
        }
        in_order = (delta == 1u);
    }
    fw->last_counter = c;
    fw->synced = true;
    if (in_order && was_synced && ((seq % SEQ_MOD) != want)) {
        in_order = false; /* gear_e2e_rx_check_seq: the sequence does not follow */
    }
    fw->last_seq = (uint16_t)(seq % SEQ_MOD);
    if (!in_order) { /* JUMP: the references moved */
        fw->rejected = inc_sat32(fw->rejected);
        fw->good_run = 0u;
        return;
    }
    fw->fresh = true;
    if (fw->sup != SUP_OK) {
        fw->good_run = inc_sat16(fw->good_run);
        fw->sup = (fw->good_run >= fw->resume_frames) ? SUP_OK : SUP_RECOVERING;
    }
    fw->x_raw = x_raw;
    fw->y_raw = y_raw;
}

/* gear_app's control_step. */
static int32_t control_step(gear_batch_fw_t *fw, gear_ctrl_t *ctrl, int32_t w_raw, uint16_t *flags)
{
    gear_ctrl_in_t in;
    gear_ctrl_out_t out = {0};
    in.x = gear_num_from_raw(fw->x_raw);
    in.y = gear_num_from_raw(fw->y_raw);
    in.w = gear_num_from_raw(w_raw);
    in.u_applied = gear_num_from_raw(fw->u_raw);
    const int rc = gear_ctrl_step(ctrl, &in, &out);
    if ((rc != 0) && (rc != -GEAR_ENONFINITE)) {
        *flags = GEAR_FLAG_FAULT;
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

int32_t gear_batch_fw_tick(gear_batch_fw_t *fw, gear_ctrl_t *ctrl, uint32_t k, uint32_t controller,
                           uint32_t engage_k, int32_t w_raw)
{
    const bool fresh = fw->fresh;
    fw->fresh = false;
    if (fresh) {
        fw->stale_ticks = 0u;
    } else {
        fw->stale_ticks = inc_sat16(fw->stale_ticks);
        if ((fw->stale_ticks >= fw->timeout_ticks) && (fw->sup != SUP_LOST)) {
            fw->timeouts = inc_sat32(fw->timeouts);
            fw->good_run = 0u;
            fw->sup = SUP_LOST;
            fw->synced = false; /* gear_e2e_rx_reset */
            fw->last_counter = 0u;
            fw->last_seq = 0u;
        }
    }
    if ((k % CMD_EVERY) == 0u) { /* the GearCommand frame of this sample */
        fw->enabled = (k >= engage_k);
    }
    const bool cmd_ok = (k >= CMD_EVERY); /* its second frame makes the channel OK */
    const uint32_t mode =
        ((fw->sup == SUP_OK) && cmd_ok && fw->enabled) ? controller : (uint32_t)GEAR_MODE_OFF;
    if (mode != fw->mode) {
        (void)gear_ctrl_set_mode(ctrl, (gear_mode_t)mode);
        fw->mode = mode;
    }
    fw->flags = 0u;
    if (mode == (uint32_t)GEAR_MODE_OFF) {
        fw->u_raw = 0;
    } else if (fresh) {
        uint16_t flags = 0u;
        fw->u_raw = control_step(fw, ctrl, w_raw, &flags);
        fw->flags = flags;
        if ((flags & GEAR_FLAG_FAULT) != 0u) {
            fw->ctrl_faults = inc_sat32(fw->ctrl_faults);
        }
    } else {
        /* a stale tick within the timeout: the last torque is held */
    }
    return fw->u_raw;
}

/* ---- 6. one sample of the loop (sil/loop.py's OfflineLoop.step) ---- */

typedef struct {
    double x, y;
    int32_t w_raw; /* the reference of the last GearCommand frame, counts */
    gear_batch_fw_t fw;
    act_t act;
    gear_ctrl_t ctrl;
} loop_t;

struct gear_batch_work {
    loop_t ref;
    loop_t pert;
    scratch_t sc;
    cos_cache_t cc;
    double mem_ref[GEAR_BATCH_MEMORY_MAX];
    double mem_pert[GEAR_BATCH_MEMORY_MAX];
};

uint32_t gear_batch_work_size(void) { return (uint32_t)sizeof(gear_batch_work_t); }

typedef struct {
    const gear_batch_cfg_t *cfg;
    plant_t plant;
    act_run_t act;
    uint32_t engage_k;
    bool timing_plain; /* no jitter, no loss: the arrival is apply_offset */
} run_t;

typedef struct {
    double u_cmd, u_applied, arrival;
    bool fw_saturated, act_saturated, state_lost, torque_lost;
} sample_t;

static int32_t state_raw(double v)
{
    double r = to_counts(v, STATE_LSB);
    r = (r < -STATE_RAW_MAX) ? -STATE_RAW_MAX : ((r > STATE_RAW_MAX) ? STATE_RAW_MAX : r);
    return (int32_t)r;
}

/* The torque frame's arrival offset inside sample k; NaN when it never arrives. */
static double arrival_offset(const run_t *r, uint32_t k)
{
    const gear_batch_timing_cfg_t *t = &r->cfg->timing;
    if (r->timing_plain) {
        return t->apply_offset;
    }
    if ((t->p_loss_torque > 0.0) && (gear_batch_uniform(t->seed, 1u, k) < t->p_loss_torque)) {
        return NAN;
    }
    double off = t->apply_offset;
    switch (t->jitter) {
    case GEAR_BATCH_JITTER_UNIFORM:
        off = t->apply_offset + t->jitter_tau * gear_batch_uniform(t->seed, 0u, k);
        break;
    case GEAR_BATCH_JITTER_EXPONENTIAL:
        off = t->apply_offset - t->jitter_tau * log1p(-gear_batch_uniform(t->seed, 0u, k));
        break;
    case GEAR_BATCH_JITTER_TRACE:
        off = t->latency_tau[(uint32_t)(((uint64_t)t->latency_start + k) % t->latency_n)];
        if (isnan(off)) {
            return NAN;
        }
        break;
    default:
        break;
    }
    return (off > t->offset_max_tau) ? t->offset_max_tau : ((off < 0.0) ? 0.0 : off);
}

/* The reference at tau: the last step whose time has come ("tau >= t - 1e-9"). */
static double reference_at(const gear_batch_cfg_t *cfg, double tau)
{
    double w = cfg->reference;
    for (uint32_t i = 0u; i < cfg->ref_steps; i++) {
        if (tau >= cfg->ref_step_tau[i] - 1e-9) {
            w = cfg->ref_step_w[i];
        }
    }
    return w;
}

static int loop_step(const run_t *r, gear_batch_work_t *w, loop_t *s, uint32_t k, sample_t *out)
{
    const gear_batch_cfg_t *cfg = r->cfg;
    const double tau = (double)k * SAMPLE_TIME;
    if ((k % CMD_EVERY) == 0u) { /* the GearCommand frame carries the reference of its time */
        s->w_raw = (int32_t)to_counts(reference_at(cfg, tau), STATE_LSB);
    }
    const bool state_lost = (cfg->timing.p_loss_state > 0.0) &&
                            (gear_batch_uniform(cfg->timing.seed, 2u, k) < cfg->timing.p_loss_state);
    if (!state_lost) {
        gear_batch_fw_state_frame(&s->fw, (uint8_t)(k & 0x0Fu), (uint16_t)(k % SEQ_MOD), state_raw(s->x),
                                  state_raw(s->y));
    }
    const int32_t u_raw = gear_batch_fw_tick(&s->fw, &s->ctrl, k, cfg->controller, r->engage_k, s->w_raw);
    const double u_cmd = (double)u_raw * TORQUE_LSB;
    const double off = arrival_offset(r, k);
    bool clipped = false;
    if (!isnan(off)) {
        const int rc = act_command(&r->act, &s->act, tau + off, u_cmd, &clipped);
        if (rc != 0) {
            return rc;
        }
    }
    double u0 = 0.0;
    double mean = 0.0;
    uint32_t nch = 0u;
    act_advance(&r->act, &s->act, &w->sc, tau, &u0, &nch, &mean);
    const int rc = advance_sample(&r->plant, &w->cc, tau, &s->x, &s->y, u0, w->sc.off, w->sc.val, nch);
    if (rc != 0) {
        return rc;
    }
    if (!((fabs(s->x) < 1e6) && (fabs(s->y) < 1e6))) {
        return -GEAR_BATCH_EDIVERGED;
    }
    out->u_cmd = u_cmd;
    out->u_applied = mean;
    out->arrival = off;
    out->fw_saturated = (s->fw.flags & GEAR_FLAG_SATURATED) != 0u;
    out->act_saturated = clipped;
    out->state_lost = state_lost;
    out->torque_lost = isnan(off);
    return 0;
}

/* ---- 7. Benettin on the loop (sil/loop.py's exponent_window and LoopPair.rescale) ---- */

static void perturb(loop_t *pert, const loop_t *ref, double d0)
{
    *pert = *ref;
    pert->x += d0 / sqrt(2.0);
    pert->y += d0 / sqrt(2.0);
}

static int32_t scale_int(int32_t ref, int32_t pert, double factor)
{
    return ref + (int32_t)rint(factor * (double)(pert - ref)); /* ref + round(factor * (pert - ref)) */
}

/* pert := ref + factor * (pert - ref) over the whole loop state. */
static void scale_into(gear_batch_work_t *w, const loop_t *ref, loop_t *pert, double factor)
{
    pert->x = ref->x + factor * (pert->x - ref->x);
    pert->y = ref->y + factor * (pert->y - ref->y);
    pert->fw.u_raw = scale_int(ref->fw.u_raw, pert->fw.u_raw, factor);
    pert->fw.x_raw = scale_int(ref->fw.x_raw, pert->fw.x_raw, factor);
    pert->fw.y_raw = scale_int(ref->fw.y_raw, pert->fw.y_raw, factor);
    const act_t *ra = &ref->act;
    act_t *pa = &pert->act;
    pa->u = ra->u + factor * (pa->u - ra->u);
    pa->target = ra->target + factor * (pa->target - ra->target);
    pa->u_dot = ra->u_dot + factor * (pa->u_dot - ra->u_dot);
    pa->r_slewed = ra->r_slewed + factor * (pa->r_slewed - ra->r_slewed);
    for (uint32_t i = 0u; (i < pa->count) && (i < ra->count); i++) {
        const cmd_t *rc = &ra->q[(ra->head + i) % GEAR_BATCH_PENDING_MAX];
        cmd_t *pc = act_at(pa, i);
        pc->t_eff = rc->t_eff;
        pc->r = rc->r + factor * (pc->r - rc->r);
    }
    const unsigned n = gear_ctrl_memory_size(&ref->ctrl);
    if ((n == 0u) || (n > GEAR_BATCH_MEMORY_MAX)) {
        return;
    }
    (void)gear_ctrl_memory_get(&ref->ctrl, w->mem_ref, n);
    (void)gear_ctrl_memory_get(&pert->ctrl, w->mem_pert, n);
    bool differ = false;
    for (unsigned i = 0u; i < n; i++) {
        differ = differ || !same(w->mem_ref[i], w->mem_pert[i]);
    }
    if (differ) {
        for (unsigned i = 0u; i < n; i++) {
            w->mem_pert[i] = w->mem_ref[i] + factor * (w->mem_pert[i] - w->mem_ref[i]);
        }
        (void)gear_ctrl_memory_set(&pert->ctrl, w->mem_pert, n);
    }
}

/* ---- 8. configuration ---- */

enum {
    F_NONE = 0,
    F_EPS, F_F_M, F_OMEGA_E, F_MU, F_PHI_E, F_F_E, F_X0, F_Y0,
    F_METHOD, F_SUBSTEPS, F_H,
    F_CONTROLLER, F_GPC_D, F_GPC_LAMBDA, F_GPC_X_GAIN, F_SMC_K, F_SMC_PHI,
    F_ENGAGE, F_DURATION, F_REFERENCE, F_REF_STEPS,
    F_DYNAMICS, F_PIECES, F_DELAY, F_BANDWIDTH, F_RATE, F_U_MAX, F_FRAME_LSB, F_DAC_LSB,
    F_NATURAL, F_DAMPING, F_DEADBAND, F_HYSTERESIS,
    F_JITTER, F_LATENCY, F_TIMEOUT, F_RESUME, F_APPLY_OFFSET, F_JITTER_TAU, F_OFFSET_MAX,
    F_P_LOSS_TORQUE, F_P_LOSS_STATE,
    F_LYAPUNOV, F_WINDOW, F_ALIGN, F_D0, F_RENORM,
    F_COUNT
};

static const char *const field_names[F_COUNT] = {
    "", "eps", "f_m", "omega_e", "mu", "phi_e", "f_e", "x0", "y0",
    "method", "substeps", "h",
    "controller", "gpc_d", "gpc_lambda", "gpc_x_gain", "smc_k", "smc_phi",
    "engage", "duration", "reference", "reference_steps",
    "dynamics", "pieces", "delay", "bandwidth_hz", "rate_limit", "u_max", "frame_lsb", "dac_lsb",
    "natural_hz", "damping", "deadband", "hysteresis",
    "jitter", "latency_tau", "state_timeout_ticks", "state_resume_frames", "apply_offset", "jitter_tau",
    "offset_max_tau", "p_loss_torque", "p_loss_state",
    "lyapunov", "window_tau", "lyap_align_tau", "lyap_d0", "lyap_renorm_tau",
};

const char *gear_batch_field_name(int32_t field)
{
    return ((field > 0) && (field < F_COUNT)) ? field_names[field] : "";
}

static bool in(double v, double lo, double hi) { return isfinite(v) && (v >= lo) && (v <= hi); }
static bool in_or_inf(double v, double lo, double hi) { return (isinf(v) && (v > 0.0)) || in(v, lo, hi); }
static bool tuning_ok(double v) { return isnan(v) || in(v, 0.0, 1e6); }

static bool ref_steps_ok(const gear_batch_cfg_t *c)
{
    if (c->ref_steps > GEAR_BATCH_REF_STEPS_MAX) {
        return false;
    }
    for (uint32_t i = 0u; i < c->ref_steps; i++) {
        if (!in(c->ref_step_tau[i], 0.0, 1e6) || !in(c->ref_step_w[i], -5.0, 5.0) ||
            ((i > 0u) && (c->ref_step_tau[i] < c->ref_step_tau[i - 1u]))) {
            return false;
        }
    }
    return true;
}

/* 0, or the first bad field. */
static int32_t check_cfg(const gear_batch_cfg_t *c)
{
    const gear_batch_act_cfg_t *a = &c->act;
    const gear_batch_timing_cfg_t *t = &c->timing;
    const struct {
        bool ok;
        int32_t field;
    } checks[] = {
        {in(c->eps, 0.0, 1.0), F_EPS},
        {in(c->f_m, -1e3, 1e3), F_F_M},
        {in(c->omega_e, 0.0, 1e3) && (c->omega_e > 0.0), F_OMEGA_E},
        {in(c->mu, 0.0, 1e3), F_MU},
        {in(c->phi_e, -2.0 * PI, 2.0 * PI), F_PHI_E},
        {in(c->f_e, 0.0, 1e3), F_F_E},
        {in(c->x0, -5.0, 5.0), F_X0},
        {in(c->y0, -5.0, 5.0), F_Y0},
        {c->method <= (uint32_t)GEAR_BATCH_EULER, F_METHOD},
        {(c->substeps >= 1u) && (c->substeps <= 10000u), F_SUBSTEPS},
        {in(c->h, 0.0, 10.0) && (c->h > 0.0), F_H},
        {c->controller <= 2u, F_CONTROLLER},
        {c->gpc_d <= (int32_t)GEAR_GPC_D_MAX, F_GPC_D},
        {tuning_ok(c->gpc_lambda), F_GPC_LAMBDA},
        {tuning_ok(c->gpc_x_gain), F_GPC_X_GAIN},
        {tuning_ok(c->smc_k), F_SMC_K},
        {tuning_ok(c->smc_phi), F_SMC_PHI},
        {in(c->engage_tau, 0.0, 1e6), F_ENGAGE},
        {in(c->duration_tau, SAMPLE_TIME, 1e6), F_DURATION},
        {in(c->reference, -5.0, 5.0), F_REFERENCE},
        {ref_steps_ok(c), F_REF_STEPS},
        {a->dynamics <= (uint32_t)GEAR_BATCH_SECOND_ORDER, F_DYNAMICS},
        {(a->pieces >= 1u) && (a->pieces <= GEAR_BATCH_PIECES_MAX), F_PIECES},
        {in(a->delay, 0.0, 10.0), F_DELAY},
        {in_or_inf(a->bandwidth_hz, 1e-3, 1e9) &&
             ((a->dynamics != (uint32_t)GEAR_BATCH_SECOND_ORDER) || isinf(a->bandwidth_hz)),
         F_BANDWIDTH},
        {in_or_inf(a->rate_limit, 1e-6, 1e12), F_RATE},
        {in(a->u_max, 1e-6, 1e6), F_U_MAX},
        {in(a->frame_lsb, 1e-12, 1.0), F_FRAME_LSB},
        {in(a->dac_lsb, 0.0, 1.0) && (is_zero(a->dac_lsb) || (a->dac_lsb >= a->frame_lsb)), F_DAC_LSB},
        {in(a->natural_hz, 0.1, 1e5), F_NATURAL},
        {in(a->damping, 0.05, 5.0), F_DAMPING},
        {in(a->deadband, 0.0, a->u_max) && (a->deadband < a->u_max), F_DEADBAND},
        {in(a->hysteresis, 0.0, a->u_max), F_HYSTERESIS},
        {t->jitter <= (uint32_t)GEAR_BATCH_JITTER_TRACE, F_JITTER},
        {(t->jitter != (uint32_t)GEAR_BATCH_JITTER_TRACE) || ((t->latency_tau != NULL) && (t->latency_n > 0u)),
         F_LATENCY},
        {(t->state_timeout_ticks >= 1u) && (t->state_timeout_ticks <= 10000u), F_TIMEOUT},
        {(t->state_resume_frames >= 1u) && (t->state_resume_frames <= 10000u), F_RESUME},
        {in(t->offset_max_tau, 0.0, 0.1) && (t->offset_max_tau > 0.0), F_OFFSET_MAX},
        {in(t->apply_offset, 0.0, t->offset_max_tau), F_APPLY_OFFSET},
        {in(t->jitter_tau, 0.0, 1.0), F_JITTER_TAU},
        {in(t->p_loss_torque, 0.0, 1.0), F_P_LOSS_TORQUE},
        {in(t->p_loss_state, 0.0, 1.0), F_P_LOSS_STATE},
        {c->lyapunov <= 1u, F_LYAPUNOV},
        {in(c->window_tau, SAMPLE_TIME, c->duration_tau), F_WINDOW},
        {in(c->lyap_align_tau, 0.0, 1e6), F_ALIGN},
        {in(c->lyap_d0, 0.0, 1.0) && (c->lyap_d0 > 0.0), F_D0},
        {in(c->lyap_renorm_tau, SAMPLE_TIME, 1e3), F_RENORM},
    };
    for (size_t i = 0u; i < sizeof checks / sizeof checks[0]; i++) {
        if (!checks[i].ok) {
            return checks[i].field;
        }
    }
    return F_NONE;
}

void gear_batch_default_cfg(gear_batch_cfg_t *cfg)
{
    memset(cfg, 0, sizeof *cfg);
    cfg->eps = 0.01;
    cfg->f_m = 1.0;
    cfg->omega_e = 0.5;
    cfg->mu = 9.0;
    cfg->phi_e = 0.0;
    cfg->f_e = 30.0;
    cfg->x0 = 0.01;
    cfg->y0 = 0.01;
    cfg->method = (uint32_t)GEAR_BATCH_RK4;
    cfg->substeps = 4u;
    cfg->h = SAMPLE_TIME;
    cfg->controller = (uint32_t)GEAR_MODE_GPC;
    cfg->gpc_d = -1;
    cfg->gpc_lambda = NAN;
    cfg->gpc_x_gain = NAN;
    cfg->smc_k = NAN;
    cfg->smc_phi = NAN;
    cfg->engage_tau = 500.0;
    cfg->duration_tau = 1500.0;
    cfg->reference = 0.0;
    cfg->act.dynamics = (uint32_t)GEAR_BATCH_FIRST_ORDER;
    cfg->act.pieces = 4u;
    cfg->act.delay = 0.0005;
    cfg->act.bandwidth_hz = 200.0;
    cfg->act.rate_limit = 400.0;
    cfg->act.u_max = 4.0;
    cfg->act.frame_lsb = TORQUE_LSB;
    cfg->act.dac_lsb = 0.0;
    cfg->act.natural_hz = 100.0;
    cfg->act.damping = 0.7;
    cfg->timing.jitter = (uint32_t)GEAR_BATCH_JITTER_NONE;
    cfg->timing.state_timeout_ticks = 3u;
    cfg->timing.state_resume_frames = 5u;
    cfg->timing.apply_offset = 0.0005;
    cfg->timing.offset_max_tau = 0.1;
    cfg->lyapunov = 1u;
    cfg->window_tau = 500.0;
    cfg->lyap_align_tau = 50.0;
    cfg->lyap_d0 = 1e-3;
    cfg->lyap_renorm_tau = 1.0;
}

static void setup_act(act_run_t *ar, const gear_batch_act_cfg_t *c)
{
    memset(ar, 0, sizeof *ar);
    ar->c = *c;
    ar->tc = isinf(c->bandwidth_hz) ? 0.0 : 1.0 / (2.0 * PI * c->bandwidth_hz);
    ar->rate_inf = isinf(c->rate_limit);
    ar->rate_tc = ar->rate_inf ? 0.0 : c->rate_limit * ar->tc;
    for (uint32_t i = 1u; i < c->pieces; i++) {
        ar->grid[i] = SAMPLE_TIME * (double)i / (double)c->pieces; /* "dt * i / p.pieces" */
    }
    ar->wn = 2.0 * PI * c->natural_hz;
    ar->zeta = c->damping;
    const double zeta = ar->zeta;
    ar->sig = zeta * ar->wn;
    if (zeta < 1.0) {
        ar->damping_case = 0u;
        ar->wd = ar->wn * sqrt(1.0 - zeta * zeta);
    } else if (same(zeta, 1.0)) {
        ar->damping_case = 1u;
    } else {
        ar->damping_case = 2u;
        ar->root = sqrt(zeta * zeta - 1.0);
        ar->wh = ar->wn * ar->root;
    }
}

static pthread_mutex_t init_lock = PTHREAD_MUTEX_INITIALIZER;

/* The controller as sil/core.py's configure sets it (gear_fw's --gpc-* / --smc-* options). */
static int init_ctrl(const gear_batch_cfg_t *cfg, gear_ctrl_t *ctrl)
{
    gear_ctrl_cfg_t cc;
    gear_ctrl_default_cfg(&cc);
    if (cfg->gpc_d >= 0) {
        cc.gpc.d = (uint8_t)cfg->gpc_d;
        cc.gpc.n1 = 0u; /* N1 = d + 1 */
    }
    if (!isnan(cfg->gpc_lambda)) {
        cc.gpc.lambda = cfg->gpc_lambda;
    }
    if (!isnan(cfg->gpc_x_gain)) {
        cc.gpc.x_gain = cfg->gpc_x_gain;
    }
    if (!isnan(cfg->smc_k)) {
        cc.smc.k = cfg->smc_k;
    }
    if (!isnan(cfg->smc_phi)) {
        cc.smc.phi = cfg->smc_phi;
    }
    (void)pthread_mutex_lock(&init_lock); /* gear_gpc_init's design workspace is static */
    const int rc = gear_ctrl_init(ctrl, &cc);
    (void)pthread_mutex_unlock(&init_lock);
    return rc;
}

/* ---- 9. the run ---- */

typedef struct {
    double x_min, x_max, y_min, y_max, x_sum, y_sum, ucmd_sq, ucmd_peak, uapp_sq, uapp_peak;
    uint32_t n, sat, fw_sat, act_sat;
} window_t;

static void window_add(window_t *wd, double x, double y, const sample_t *s)
{
    if (wd->n == 0u) {
        wd->x_min = x;
        wd->x_max = x;
        wd->y_min = y;
        wd->y_max = y;
    }
    wd->x_min = (x < wd->x_min) ? x : wd->x_min;
    wd->x_max = (x > wd->x_max) ? x : wd->x_max;
    wd->y_min = (y < wd->y_min) ? y : wd->y_min;
    wd->y_max = (y > wd->y_max) ? y : wd->y_max;
    wd->x_sum += x;
    wd->y_sum += y;
    wd->ucmd_sq += s->u_cmd * s->u_cmd;
    wd->uapp_sq += s->u_applied * s->u_applied;
    wd->ucmd_peak = (fabs(s->u_cmd) > wd->ucmd_peak) ? fabs(s->u_cmd) : wd->ucmd_peak;
    wd->uapp_peak = (fabs(s->u_applied) > wd->uapp_peak) ? fabs(s->u_applied) : wd->uapp_peak;
    wd->fw_sat += s->fw_saturated ? 1u : 0u;
    wd->act_sat += s->act_saturated ? 1u : 0u;
    wd->sat += (s->fw_saturated || s->act_saturated) ? 1u : 0u;
    wd->n++;
}

static void window_result(const window_t *wd, gear_batch_result_t *res)
{
    res->window_samples = wd->n;
    if (wd->n == 0u) {
        return;
    }
    const double n = (double)wd->n;
    res->x_half_pp = (wd->x_max - wd->x_min) / 2.0;
    res->y_half_pp = (wd->y_max - wd->y_min) / 2.0;
    res->x_mean = wd->x_sum / n;
    res->y_mean = wd->y_sum / n;
    res->u_cmd_rms = sqrt(wd->ucmd_sq / n);
    res->u_cmd_peak = wd->ucmd_peak;
    res->u_applied_rms = sqrt(wd->uapp_sq / n);
    res->u_applied_peak = wd->uapp_peak;
    res->saturated_samples = wd->sat;
    res->fw_saturated_samples = wd->fw_sat;
    res->act_saturated_samples = wd->act_sat;
    res->saturated_share = (double)wd->sat / n;
}

static void put(double *a, uint32_t k, double v)
{
    if (a != NULL) {
        a[k] = v;
    }
}

int gear_batch_run(const gear_batch_cfg_t *cfg, gear_batch_work_t *work, gear_batch_trace_t *trace,
                   gear_batch_result_t *res)
{
    if ((cfg == NULL) || (work == NULL) || (res == NULL)) {
        return -GEAR_BATCH_EINVAL;
    }
    memset(res, 0, sizeof *res);
    res->lyapunov = NAN;
    const int32_t bad = check_cfg(cfg);
    if (bad != F_NONE) {
        res->bad_field = bad;
        res->status = -GEAR_BATCH_EINVAL;
        return res->status;
    }
    run_t r;
    memset(&r, 0, sizeof r);
    r.cfg = cfg;
    r.plant.damping = 2.0 * cfg->eps * cfg->mu;
    r.plant.bias = cfg->eps * cfg->f_m;
    r.plant.amp = cfg->eps * cfg->f_e * pow(cfg->omega_e, 2.0); /* "omega_e**2" */
    r.plant.omega = cfg->omega_e;
    r.plant.phi = cfg->phi_e;
    r.plant.rk4 = (cfg->method == (uint32_t)GEAR_BATCH_RK4);
    r.plant.step = r.plant.rk4 ? cfg->h / (double)cfg->substeps : cfg->h;
    setup_act(&r.act, &cfg->act);
    r.engage_k = (uint32_t)rint(cfg->engage_tau / SAMPLE_TIME);
    r.timing_plain = (cfg->timing.jitter == (uint32_t)GEAR_BATCH_JITTER_NONE) &&
                     is_zero(cfg->timing.p_loss_torque);

    gear_batch_work_t *w = work;
    w->cc.key = UINT64_MAX; /* a NaN pattern no argument has */
    w->cc.val = NAN;
    loop_t *ref = &w->ref;
    loop_t *pert = &w->pert;
    memset(&ref->act, 0, offsetof(act_t, q));
    ref->x = cfg->x0;
    ref->y = cfg->y0;
    ref->w_raw = 0;
    gear_batch_fw_init(&ref->fw, cfg->timing.state_timeout_ticks, cfg->timing.state_resume_frames);
    if (init_ctrl(cfg, &ref->ctrl) != 0) {
        res->status = -GEAR_BATCH_ECTRL;
        return res->status;
    }

    const uint32_t n = (uint32_t)rint(cfg->duration_tau / SAMPLE_TIME);
    const double t0_window = cfg->duration_tau - cfg->window_tau;
    const uint32_t n0 = (uint32_t)rint(t0_window / SAMPLE_TIME);
    const bool lyap = (cfg->lyapunov != 0u);
    const uint32_t align = (uint32_t)rint(cfg->lyap_align_tau / SAMPLE_TIME);
    const uint32_t na = (n0 > align) ? n0 - align : 0u;
    const uint32_t every_r = (uint32_t)rint(cfg->lyap_renorm_tau / SAMPLE_TIME);
    const uint32_t every = (every_r > 1u) ? every_r : 1u;
    const double d0 = cfg->lyap_d0;
    double log_sum = 0.0;
    uint32_t measured = 0u;
    window_t wd;
    memset(&wd, 0, sizeof wd);
    if (trace != NULL) {
        trace->lyap_running_n = 0u;
    }
    int rc = 0;
    uint32_t k = 0u;
    for (; k < n; k++) {
        if (lyap && (k == na)) {
            perturb(pert, ref, d0);
        }
        const double x = ref->x;
        const double y = ref->y;
        sample_t s;
        rc = loop_step(&r, w, ref, k, &s);
        if (rc != 0) {
            break;
        }
        if (trace != NULL) {
            put(trace->x, k, x);
            put(trace->y, k, y);
            put(trace->u_cmd, k, s.u_cmd);
            put(trace->u_applied, k, s.u_applied);
            put(trace->arrival, k, s.arrival);
        }
        res->state_lost += s.state_lost ? 1u : 0u;
        res->torque_lost += s.torque_lost ? 1u : 0u;
        if (k >= n0) {
            window_add(&wd, x, y, &s);
        }
        if (!lyap || (k < na)) {
            continue;
        }
        sample_t sp;
        rc = loop_step(&r, w, pert, k, &sp);
        if (rc == -GEAR_BATCH_EDIVERGED) {
            rc = 0; /* the copy blew up: restart it, as benettin_window does for a non-finite d */
            perturb(pert, ref, d0);
            res->lyap_restarts++;
            continue;
        }
        if (rc != 0) {
            break;
        }
        if (((k + 1u - na) % every) != 0u) {
            continue;
        }
        const double d = gear_batch_hypot(pert->x - ref->x, pert->y - ref->y);
        if (is_zero(d) || !isfinite(d)) {
            perturb(pert, ref, d0);
            res->lyap_restarts++;
            continue;
        }
        if (k + 1u > n0) {
            log_sum += log(d / d0);
            measured += every;
            res->lyap_renorms++;
            if ((trace != NULL) && (trace->lyap_running != NULL) &&
                (trace->lyap_running_n < trace->lyap_running_cap)) {
                trace->lyap_running[trace->lyap_running_n++] = log_sum / ((double)measured * SAMPLE_TIME);
            }
        }
        scale_into(w, ref, pert, d0 / d);
    }
    res->samples = k;
    res->status = rc;
    window_result(&wd, res);
    res->lyap_tau = (double)measured * SAMPLE_TIME;
    if (lyap && (measured > 0u)) {
        res->lyapunov = log_sum / res->lyap_tau;
    }
    res->state_rejected = ref->fw.rejected;
    res->timeouts = ref->fw.timeouts;
    res->ctrl_faults = ref->fw.ctrl_faults;
    return rc;
}

uint32_t gear_batch_abi(unsigned what)
{
    switch (what) {
    case 0u:
        return gear_core_abi(0u);
    case 1u:
        return (uint32_t)sizeof(gear_batch_cfg_t);
    case 2u:
        return (uint32_t)sizeof(gear_batch_result_t);
    case 3u:
        return (uint32_t)sizeof(gear_batch_trace_t);
    case 4u:
        return (uint32_t)sizeof(gear_batch_act_cfg_t);
    case 5u:
        return (uint32_t)sizeof(gear_batch_timing_cfg_t);
    case 6u:
        return GEAR_BATCH_PIECES_MAX;
    case 7u:
        return GEAR_BATCH_PENDING_MAX;
    default:
        return 0u;
    }
}
