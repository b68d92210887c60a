/*
 * gear_limits.h: compile-time maxima of the control core.
 *
 * Every array in the core is sized by these constants; a configuration beyond them is rejected
 * at init with -GEAR_EINVAL. Override any of them with -D on the compiler command line; the
 * #error checks keep the overrides inside the ranges the algorithms and the fixed-point
 * overflow arguments were written for.
 */
#ifndef GEAR_LIMITS_H
#define GEAR_LIMITS_H

/* Degree of A(z^-1) (CARIMA denominator, a[0] = 1). */
#ifndef GEAR_GPC_NA_MAX
#define GEAR_GPC_NA_MAX 4
#endif
/* Degree of B(z^-1) (numerator, multiplying u(t-1-d)). */
#ifndef GEAR_GPC_NB_MAX
#define GEAR_GPC_NB_MAX 3
#endif
/* Model dead time d in samples, on top of the one sample of B(z^-1) u(t-1). */
#ifndef GEAR_GPC_D_MAX
#define GEAR_GPC_D_MAX 4
#endif
/* Prediction horizon N2 (samples). */
#ifndef GEAR_GPC_N2_MAX
#define GEAR_GPC_N2_MAX 32
#endif
/* Control horizon Nu (samples). */
#ifndef GEAR_GPC_NU_MAX
#define GEAR_GPC_NU_MAX 8
#endif
/* Hard bound on the constrained QP's working-set changes per step (the cap of qp_iter_max). */
#ifndef GEAR_GPC_QP_ITER_MAX
#define GEAR_GPC_QP_ITER_MAX 64
#endif

#if (GEAR_GPC_NA_MAX < 1) || (GEAR_GPC_NA_MAX > 8)
#error "GEAR_GPC_NA_MAX must be in [1, 8]"
#endif
#if (GEAR_GPC_NB_MAX < 0) || (GEAR_GPC_NB_MAX > 8)
#error "GEAR_GPC_NB_MAX must be in [0, 8]"
#endif
#if (GEAR_GPC_D_MAX < 0) || (GEAR_GPC_D_MAX > 16)
#error "GEAR_GPC_D_MAX must be in [0, 16]"
#endif
#if (GEAR_GPC_N2_MAX < 1) || (GEAR_GPC_N2_MAX > 32)
#error "GEAR_GPC_N2_MAX must be in [1, 32]"
#endif
#if (GEAR_GPC_NU_MAX < 1) || (GEAR_GPC_NU_MAX > 8) || (GEAR_GPC_NU_MAX > GEAR_GPC_N2_MAX)
#error "GEAR_GPC_NU_MAX must be in [1, 8] and <= GEAR_GPC_N2_MAX"
#endif
#if (GEAR_GPC_QP_ITER_MAX < 1) || (GEAR_GPC_QP_ITER_MAX > 1000)
#error "GEAR_GPC_QP_ITER_MAX must be in [1, 1000]"
#endif

#if (GEAR_GPC_NB_MAX + GEAR_GPC_D_MAX) < 1
#error "GEAR_GPC_NB_MAX + GEAR_GPC_D_MAX must be >= 1"
#endif

/* Derived sizes. */
#define GEAR_GPC_NY_MAX (GEAR_GPC_NA_MAX + 1)                   /* y(t) .. y(t-na) */
#define GEAR_GPC_NDU_MAX (GEAR_GPC_NB_MAX + GEAR_GPC_D_MAX)     /* du(t-1) .. du(t-nb-d) */
/* two-sided constraint rows: the merged first move (|du| and |u| of move 0 have the same normal),
 * the du rows of moves 1..Nu-1 and the u rows of moves 1..Nu-1 */
#define GEAR_GPC_NC_MAX (2 * GEAR_GPC_NU_MAX - 1)
/* gains per row of the direct-form law: [k_e (of w - y), k_x (of x), kdy_0..kdy_{na-1}, kdu_0..kdu_{nb+d-1}] */
#define GEAR_GPC_NK_MAX (2 + GEAR_GPC_NA_MAX + GEAR_GPC_NDU_MAX)

#endif /* GEAR_LIMITS_H */
