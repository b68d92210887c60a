/*
 * gear_gpc.h: Generalized Predictive Control (Clarke, Mohtadi and Tuffs 1987; seed paper sec. 3).
 *
 * Model (CARIMA, C = 1):   A(z^-1) y(t) = z^-d B(z^-1) u(t-1) + e(t) / Delta,   Delta = 1 - z^-1
 * Cost:  J = sum_{j=N1..N2} (yhat(t+j|t) - w)^2 + lambda * sum_{i=0..Nu-1} du(t+i)^2
 *
 * Design (gear_gpc_design, double precision, at init only): Diophantine recursion for E_j, F_j
 * (paper eqs. 15-17, with Atilde = Delta*A), G_j = E_j z^-d B, the Nu x Nrows matrix
 * K = (G^T G + lambda I)^-1 G^T, and the free response folded into each row:
 *
 *   du_i(t) = kw_i*(w - y(t)) + sum_{k=1..na} kdy_i[k-1]*(y(t-k+1) - y(t-k))
 *                             + sum_{m=1..nb+d} kdu_i[m-1]*du(t-m)            (i = 0..Nu-1)
 *
 * Row 0 is the receding-horizon law. It is the textbook sum
 *   du(t) = kw*w + sum_{k=0..na} ky[k]*y(t-k) + sum_m kdu[m-1]*du(t-m),
 *   ky[k] = -sum_r K[0][r]*f_{j_r,k},  kdu[m-1] = -sum_r K[0][r]*g_{j_r, j_r+m-1},  kw = sum_r K[0][r],
 * rewritten with y differences (sum_k ky[k] = -kw because F_j(1) = 1), which removes the
 * cancellation of the large ky (|ky| ~ 2e2..4e2 against kw ~ 2.6) against each other, and run in
 * transposed direct form (gear_gpc_t below): with the paper's model and d = 0 the step is
 * 5 multiply-adds and one state, kw*(w - x_gain*x - y) + kdy0*dy + kdu0*du(t-1) + st.
 * Defaults (lambda = 0.1, x_gain = 0.2): kw = 2.6047, ky = [-208.97, 386.66, -180.30],
 * kdu = [1.8046].
 *
 * Constraints (optional): |u(t+i)| <= u_max and |du(t+i)| <= du_max for i = 0..Nu-1, as a QP in
 * the Nu increments solved by Hildreth's dual coordinate method on 2*Nu two-sided, normalised
 * constraints, warm-started from the previous step's multipliers, at most qp_iter_max sweeps.
 * The dual matrix is never formed: the prefix sums of the primal correction v = H^-1 A' D mu
 * are kept instead (a constraint's value is one or two of them), so a coordinate costs Nu + 2
 * multiply-adds, a sweep 2*Nu*(Nu + 2); in the fixed build these sums are exact in int64.
 * The unconstrained solution is checked first and returned exactly when it is feasible. The
 * first move is finally clipped to both limits, so the limits hold even when the sweep budget
 * runs out (flagged GEAR_FLAG_QP_CAPPED).
 *
 * Why x_gain: B(z^-1) = b0*(1 - z^-1) has its zero at z = 1 (y = dx/dtau), which cancels the
 * controller's integrator 1/Delta. The loop then has a hidden mode at z = 1: the u level, i.e.
 * the x around which the loop settles, is set by history (with w = 0.001 for 500 tau, x parks at
 * about +0.53 and stays there) and the largest Lyapunov exponent is 0, not negative. The outer
 * loop w_eff = w - x_gain*x (x is measured anyway) moves that mode to exp(-x_gain*Ts):
 * x -> w/x_gain and the exponent becomes about -x_gain. x_gain = 0 is the paper's controller.
 * Cost: one multiply-add.
 *
 * Anti-windup: the caller passes the u that was actually applied (after saturation and
 * quantisation); the controller's memory (u level and past increments) is built from it.
 */
#ifndef GEAR_GPC_H
#define GEAR_GPC_H

#include <stdint.h>

#include "gear_num.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Configuration: physical units, double (read at init only). */
typedef struct {
    uint8_t na;                       /* degree of A, 1..GEAR_GPC_NA_MAX */
    uint8_t nb;                       /* degree of B, 0..GEAR_GPC_NB_MAX */
    double a[GEAR_GPC_NA_MAX + 1];    /* A(z^-1) = a[0] + a[1] z^-1 + ..., a[0] must be 1 */
    double b[GEAR_GPC_NB_MAX + 1];    /* B(z^-1) = b[0] + b[1] z^-1 + ..., multiplies u(t-1-d) */
    uint8_t d;                        /* extra dead time in samples, 0..GEAR_GPC_D_MAX */
    uint8_t n1;                       /* first costed prediction; 0 selects d+1 */
    uint8_t n2;                       /* last costed prediction, n1..GEAR_GPC_N2_MAX */
    uint8_t nu;                       /* control horizon, 1..min(GEAR_GPC_NU_MAX, rows) */
    double lambda;                    /* control weight (the paper's alpha), > 0 */
    double x_gain;                    /* outer x loop, [0, 10] 1/tau: tracks w - x_gain*x; 0 = paper */
    double u_max;                     /* |u| limit, (0, 8]. Applied as a clip when unconstrained */
    double du_max;                    /* |du| limit per sample, (0, 8] (used when constrained) */
    uint8_t constrained;              /* 0: unconstrained law + clip to u_max; 1: QP */
    uint16_t qp_iter_max;             /* sweep budget per step, 1..GEAR_GPC_QP_ITER_MAX */
} gear_gpc_cfg_t;

/* The design in double precision (what init converts to gear_real_t); exposed for tests. */
typedef struct {
    uint8_t rows;                                     /* N2 - N1 + 1 */
    uint8_t nu;
    uint8_t ndy;                                      /* na */
    uint8_t ndu;                                      /* nb + d */
    double k_row[GEAR_GPC_N2_MAX];                    /* first row of (G^T G + lambda I)^-1 G^T */
    double kw[GEAR_GPC_NU_MAX];                       /* sum of row i of K */
    double ky[GEAR_GPC_NU_MAX][GEAR_GPC_NY_MAX];      /* textbook coefficients of y(t-k); init
                                                         turns them into the y-difference gains
                                                         kdy[k-1] = -sum_{l>=k} ky[l] */
    double kdu[GEAR_GPC_NU_MAX][GEAR_GPC_NDU_MAX];    /* coefficients of du(t-m) */
    double hinv[GEAR_GPC_NU_MAX][GEAR_GPC_NU_MAX];    /* (G^T G + lambda I)^-1 */
} gear_gpc_design_t;

/* Controller state, gains and QP data; caller-owned, no heap.
 * Each control move's folded law runs in transposed direct form, so the step shifts no history:
 *   du_i(t) = kw_i*e(t) + kdy_i[0]*dy(t) + kdu_i[0]*da(t) + st_i[0]
 *   st_i[j](t+1) = kdy_i[j+1]*dy(t) + kdu_i[j+1]*da(t) + st_i[j+1](t)     (st_i[L] = 0)
 * with e = w - x_gain*x - y, dy(t) = y(t) - y(t-1), da(t) = u_applied(t-1) - u_applied(t-2) (the
 * applied increment), L = max(na, nb+d) - 1; k[i] = [kw, kdy[0], kdu[0], kdy[1], kdu[1], ...]
 * (zero-padded). With the paper's model and d = 0: 5 multiply-adds, one state. */
typedef struct {
    /* Field order: what the unconstrained step reads comes first, so that on Cortex-M every
     * access is one load with an immediate offset (VLDR reaches 1020 bytes). */
    uint8_t nu, nlag;  /* nlag = max(na, nb + d) */
    uint8_t nrows;     /* rows kept up to date: 1, or nu when constrained */
    uint8_t nc;        /* 2*nu when constrained, else 0 */
    uint8_t primed;    /* 0 until the first step after reset */
    uint8_t fast;      /* primed, unconstrained, nlag = 2: the specialised step applies */
    uint16_t qp_iter_max;
    gear_real_t u_max, du_max, x_gain;
    gear_real_t y_prev;
    gear_real_t u_prev;                                    /* last applied u */
    gear_real_t st[GEAR_GPC_NU_MAX][GEAR_GPC_NST_MAX + 1]; /* st[i][L] stays 0 (sentinel) */
#if GEAR_FIXED_POINT
    uint32_t half0;    /* 2^(shift[0]-1): row 0's rounding, when shift[0] <= 31 (else 0) */
    uint8_t shc0;      /* 32 - shift[0], for the fast path's 32-bit shift (shift[0] <= 31) */
    uint8_t shift[GEAR_GPC_NU_MAX];
    int32_t k[GEAR_GPC_NU_MAX][GEAR_GPC_NK_MAX];     /* mantissas, value = m * 2^-shift[i] */
    int32_t hw[GEAR_GPC_NC_MAX][GEAR_GPC_NU_MAX];    /* prefix sums of H^-1 a_c / s_c, 2^-hw_shift */
    int32_t inv_s[GEAR_GPC_NC_MAX];                  /* 1 / s_c, value = m * 2^-inv_s_shift */
    uint8_t hw_shift, inv_s_shift;
    int64_t hw_half, inv_s_half;                     /* 2^(shift-1): the QP's rounding terms */
#else
    gear_real_t k[GEAR_GPC_NU_MAX][GEAR_GPC_NK_MAX];
    gear_real_t hw[GEAR_GPC_NC_MAX][GEAR_GPC_NU_MAX]; /* prefix sums over i of (H^-1 a_c / s_c)_i */
    gear_real_t inv_s[GEAR_GPC_NC_MAX];               /* 1 / s_c, s_c = sqrt(a_c' H^-1 a_c) */
#endif
    uint16_t qp_flags, qp_iterations;                /* the last constrained step's result */
    gear_real_t mu[GEAR_GPC_NC_MAX];                 /* QP multipliers (warm start) */
#if GEAR_FIXED_POINT
    int64_t wv[GEAR_GPC_NU_MAX + 1];                 /* exact sum_c mu_c * hw[c] (Q27 + hw_shift) */
#else
    gear_real_t wv[GEAR_GPC_NU_MAX + 1];             /* prefix sums of v = H^-1 A' D mu */
#endif                                               /* (wv[0] = 0: sentinel; sums in 1..nu) */
} gear_gpc_t;

/* Per-step result details. */
typedef struct {
    gear_real_t du_unc;     /* the unconstrained first move */
    uint16_t iterations;    /* QP sweeps used (0: unconstrained solution feasible) */
    uint8_t saturated;      /* a limit changed the move */
    uint8_t capped;         /* the sweep budget ran out before convergence */
} gear_gpc_info_t;

/* Fills cfg with the defaults: exact ZOH model at Ts = 0.01 (a = [1, -1.99821827, 0.99820162],
 * b = [0.00999103, -0.00999103]), d = 0, N1 = d+1, N2 = 20, Nu = 5, lambda = 0.1, x_gain = 0.2,
 * unconstrained, u_max = 4 (torque frame range), du_max = 4, qp_iter_max = 12. */
void gear_gpc_default_cfg(gear_gpc_cfg_t *cfg);

/* Validates cfg and computes the design in double. Returns 0, -GEAR_EINVAL (cfg out of range),
 * -GEAR_ESINGULAR (G^T G + lambda I not positive definite). O(N2*(Nu^2 + na + nb + d) + Nu^3). */
int gear_gpc_design(const gear_gpc_cfg_t *cfg, gear_gpc_design_t *out);
/* Not reentrant (gear_gpc_design and gear_gpc_init): they share a file-scope workspace of
 * about 2.1 KB (the design and the Cholesky factor) instead of putting it on the stack; call
 * them from one thread at a time. The step and reset functions are reentrant per instance. */

/* Designs and loads gains and QP data, then resets the memory. Returns 0, -GEAR_EINVAL,
 * -GEAR_ESINGULAR or -GEAR_ERANGE (a gain does not fit the fixed-point format); on any error
 * *g is untouched. Uses floating point (soft-float on an FPU-less core): not for the 100 Hz path. */
int gear_gpc_init(gear_gpc_t *g, const gear_gpc_cfg_t *cfg);

/* Clears the memory (history, warm start), keeps the gains. */
void gear_gpc_reset(gear_gpc_t *g);

/* One control step: x, y measured state (y is the GPC output), w reference for y, u_applied
 * the u actually applied for the last command. Returns the new u. Bounded: unconstrained
 * 2*max(na, nb+d) + 1 MACs; constrained Nu times that plus at most qp_iter_max sweeps of
 * 2*Nu coordinates, each <= 2*Nu + 2 MACs. info may be NULL. No floating point in
 * the fixed build. Inputs are not checked for finiteness here (gear_ctrl_step does). */
gear_real_t gear_gpc_step(gear_gpc_t *g, gear_real_t x, gear_real_t y, gear_real_t w,
                          gear_real_t u_applied, gear_gpc_info_t *info);

#ifdef __cplusplus
}
#endif

#endif /* GEAR_GPC_H */
