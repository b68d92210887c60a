/*
 * gear_smc.h: Sliding Mode Control of the gear pair (seed paper sec. 4, with its eq. 36 fixed).
 *
 * Plant (eq. 29-31): dx = y, dy = f_nom + f_un + u, f_nom = -c*y + k3*x - k3*x^3.
 * Surface:  s = y + lambda*x, so ds/dt = f_nom + f_un + u + lambda*y.
 * Law:      u = u_eq + u_r,  u_eq = -f_nom - lambda*y = (c - lambda)*y - k3*x + k3*x^3
 *           (the paper's eq. 34 omits the -lambda*y that eq. 36 drops),
 *           u_r = -k * sw(s/phi), sw = sat (default), tanh or sign; then |u| <= u_max.
 * With |f_un| <= F (eq. 31: eps*(|f_m| + f_e*Omega_e^2) = 0.085 at f_e = 30) and k = F + zeta,
 * s*ds/dt <= -zeta*|s| outside the boundary layer |s| <= phi: s reaches it in <= |s0|/zeta.
 *
 * Fixed build: x clamped to +-6 (beyond the CAN frame's +-5.24), the cubic as k3*(x*(x^2 - 1)),
 * the terms summed in int64 (Q54) and rounded and saturated once (gear_step_inl.h); 1/phi and
 * lambda/phi are kept in Q11.20 (phi >= 0.01), k3 in Q31 (k3 = 1 as 1 - 2^-31).
 * tanh is the rational approximation t(v) = v*(27 + v^2)/(27 + 9*v^2), |v| <= 3,
 * t = sign(v) beyond; |t(v) - tanh(v)| <= 0.0236 for all v (max near |v| = 1.57). Both builds use the same
 * approximation, so float and fixed agree; GEAR_SMC_TANH is for comparison only.
 */
#ifndef GEAR_SMC_H
#define GEAR_SMC_H

#include <stdint.h>

#include "gear_num.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef enum { GEAR_SMC_SAT = 0, GEAR_SMC_TANH = 1, GEAR_SMC_SIGN = 2 } gear_smc_law_t;

typedef struct {
    double lambda; /* surface slope, (0, 10] (paper: 0.1) */
    double k;      /* reaching gain, [0, 10] */
    double phi;    /* boundary-layer width, [0.01, 10] */
    double u_max;  /* output limit, (0, 8] */
    double c;      /* nominal damping 2*eps*mu (0.18), [0, 10] */
    double k3;     /* nominal backlash coefficient (0.1667), [0, 1] */
    gear_smc_law_t law;
} gear_smc_cfg_t;

typedef struct {
#if GEAR_FIXED_POINT
    /* The step's sum in one accumulator (gear_step_inl.h): acc = bias + (u's terms in Q54) =
     * 2^27 (u + u_max) + r, 0 <= r < 2^27, u in Q27, with bias = 2^26 + u_max 2^27 (the rounding
     * and the offset); |u| <= u_max exactly when 0 <= acc < lim = (2 u_max + 1) 2^27, one
     * unsigned comparison. */
    int64_t bias;
    uint64_t lim;
#endif
    gear_real_t k, u_max;
    gear_real_t inv_phi; /* 1/phi; fixed build: Q11.20 (not the signal format: 1/phi may be 100) */
    gear_real_t lphi;    /* lambda/phi; fixed build: Q11.20 (<= 1000) */
    gear_real_t c_y;     /* c - lambda */
    gear_real_t k3;      /* fixed build: Q31 (k3 <= 1, 1 held as 2^31 - 1) */
    gear_smc_law_t law;
} gear_smc_t;

/* Defaults: lambda = 0.1, k = 0.1 (0.085 bound + zeta = 0.015), phi = 0.02, u_max = 4,
 * c = 0.18, k3 = 0.1667, law = sat. */
void gear_smc_default_cfg(gear_smc_cfg_t *cfg);

/* Returns 0, or -GEAR_EINVAL when cfg is out of range (state untouched). */
int gear_smc_init(gear_smc_t *s, const gear_smc_cfg_t *cfg);

/* What gear_smc_init would say about cfg: 0, or -GEAR_EINVAL with *issue (may be NULL) naming the
 * parameter and its allowed range. */
int gear_smc_cfg_check(const gear_smc_cfg_t *cfg, gear_cfg_issue_t *issue);

/* Nothing to clear (memoryless law); kept for the lifecycle. */
void gear_smc_reset(gear_smc_t *s);

/* Bounded: no loops. Precondition: s != NULL. *saturated (may be NULL) is set to 1 when the
 * output was clipped. Float: NaN/Inf in x or y give a non-finite u (gear_ctrl_step rejects it). */
gear_real_t gear_smc_step(const gear_smc_t *s, gear_real_t x, gear_real_t y, uint8_t *saturated);

#ifdef __cplusplus
}
#endif

#endif /* GEAR_SMC_H */
