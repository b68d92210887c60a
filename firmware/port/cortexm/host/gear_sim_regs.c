/* gear_sim_regs: see gear_sim_regs.h. */
#include "gear_sim_regs.h"

#include <stdlib.h>

static struct {
    uintptr_t addr[GEAR_SIM_REGS];
    volatile uint32_t value[GEAR_SIM_REGS];
    unsigned n;
    gear_sim_access_t log[GEAR_SIM_LOG];
    unsigned log_n;
} regs;

void gear_sim_regs_reset(void)
{
    regs.n = 0u;
    regs.log_n = 0u;
}

void gear_sim_regs_clear_log(void) { regs.log_n = 0u; }

volatile uint32_t *gear_sim_regs_cell(uintptr_t addr)
{
    for (unsigned i = 0; i < regs.n; i++) {
        if (regs.addr[i] == addr) {
            return &regs.value[i];
        }
    }
    if (regs.n == GEAR_SIM_REGS) {
        abort(); /* more registers than a driver has: the test is wrong */
    }
    regs.addr[regs.n] = addr;
    regs.value[regs.n] = 0u;
    return &regs.value[regs.n++];
}

volatile uint32_t *gear_sim_regs_access(uintptr_t addr)
{
    volatile uint32_t *cell = gear_sim_regs_cell(addr);
    if (regs.log_n < GEAR_SIM_LOG) {
        regs.log[regs.log_n] = (gear_sim_access_t){addr, *cell};
        regs.log_n++;
    }
    return cell;
}

unsigned gear_sim_regs_log(const gear_sim_access_t **log)
{
    *log = regs.log;
    return regs.log_n;
}
