/* STM32F405 clock tree, following RM0090 7.2 (clocks: HSE, PLL, Figure 21), 7.3.1 RCC_CR,
 * 7.3.2 RCC_PLLCFGR, 7.3.3 RCC_CFGR, 5.4.1 PWR_CR (VOS scale 1), 3.5.1 Table 10 and 3.9.1
 * FLASH_ACR (5 wait states at 168 MHz, 2.7-3.6 V).
 *
 * PLL: f_VCO_in = 8 MHz / M(4) = 2 MHz (RM0090 recommends 2 MHz to limit jitter),
 * f_VCO = 2 MHz * N(168) = 336 MHz, SYSCLK = f_VCO / P(2) = 168 MHz, 48 MHz domain = / Q(7).
 * AHB /1 = 168 MHz, APB1 /4 = 42 MHz (its maximum), APB2 /2 = 84 MHz. */
#include "gear_board.h"
#include "gear_clock.h"
#include "gear_stm32_regs.h"

#define READY_WAIT_LOOPS 500000u

#define PLL_M 4u
#define PLL_N 168u
#define PLL_P_DIV2 0u /* PLLP bits 00 = /2 */
#define PLL_Q 7u

_Static_assert(8000000u / PLL_M * PLL_N / 2u == GEAR_BOARD_CORE_HZ, "PLL settings do not give 168 MHz");
_Static_assert(GEAR_BOARD_CORE_HZ / 4u == GEAR_BOARD_CAN_PCLK_HZ, "APB1 = HCLK / 4");

int gear_clock_init(void)
{
    RCC_APB1ENR |= RCC_APB1ENR_PWREN;
    PWR_CR |= PWR_CR_VOS;

    RCC_CR |= RCC_CR_HSEON;
    if (gear_clock_wait(&RCC_CR, RCC_CR_HSERDY, RCC_CR_HSERDY, READY_WAIT_LOOPS) != 0) {
        return -GEAR_CLOCK_ETIMEOUT;
    }
    /* Wait states before the clock goes up (RM0090 3.5.1 "increasing the CPU frequency"). */
    FLASH_ACR = (FLASH_ACR & ~FLASH_ACR_LATENCY_MASK) | 5u | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    if ((FLASH_ACR & FLASH_ACR_LATENCY_MASK) != 5u) {
        return -GEAR_CLOCK_ETIMEOUT;
    }
    RCC_CFGR = (RCC_CFGR & ~0xFCF0u) | RCC_CFGR_PPRE1_DIV4 | RCC_CFGR_PPRE2_DIV2; /* HPRE = /1 */
    /* Fields PLLM[5:0], PLLN[14:6], PLLP[17:16], PLLSRC[22], PLLQ[27:24]; reserved bits kept. */
    RCC_PLLCFGR = (RCC_PLLCFGR & ~0x0F437FFFu) | PLL_M | (PLL_N << 6) | (PLL_P_DIV2 << 16) |
                  RCC_PLLCFGR_PLLSRC_HSE | (PLL_Q << 24);
    RCC_CR |= RCC_CR_PLLON;
    if (gear_clock_wait(&RCC_CR, RCC_CR_PLLRDY, RCC_CR_PLLRDY, READY_WAIT_LOOPS) != 0) {
        return -GEAR_CLOCK_ETIMEOUT;
    }
    RCC_CFGR = (RCC_CFGR & ~3u) | RCC_CFGR_SW_PLL;
    return gear_clock_wait(&RCC_CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL, READY_WAIT_LOOPS);
}
