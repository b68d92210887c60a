/* The controller configurations of the QEMU self-test, shared by the host vector generator
 * (tools/gear_vectors_host.c, linked to the host build's core library) and the Cortex-M
 * self-test image, so both run exactly the same design. */
#ifndef GEAR_SELFTEST_CASES_H
#define GEAR_SELFTEST_CASES_H

#include <stdint.h>

#include "gear_ctrl.h"

/* GEAR_ST_OFF runs gear_ctrl_step in OFF mode: the cost of the interface alone (argument and
 * finiteness checks, dispatch), to tell it apart from the control laws'. */
enum { GEAR_ST_GPC_UNC = 0, GEAR_ST_GPC_CON = 1, GEAR_ST_SMC = 2, GEAR_ST_OFF = 3, GEAR_ST_CASES = 4 };

/* Expected output of one step: u as its bit pattern (int32 Q4.27, or the IEEE-754 float bits),
 * the flags and the QP sweeps. */
typedef struct {
    uint32_t u_bits;
    uint16_t flags;
    uint16_t iterations;
} gear_vec_expect_t;

/* Inputs of one step as CAN raw counts (1e-5), converted with gear_num_from_raw on both sides. */
enum { GEAR_VEC_X = 0, GEAR_VEC_Y = 1, GEAR_VEC_W = 2, GEAR_VEC_U_APPLIED = 3, GEAR_VEC_INPUTS = 4 };

/* The capped step (the constrained case's worst case at its cap): the constrained controller
 * after GEAR_VEC_CAP_PRIME steps of its vector, its history set to these raw counts and its
 * working set emptied, then one step on these inputs whose QP needs more working-set changes
 * than the cap. Found by the host generator's search (tools/gear_vectors_host.c). */
enum {
    GEAR_VEC_CAP_Y_PREV = 0,
    GEAR_VEC_CAP_U_PREV = 1,
    GEAR_VEC_CAP_DY = 2,
    GEAR_VEC_CAP_IN = 3, /* then GEAR_VEC_INPUTS inputs */
    GEAR_VEC_CAP_STATE = GEAR_VEC_CAP_IN + GEAR_VEC_INPUTS
};
#define GEAR_VEC_CAP_PRIME 4

/* The SMC's boundary layer: GEAR_VEC_SMC_LAYER inputs of the SMC case on a grid of x and of
 * t = s / phi in [-1.4, 1.4] (y = phi t - lambda x), so that the saturation law runs inside the
 * layer and beyond it on both sides (the SMC vector's closed loop stays beyond it). Computed
 * from the case's configuration the same way on the host and the target. */
#define GEAR_VEC_SMC_LAYER 32
void gear_selftest_smc_layer_input(unsigned index, int32_t in[GEAR_VEC_INPUTS]);

/* Sets up c (the constrained case, initialised and primed) for the capped step from state. */
void gear_selftest_cap_state(gear_ctrl_t *c, const int32_t state[GEAR_VEC_CAP_STATE]);

const char *gear_selftest_case_name(unsigned index);
/* Fills cfg for case index (< GEAR_ST_CASES): the core's defaults, mode GPC or SMC, and for the
 * constrained case tight limits so the QP is active on many steps (the worst case is measured). */
void gear_selftest_case_cfg(unsigned index, gear_ctrl_cfg_t *cfg);

#endif /* GEAR_SELFTEST_CASES_H */
