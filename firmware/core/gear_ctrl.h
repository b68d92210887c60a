/*
 * gear_ctrl.h: the one controller interface of the control core (GPC, SMC or OFF, chosen at
 * run time). This header is the contract the application layer and the ports code against.
 *
 * Lifecycle:  gear_ctrl_default_cfg(&cfg); ...edit cfg...; gear_ctrl_init(&c, &cfg);
 *             every sample: gear_ctrl_step(&c, &in, &out);   gear_ctrl_set_mode() any time;
 *             gear_ctrl_reset(&c) to clear the controllers' memory.
 * All values are gear_real_t (gear_num.h: float, or Q4.27 in the fixed build); convert CAN raw
 * counts with gear_num_from_raw() / gear_num_to_raw(). No heap, no clock, no I/O; the step is
 * bounded (see gear_gpc.h and gear_smc.h for the counts).
 */
#ifndef GEAR_CTRL_H
#define GEAR_CTRL_H

#include <stdint.h>

#include "gear_gpc.h"
#include "gear_num.h"
#include "gear_smc.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef enum { GEAR_MODE_OFF = 0, GEAR_MODE_GPC = 1, GEAR_MODE_SMC = 2 } gear_mode_t;

/* out.flags bits */
#define GEAR_FLAG_SATURATED 0x01U  /* a limit (u_max, du_max) changed the output */
#define GEAR_FLAG_FAULT 0x02U      /* this step's input was rejected; the last good u is held */
#define GEAR_FLAG_QP_CAPPED 0x04U  /* the QP hit its cap of working-set changes (or, fixed build, a
                                      value its range clamp): the move is feasible, not optimal */
#define GEAR_FLAG_QP_ACTIVE 0x08U  /* the QP's solution has active constraints (its working set
                                      is not empty); the first move may still be unchanged */
#define GEAR_FLAG_INFEASIBLE 0x10U /* |u_applied| > u_max + du_max: no move meets both limits; the
                                      move is du_max towards the u box, the warm start cleared */

typedef struct {
    gear_mode_t mode;   /* initial mode */
    gear_gpc_cfg_t gpc; /* both configs are validated at init, so switching cannot fail */
    gear_smc_cfg_t smc;
} gear_ctrl_cfg_t;

typedef struct {
    gear_real_t x;         /* measured x (relative gear displacement) */
    gear_real_t y;         /* measured y = dx/dtau (the GPC output) */
    gear_real_t w;         /* reference for y (GPC) */
    gear_real_t u_applied; /* the u actually applied for the last command (saturated, quantised) */
} gear_ctrl_in_t;

typedef struct {
    gear_real_t u;       /* torque command; 0 in OFF mode */
    uint16_t flags;      /* GEAR_FLAG_* */
    uint16_t iterations; /* QP working-set changes this step (GPC constrained), else 0 */
} gear_ctrl_out_t;

/* The application counts its own steps (the core keeps no step counter). */
typedef struct {
    /* Field order: the step's scalars and the small SMC first, so that on Cortex-M every access
     * of a step is one load with an immediate offset. */
    uint8_t path;       /* internal: the step's path (gear_ctrl.c), kept with mode and the GPC */
    gear_mode_t mode;
    gear_real_t u_last_good;  /* held on a rejected input */
    uint32_t fault_count;     /* rejected inputs; only increases (reset keeps it) */
    gear_smc_t smc;
    gear_gpc_t gpc;
} gear_ctrl_t;

/* Defaults: mode GPC, gear_gpc_default_cfg(), gear_smc_default_cfg(). */
void gear_ctrl_default_cfg(gear_ctrl_cfg_t *cfg);

/* Validates and loads both controllers. Returns 0, or -GEAR_EINVAL / -GEAR_ESINGULAR /
 * -GEAR_ERANGE (from gear_gpc_init / gear_smc_init, or an unknown mode); on error *c is
 * untouched. Not for the 100 Hz path (the GPC design runs here, in double). */
int gear_ctrl_init(gear_ctrl_t *c, const gear_ctrl_cfg_t *cfg);

/* What gear_ctrl_init would return for cfg, without touching a controller; on a refusal *issue
 * (may be NULL) names the parameter (the gear_ctrl_cfg_t field, e.g. "gpc.lambda"), the value
 * given, its allowed range given the other parameters, and why, so that a port can print
 *   "gpc.lambda = 0.0001 is out of range [0.001, 1e+06]: constrained GPC: ...".
 * Not reentrant (the GPC design workspace), not for the 100 Hz path. */
int gear_ctrl_cfg_check(const gear_ctrl_cfg_t *cfg, gear_cfg_issue_t *issue);

/* One sample. Preconditions: c, in and out non-NULL (asserted in debug builds), c initialised.
 * Returns 0, or -GEAR_ENONFINITE (float build: the result is NaN/Inf, i.e. an input the active
 * controller uses is NaN/Inf (or so large that the result overflows): out->u = the last good u,
 * GEAR_FLAG_FAULT set, fault_count incremented, controller memory untouched). Inputs the active
 * controller does not use are not looked at (SMC: w, u_applied; OFF: all). In the fixed build
 * every input is a valid Q4.27 number and is used as is (out-of-format values saturate in
 * gear_num_from_raw). Bounded: see gear_gpc.h and gear_smc.h. */
int gear_ctrl_step(gear_ctrl_t *c, const gear_ctrl_in_t *in, gear_ctrl_out_t *out);

/* Selects OFF/GPC/SMC. The entered controller's memory is cleared, so the GPC restarts
 * bumplessly from the u_applied of its first step. Returns 0 or -GEAR_EINVAL (bad mode/NULL). */
int gear_ctrl_set_mode(gear_ctrl_t *c, gear_mode_t mode);

/* Clears both controllers' memory and the held output; keeps gains, mode and fault_count. */
void gear_ctrl_reset(gear_ctrl_t *c);

/* Host/test helpers, not for the step path: the controller memory (GPC history and held
 * output: [u_last_good, primed, y_prev, u_prev, dy(t-1).. (na - 1), da(t-1).. (nb + d - 1)]) as a
 * vector of doubles in physical units, so that a Lyapunov estimate can perturb and rescale the
 * whole closed-loop state. The QP's working set is not part of it: it only changes how fast
 * the QP finds its solution, not the solution. _size returns the vector length; _get and _set
 * return 0 or -GEAR_EINVAL (NULL or n != size). In the fixed build _set rounds to Q4.27. */
unsigned gear_ctrl_memory_size(const gear_ctrl_t *c);
int gear_ctrl_memory_get(const gear_ctrl_t *c, double *v, unsigned n);
int gear_ctrl_memory_set(gear_ctrl_t *c, const double *v, unsigned n);

/* The rejected-input counter (only increases). 0 for NULL. */
uint32_t gear_ctrl_fault_count(const gear_ctrl_t *c);

/* For bindings (ctypes) to check their mirror of these structs: what = 0 build flags
 * (bit 0 GEAR_FIXED_POINT, bit 1 GEAR_REAL_DOUBLE), 1 sizeof(gear_ctrl_cfg_t),
 * 2 sizeof(gear_ctrl_t), 3 sizeof(gear_ctrl_in_t), 4 sizeof(gear_ctrl_out_t),
 * 5 sizeof(gear_gpc_design_t), 6 sizeof(gear_gpc_t), 7 sizeof(gear_smc_t),
 * 8 sizeof(gear_real_t), 9 GEAR_GPC_NA_MAX, 10 NB_MAX, 11 D_MAX, 12 N2_MAX, 13 NU_MAX,
 * 14 QP_ITER_MAX, 15 GEAR_Q_SIG (0 in the float builds), 16 sizeof(gear_gpc_qp_t),
 * 17 sizeof(gear_cfg_issue_t), 18 offsetof(gear_ctrl_t, gpc); anything else 0. */
uint32_t gear_core_abi(unsigned what);

#ifdef __cplusplus
}
#endif

#endif /* GEAR_CTRL_H */
