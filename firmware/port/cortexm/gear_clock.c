/* The clock-source part of gear_clock_init, the same on both chips (RCC_CR has the same bits at the
 * same offset on STM32F4 and STM32F0: RM0090 7.3.1, RM0091 7.4.1). */
#include "gear_clock.h"

#include "gear_board.h"
#include "gear_stm32_regs.h"

int gear_clock_source_start(gear_clock_source_t board_source, uint32_t reset_hz, gear_clock_status_t *out)
{
    if ((out == 0) || ((board_source != GEAR_CLOCK_HSE_CRYSTAL) && (board_source != GEAR_CLOCK_HSE_BYPASS) &&
                       (board_source != GEAR_CLOCK_HSI))) {
        return -GEAR_CLOCK_EINVAL;
    }
    out->source = board_source;
    out->fallback = false;
    out->core_hz = reset_hz;
    out->can_pclk_hz = reset_hz;
    if (board_source != GEAR_CLOCK_HSI) {
        if (board_source == GEAR_CLOCK_HSE_BYPASS) {
            RCC_CR |= RCC_CR_HSEBYP; /* HSEON is 0 after reset, as the reference manuals require */
        }
        RCC_CR |= RCC_CR_HSEON;
        if (!gear_reg_wait(&RCC_CR, RCC_CR_HSERDY, RCC_CR_HSERDY, GEAR_WAIT_LOOPS(GEAR_CLOCK_HSE_WAIT_MS * 1000u, reset_hz))) {
            RCC_CR &= ~RCC_CR_HSEON;
            RCC_CR &= ~RCC_CR_HSEBYP; /* only once the HSE is off */
            out->source = GEAR_CLOCK_HSI;
            out->fallback = true;
        }
    }
    if (out->source == GEAR_CLOCK_HSI) {
        RCC_CR |= RCC_CR_HSION; /* on since reset; made sure */
        if (!gear_reg_wait(&RCC_CR, RCC_CR_HSIRDY, RCC_CR_HSIRDY, GEAR_WAIT_LOOPS(GEAR_CLOCK_PLL_WAIT_MS * 1000u, reset_hz))) {
            return -GEAR_CLOCK_ETIMEOUT;
        }
    }
    return 0;
}

int gear_clock_pll_start(uint32_t reset_hz)
{
    RCC_CR |= RCC_CR_PLLON;
    if (!gear_reg_wait(&RCC_CR, RCC_CR_PLLRDY, RCC_CR_PLLRDY, GEAR_WAIT_LOOPS(GEAR_CLOCK_PLL_WAIT_MS * 1000u, reset_hz))) {
        return -GEAR_CLOCK_ETIMEOUT;
    }
    RCC_CFGR = (RCC_CFGR & ~RCC_CFGR_SW_MASK) | RCC_CFGR_SW_PLL;
    if (!gear_reg_wait(&RCC_CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL, GEAR_WAIT_LOOPS(GEAR_CLOCK_SW_WAIT_MS * 1000u, reset_hz))) {
        return -GEAR_CLOCK_ETIMEOUT;
    }
    return 0;
}
