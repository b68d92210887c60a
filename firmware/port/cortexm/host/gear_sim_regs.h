/* gear_sim_regs: the simulated register file of the host tests of the Cortex-M drivers (GEAR_HOST_SIM,
 * gear_cm_regs.h): every register a 32-bit cell, made (0) at its first access, and a log of the
 * driver's accesses in order with each register's value before it. A test defines gear_cm_regs.h's
 * hooks gear_sim_reg (the driver's access: gear_sim_regs_access plus the model's side effects, e.g. a
 * read of a UART's DATA that clears RXFULL) and gear_sim_poll (its hardware model) on top.
 *
 * Up to GEAR_SIM_REGS registers (beyond: abort, a test's own error) and GEAR_SIM_LOG logged
 * accesses (beyond: no longer logged). Not thread-safe; host tests only. */
#ifndef GEAR_SIM_REGS_H
#define GEAR_SIM_REGS_H

#include <stdint.h>

#define GEAR_SIM_REGS 256u
#define GEAR_SIM_LOG 4096u

typedef struct {
    uintptr_t addr;
    uint32_t before; /* the register's value before the access */
} gear_sim_access_t;

/* Forgets every register and the log. */
void gear_sim_regs_reset(void);
/* Forgets the log (the registers keep their values): what the driver does from now on. */
void gear_sim_regs_clear_log(void);
/* The register's cell, not logged: the hardware model's and the test's own view. */
volatile uint32_t *gear_sim_regs_cell(uintptr_t addr);
/* The register's cell, the access logged: the driver's view. */
volatile uint32_t *gear_sim_regs_access(uintptr_t addr);
/* The logged accesses (*log: the first) and their number. */
unsigned gear_sim_regs_log(const gear_sim_access_t **log);

#endif /* GEAR_SIM_REGS_H */
