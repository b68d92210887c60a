/* Independent watchdog, see gear_iwdg.h (RM0090 21.3, 21.4.1-21.4.4). */
#include "gear_iwdg.h"

#include "gear_stm32_regs.h"

#define SR_WAIT_LOOPS 100000u

int gear_iwdg_start(uint32_t timeout_ms, uint32_t lsi_hz)
{
    /* PR = 0..6 divides LSI by 4 << PR (RM0090 21.4.2); RLR 1..4095 (21.4.3). */
    for (uint32_t pr = 0u; pr <= 6u; pr++) {
        uint32_t counts = (uint32_t)(((uint64_t)lsi_hz * timeout_ms) / (1000u * (4u << pr)));
        if ((counts >= 1u) && (counts <= 0xFFFu)) {
            IWDG_KR = IWDG_KEY_START; /* also starts LSI (RM0090 21.3.2) */
            IWDG_KR = IWDG_KEY_UNLOCK;
            IWDG_PR = pr;
            IWDG_RLR = counts;
            for (uint32_t i = 0u; (i < SR_WAIT_LOOPS) && (IWDG_SR != 0u); i++) {
                /* PVU/RVU: the values cross into the LSI domain (21.4.4) */
            }
            IWDG_KR = IWDG_KEY_RELOAD;
            return 0;
        }
    }
    return -GEAR_IWDG_EINVAL;
}

void gear_iwdg_refresh(void) { IWDG_KR = IWDG_KEY_RELOAD; }
