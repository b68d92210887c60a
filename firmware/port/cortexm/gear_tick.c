/* SysTick 100 Hz tick with deadline monitoring, see gear_tick.h. */
#include "gear_tick.h"

#include "gear_cm_regs.h"
#include "gear_startup.h"

static volatile uint32_t periods; /* incremented by the SysTick interrupt only */
static uint32_t served;
static uint32_t reload;
static uint32_t cycles_per_us;
static uint32_t deadline_us;
static uint32_t begin_cycles;
static gear_tick_stats_t stats;

void gear_isr_systick(void) { periods++; }

uint32_t gear_tick_now_cycles(void)
{
    for (;;) {
        uint32_t p1 = periods;
        uint32_t cvr = SYST_CVR;
        uint32_t pending = SCB_ICSR & SCB_ICSR_PENDSTSET;
        uint32_t p2 = periods;
        if (p1 == p2) {
            /* A wrap whose interrupt has not run yet (we are inside a higher-priority handler). */
            uint32_t extra = ((pending != 0u) && (cvr > reload / 2u)) ? 1u : 0u;
            return (p1 + extra) * (reload + 1u) + (reload - cvr);
        }
    }
}

int gear_tick_start(const gear_tick_cfg_t *cfg)
{
    if ((cfg == 0) || (cfg->core_hz < 1000000u) || (cfg->period_us == 0u) || (cfg->deadline_us == 0u) ||
        (cfg->deadline_us > cfg->period_us)) {
        return -GEAR_TICK_EINVAL;
    }
    uint64_t counts = ((uint64_t)cfg->core_hz * cfg->period_us) / 1000000u;
    if ((counts < 2u) || (counts - 1u > SYST_RVR_MAX)) {
        return -GEAR_TICK_EINVAL;
    }
    reload = (uint32_t)counts - 1u;
    cycles_per_us = cfg->core_hz / 1000000u;
    deadline_us = cfg->deadline_us;
    periods = 0u;
    served = 0u;
    SYST_CSR = 0u;
    SYST_RVR = reload;
    SYST_CVR = 0u;
    SCB_SHPR3 = (SCB_SHPR3 & ~SCB_SHPR3_PRI15_MASK) | (SCB_PRIO_LOWEST << SCB_SHPR3_PRI15_SHIFT); /* lowest: CAN RX preempts */
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_TICKINT | SYST_CSR_ENABLE;
    return 0;
}

uint32_t gear_tick_wait(void)
{
    while (periods == served) {
        gear_wfi();
    }
    uint32_t now = periods;
    uint32_t n = now - served;
    if (n > 1u) {
        stats.overruns += n - 1u;
    }
    served = now;
    return n;
}

void gear_tick_begin(void) { begin_cycles = gear_tick_now_cycles(); }

bool gear_tick_end(void)
{
    uint32_t us = (gear_tick_now_cycles() - begin_cycles) / cycles_per_us;
    stats.steps++;
    stats.last_us = us;
    if (us > stats.max_us) {
        stats.max_us = us;
    }
    if (us > deadline_us) {
        stats.deadline_misses++;
        return false;
    }
    return true;
}

void gear_tick_stats(gear_tick_stats_t *out)
{
    *out = stats;
    out->periods = periods;
}
