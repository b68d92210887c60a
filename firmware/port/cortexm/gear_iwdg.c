/* Independent watchdog, see gear_iwdg.h (RM0090 21.3, 21.4.1-21.4.4). */
#include "gear_iwdg.h"

#include "gear_stm32_regs.h"

/* The prescaler and reload updates cross into the LSI domain within 5 LSI periods (21.4.4): at
 * most 160 us at the slowest LSI, bounded here at 1 ms of the reset clock. */
#define SR_WAIT_LOOPS GEAR_WAIT_LOOPS(1000u, 8000000u)

int gear_iwdg_start(uint32_t timeout_ms, uint32_t lsi_hz)
{
    /* PR = 0..6 divides LSI by 4 << PR (RM0090 21.4.2); RLR 1..4095 (21.4.3). */
    for (uint32_t pr = 0u; pr <= IWDG_PR_MAX; pr++) {
        uint32_t counts = (uint32_t)(((uint64_t)lsi_hz * timeout_ms) / (1000u * (4u << pr)));
        if ((counts >= 1u) && (counts <= IWDG_RLR_MAX)) {
            IWDG_KR = IWDG_KEY_START; /* also starts LSI (RM0090 21.3.2); from here it runs */
            IWDG_KR = IWDG_KEY_UNLOCK;
            IWDG_PR = pr;
            IWDG_RLR = counts;
            (void)gear_reg_wait(&IWDG_SR, IWDG_SR_PVU_RVU, 0u, SR_WAIT_LOOPS); /* bounded; it runs anyway */
            IWDG_KR = IWDG_KEY_RELOAD;
            return 0;
        }
    }
    return -GEAR_IWDG_EINVAL;
}

void gear_iwdg_refresh(void) { IWDG_KR = IWDG_KEY_RELOAD; }
