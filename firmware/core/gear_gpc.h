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
 * Constraints (optional): |u(t+i)| <= u_max and |du(t+i)| <= du_max for i = 0..Nu-1, a QP in the
 * Nu increments U: min (U - U*)' H (U - U*), H = G'G + lambda I, U* the unconstrained moves.
 * The du row and the u row of the first move have the same normal, so they are merged into one
 * two-sided bound [max(-du_max, -u_max - u_prev), min(du_max, u_max - u_prev)]: 2*Nu - 1 rows.
 * Solver: a dual active-set method (Goldfarb-Idnani, in the form of DAQP: Arnstrom, Bemporad and
 * Axehill 2022) on the dual Hessian D = A H^-1 A', which is constant: init forms it once, a step
 * only moves the bounds (with u_prev) and U*. The solver keeps B = (D_WW)^-1 of the working set
 * W explicitly (packed, in the controller) and changes it by one rank-1 update per working-set
 * change (O(Nu^2), no factor re-formed), with the working set's optimum alongside; the primal
 * is formed from the multipliers only where a scan for the most violated row needs it (the rows
 * are unit vectors and prefix sums: one entry or one running sum per row). Start: the previous
 * step's working set when its optimum is dual feasible, else the ramp-and-hold set (every move
 * at its du bound towards the horizon's excess until the u bound is reached, then the u rows at
 * it; its B follows from H by additions), else cold. A constraint that is linearly dependent
 * on the working set (normalised pivot below 2^-10) is taken in by the dual step that drops a
 * blocking one. At most qp_iter_max working-set changes per step. Results:
 *   - finished within the cap: the first move is the exact optimum (to the build's rounding;
 *     tests/test_core_qp_oracle.py: within 1e-5 of quadprog and DAQP);
 *   - capped (GEAR_FLAG_QP_CAPPED): the first move of the last iterate, clipped to its bound, so
 *     |u| <= u_max and |du| <= du_max still hold; the working set is kept for the next step;
 *   - infeasible, |u_prev| > u_max + du_max (no move satisfies both limits, e.g. a bumpless
 *     engage above u_max or a tightened u_max): the move is du_max towards the u box,
 *     GEAR_FLAG_INFEASIBLE (and GEAR_FLAG_SATURATED) are set and the warm start is cleared.
 * The unconstrained solution is checked first and returned exactly when it is feasible. Nothing
 * persists from step to step but the working set (indices, sides, its B, and the count of B's
 * updates, which forces a fresh start after 48 of them so that B's rounding cannot accumulate):
 * no multiplier or sum can grow over time. Validated range: lambda >= 1e-3 (the smallest
 * normalised pivot of any independent working set is then >= 8e-3, 8x the dependence threshold,
 * for the default model; checked by enumeration in the tests); init refuses smaller lambda with
 * -GEAR_ERANGE when constrained.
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
    uint16_t qp_iter_max;             /* QP working-set changes per step, 1..GEAR_GPC_QP_ITER_MAX */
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
    double h[GEAR_GPC_NU_MAX][GEAR_GPC_NU_MAX];       /* G^T G + lambda I: the QP's Hessian */
} gear_gpc_design_t;

/* Controller state, gains and QP data; caller-owned, no heap.
 * Each control move's folded law runs in direct form on the stored differences:
 *   du_i(t) = k_e*(w - y) + k_x*x + sum_{k<na} kdy_i[k]*dy(t-k) + sum_{m<nb+d} kdu_i[m]*da(t-m)
 * with k_x = -x_gain*k_e folded in at init, dy(t) = y(t) - y(t-1), da(t) = u_applied(t-1) -
 * u_applied(t-2) (the applied increment). Fixed build: the products are exact in int64 and each
 * move is rounded once. With the paper's model and d = 0: 5 multiply-adds, 1 stored dy. */
#if GEAR_FIXED_POINT
typedef int32_t gear_qm_t; /* a QP matrix entry: mantissa, value = m * 2^-shift of its matrix */
#else
typedef gear_real_t gear_qm_t;
#endif

/* The step's vectors, kept in the controller instead of on the stack (gear_ctrl_step's stack
 * is bounded, ./gear size). The law's signals are dead once the moves U* are formed, and the
 * QP's vectors live only within one solve, so the two share their storage. Fixed build:
 * bounds, U* and U in Q23, multipliers and beta in Q27. */
typedef struct {
    gear_real_t lo0, hi0, ulo, uhi, dmax; /* bounds: row 0, u rows, du rows (+-dmax) */
    gear_real_t ustar[GEAR_GPC_NU_MAX];   /* the last QP's U* */
    union {
        gear_real_t sig[GEAR_GPC_NK_MAX]; /* the law's signals (gear_step_inl.h), before the QP */
        struct {
            gear_real_t u[GEAR_GPC_NU_MAX];    /* the primal iterate */
            gear_real_t mu[GEAR_GPC_NU_MAX];   /* the multipliers (>= 0: oriented by side), ws order */
            gear_real_t mus[GEAR_GPC_NU_MAX];  /* the working set's own optimum */
            gear_real_t beta[GEAR_GPC_NU_MAX]; /* B S D_Wc s_c of the constraint c being added */
            gear_real_t tmp[GEAR_GPC_NU_MAX];  /* the kernels' scratch vector */
        };
    };
    uint16_t mask; /* working-set membership */
    uint8_t range; /* fixed: a value was clamped (the result is not exact) */
} gear_gpc_qpws_t;
#ifndef __cplusplus
_Static_assert(GEAR_GPC_NK_MAX <= 5 * GEAR_GPC_NU_MAX, "the signals fit the QP's vectors");
#endif

typedef struct {
    /* Field order: what the fast step reads first, so that on Cortex-M each access is one load
     * with a short immediate offset. */
    gear_real_t y_prev, u_prev;        /* last y, last applied u */
    gear_real_t dyh[GEAR_GPC_NA_MAX];  /* dy(t-1), dy(t-2), ... (na - 1 used) */
    gear_real_t u_max, du_max;
#if GEAR_FIXED_POINT
    /* The fast step (gear_step_inl.h) in one accumulator: acc = bias + sum_j k[0][j] sig_j +
     * m_ua u_applied = 2^shift0 (u + u_max) + r, 0 <= r < 2^shift0, with m_ua = 2^shift0 and
     * bias = 2^(shift0-1) + u_max 2^shift0 (the rounding of du and the offset); |u| <= u_max
     * exactly when 0 <= acc < lim = (2 u_max + 1) 2^shift0, one unsigned comparison. */
    int64_t fast_bias;
    uint64_t fast_lim;
    int32_t fast_mua;
    uint8_t shift0; /* row 0's gain shift (1..28 for the fast step) */
    int32_t k[GEAR_GPC_NU_MAX][GEAR_GPC_NK_MAX]; /* mantissas < 2^28, value = m * 2^-shift[i] */
    uint8_t shift[GEAR_GPC_NU_MAX];
#else
    gear_real_t k[GEAR_GPC_NU_MAX][GEAR_GPC_NK_MAX];
#endif
    gear_real_t dah[GEAR_GPC_NDU_MAX]; /* da(t-1), da(t-2), ... (nb + d - 1 used) */
    uint8_t nu, na, ndu; /* moves; dy terms (na) and da terms (nb + d) of the law */
    uint8_t nrows;       /* rows of the law evaluated per step: 1, or nu when constrained */
    uint8_t nc;          /* QP rows 2*nu - 1 when constrained, else 0 */
    uint8_t primed;      /* 0 until the first step after reset */
    uint8_t fast;        /* primed, unconstrained, na = 2, nb + d = 1: the specialised step */
    /* ---- constrained QP (nc > 0) ---- */
    uint16_t qp_iter_max;
    uint16_t qp_flags, qp_iterations; /* the last constrained step's result */
    uint8_t d_shift, b_shift;         /* fixed: formats of dq and bq (value = m * 2^-shift) */
    uint8_t nw;                       /* working set size (warm start), <= nu */
    uint8_t qage;                     /* updates of bq since it was built from an empty set */
    uint8_t qp_general;               /* test hook: 1 = always the general solve (gear_gpc_qp_path) */
    uint8_t ws[GEAR_GPC_NU_MAX];      /* working set: constraint indices (any order) */
    int8_t side[GEAR_GPC_NU_MAX];     /* +1: at the upper bound, -1: at the lower */
    gear_qm_t dq[GEAR_GPC_NC_MAX][GEAR_GPC_NC_MAX]; /* dual Hessian D = A H^-1 A' (constant) */
    gear_qm_t bq[GEAR_GPC_NU_MAX * (GEAR_GPC_NU_MAX + 1) / 2]; /* B = (S D_WW S)^-1 in ws order,
                                                                 packed lower triangle (row a at
                                                                 a(a+1)/2), S = diag(side) */
    gear_qm_t hq[GEAR_GPC_NU_MAX * (GEAR_GPC_NU_MAX + 1) / 2]; /* H = G'G + lambda I, packed */
    gear_gpc_qpws_t qw;                                        /* the step's vectors */
} gear_gpc_t;

/* The QP of the last constrained step in double, for tests and benchmarks (host helper):
 * min 0.5 U'HU + f'U subject to lo <= A U <= hi, H from gear_gpc_design_t.h, f = -H U*. */
typedef struct {
    uint8_t nu, nc;
    double ustar[GEAR_GPC_NU_MAX];
    double u_prev;
    double a[GEAR_GPC_NC_MAX][GEAR_GPC_NU_MAX];
    double lo[GEAR_GPC_NC_MAX], hi[GEAR_GPC_NC_MAX];
    uint8_t infeasible; /* lo[0] > hi[0] */
} gear_gpc_qp_t;

/* Per-step result details. */
typedef struct {
    gear_real_t du_unc;     /* the unconstrained first move */
    uint16_t iterations;    /* QP working-set changes (0: unconstrained solution feasible) */
    uint16_t flags;         /* GEAR_FLAG_* of gear_ctrl.h for this step */
} gear_gpc_info_t;

/* Fills cfg with the defaults: exact ZOH model at Ts = 0.01 (a = [1, -1.99821827, 0.99820162],
 * b = [0.00999103, -0.00999103]), d = 0, N1 = d+1, N2 = 20, Nu = 5, lambda = 0.1, x_gain = 0.2,
 * unconstrained, u_max = 4 (torque frame range), du_max = 4, qp_iter_max = 10 (the tight closed
 * loop needs at most 9 working-set changes, random states beyond 10 in 0.04 %: the cap bounds the
 * worst case, tests/test_core_qp_oracle.py). */
void gear_gpc_default_cfg(gear_gpc_cfg_t *cfg);

/* Validates cfg and computes the design in double. Returns 0, -GEAR_EINVAL (cfg out of range),
 * -GEAR_ESINGULAR (G^T G + lambda I not positive definite). O(N2*(Nu^2 + na + nb + d) + Nu^3). */
int gear_gpc_design(const gear_gpc_cfg_t *cfg, gear_gpc_design_t *out);
/* Not reentrant (gear_gpc_design and gear_gpc_init): they share a file-scope workspace of
 * about 2.1 KB (the design and the Cholesky factor) instead of putting it on the stack; call
 * them from one thread at a time. The step and reset functions are reentrant per instance. */

/* Designs and loads gains and QP data, then resets the memory. Returns 0, -GEAR_EINVAL (cfg
 * out of range), -GEAR_ESINGULAR or -GEAR_ERANGE (constrained with lambda < 1e-3, or a designed
 * gain or QP matrix does not fit the fixed-point format); on any error *g is untouched.
 * gear_ctrl_cfg_check() says which parameter and its range. Uses floating point (soft-float on
 * an FPU-less core): not for the 100 Hz path. */
int gear_gpc_init(gear_gpc_t *g, const gear_gpc_cfg_t *cfg);

/* What gear_gpc_init would say about cfg: 0, or its error code with *issue (may be NULL) naming
 * the parameter and its allowed range. Not reentrant (the design workspace). */
int gear_gpc_cfg_check(const gear_gpc_cfg_t *cfg, gear_cfg_issue_t *issue);

/* Clears the memory (history, warm start), keeps the gains. */
void gear_gpc_reset(gear_gpc_t *g);

/* One control step: x, y measured state (y is the GPC output), w reference for y, u_applied
 * the u actually applied for the last command. Returns the new u. Precondition: g != NULL.
 * Bounded: unconstrained 2 + na + nb + d MACs; constrained Nu times that, plus at most
 * qp_iter_max working-set changes of O(Nu^2 + Nu*(2Nu - 1)) each. info may be NULL. No floating
 * point in the fixed build. Inputs are not checked for finiteness here (gear_ctrl_step checks
 * its result). */
gear_real_t gear_gpc_step(gear_gpc_t *g, gear_real_t x, gear_real_t y, gear_real_t w,
                          gear_real_t u_applied, gear_gpc_info_t *info);

/* Host/test helpers (not for the 100 Hz path; not reentrant: they use gear_gpc_init's workspace).
 * gear_gpc_qp_last: the QP the last constrained step built (its U*, u_prev and bounds) in double;
 *   returns 0, or -GEAR_EINVAL when g is not constrained or nothing was solved since reset.
 * gear_gpc_qp_solve: runs the step's QP solver on a given U* (nu values) and u_prev, warm-started
 *   from g's working set (which it updates, as a step does), and returns the first move; *flags
 *   and *iterations as in a step. The same code as the step's. */
int gear_gpc_qp_last(const gear_gpc_t *g, gear_gpc_qp_t *q);
gear_real_t gear_gpc_qp_solve(gear_gpc_t *g, const gear_real_t *ustar, gear_real_t u_prev, uint16_t *flags,
                              uint16_t *iterations);
/* gear_gpc_qp_solve on n instances in one call (for the oracle tests): ustar n x nu and u_prev n
 * in physical units (rounded to gear_real_t as the step would hold them); warm = 0 clears the
 * working set before each instance, else each starts from the previous one's. Writes the first
 * moves du[n], and when non-NULL flags[n], iterations[n], the QP as the core held it:
 * ustar_core[n x nu], lo[n x nc], hi[n x nc]. Returns 0 or -GEAR_EINVAL. */
/* gear_gpc_qp_path: general != 0 makes g's solves take the general code path instead of the one
 *   specialised for nu = GEAR_GPC_QP_FAST_NU (gear_gpc.c; the same source and, in the fixed build,
 *   the same bits: for tests); returns 1 when g's solves now take the specialised path, 0 when not,
 *   -GEAR_EINVAL for NULL. Init clears the choice, reset keeps it. */
int gear_gpc_qp_path(gear_gpc_t *g, int general);
int gear_gpc_qp_solve_batch(gear_gpc_t *g, unsigned n, const double *ustar, const double *u_prev, int warm,
                            double *du, uint16_t *flags, uint16_t *iterations, double *ustar_core, double *lo,
                            double *hi);

#ifdef __cplusplus
}
#endif

#endif /* GEAR_GPC_H */
