/* STM32F072 clock tree, following RM0091 7.2 (clocks), 7.4.1 RCC_CR, 7.4.2 RCC_CFGR
 * (PLLSRC[16:15] = 10: HSE/PREDIV, PLLMUL[21:18] = 0100: x6), 7.4.12 RCC_CFGR2 (PREDIV /1) and
 * 3.5.1 FLASH_ACR (1 wait state for 24 MHz < SYSCLK <= 48 MHz). SYSCLK = HCLK = PCLK = 48 MHz. */
#include "gear_board.h"
#include "gear_clock.h"
#include "gear_stm32_regs.h"

#define READY_WAIT_LOOPS 200000u
#define PLL_MUL 6u

_Static_assert(8000000u * PLL_MUL == GEAR_BOARD_CORE_HZ, "PLL settings do not give 48 MHz");

int gear_clock_init(void)
{
    RCC_CR |= RCC_CR_HSEON;
    if (gear_clock_wait(&RCC_CR, RCC_CR_HSERDY, RCC_CR_HSERDY, READY_WAIT_LOOPS) != 0) {
        return -GEAR_CLOCK_ETIMEOUT;
    }
    FLASH_ACR = (FLASH_ACR & ~FLASH_ACR_LATENCY_MASK) | 1u | FLASH_ACR_PRFTBE;
    RCC_CFGR2 = 0u; /* PREDIV /1 */
    RCC_CFGR = (RCC_CFGR & ~((0xFu << RCC_CFGR_PLLMUL_SHIFT) | (3u << 15) | 0x7F0u)) |
               ((PLL_MUL - 2u) << RCC_CFGR_PLLMUL_SHIFT) | RCC_CFGR_PLLSRC_HSE_PREDIV; /* HPRE, PPRE /1 */
    RCC_CR |= RCC_CR_PLLON;
    if (gear_clock_wait(&RCC_CR, RCC_CR_PLLRDY, RCC_CR_PLLRDY, READY_WAIT_LOOPS) != 0) {
        return -GEAR_CLOCK_ETIMEOUT;
    }
    RCC_CFGR = (RCC_CFGR & ~3u) | RCC_CFGR_SW_PLL;
    return gear_clock_wait(&RCC_CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL, READY_WAIT_LOOPS);
}
