/* STM32F405 clock tree, following RM0090 7.2 (clocks: HSE, HSI, PLL, Figure 21), 7.3.1 RCC_CR
 * (HSEBYP is written while HSEON = 0), 7.3.2 RCC_PLLCFGR, 7.3.3 RCC_CFGR, 5.4.1 PWR_CR (VOS scale
 * 1), 3.5.1 Table 10 and 3.9.1 FLASH_ACR (5 wait states at 168 MHz, 2.7-3.6 V).
 *
 * PLL: f_VCO_in = 2 MHz (RM0090 recommends 2 MHz to limit jitter) = HSE 8 MHz / M(4) or HSI
 * 16 MHz / M(8); f_VCO = 2 MHz * N(168) = 336 MHz, SYSCLK = f_VCO / P(2) = 168 MHz, 48 MHz domain
 * = / Q(7). AHB /1 = 168 MHz, APB1 /4 = 42 MHz (its maximum), APB2 /2 = 84 MHz: the same from
 * either source, so only the CAN bit timing's tolerance changes with a fallback. */
#include "gear_board.h"
#include "gear_clock.h"
#include "gear_stm32_regs.h"

#define HSE_HZ 8000000u
#define HSI_HZ 16000000u /* also the clock at reset, during the waits below */
#define PLL_IN_HZ 2000000u
#define PLL_N 168u
#define PLL_P_DIV2 0u /* PLLP bits 00 = /2 */
#define PLL_Q 7u
#define FLASH_WAIT_STATES 5u

_Static_assert(PLL_IN_HZ * PLL_N / 2u == GEAR_BOARD_CORE_HZ, "PLL settings do not give 168 MHz");
_Static_assert(GEAR_BOARD_CORE_HZ / 4u == GEAR_BOARD_CAN_PCLK_HZ, "APB1 = HCLK / 4");

int gear_clock_init(gear_clock_source_t board_source, gear_clock_status_t *out)
{
    RCC_APB1ENR |= RCC_APB1ENR_PWREN;
    PWR_CR |= PWR_CR_VOS;
    const int rc = gear_clock_source_start(board_source, HSI_HZ, out);
    if (rc != 0) {
        return rc;
    }
    const bool hsi = out->source == GEAR_CLOCK_HSI;
    /* Wait states before the clock goes up (RM0090 3.5.1 "increasing the CPU frequency"). */
    FLASH_ACR = (FLASH_ACR & ~FLASH_ACR_LATENCY_MASK) | FLASH_WAIT_STATES | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN |
                FLASH_ACR_DCEN;
    if ((FLASH_ACR & FLASH_ACR_LATENCY_MASK) != FLASH_WAIT_STATES) {
        return -GEAR_CLOCK_ETIMEOUT;
    }
    RCC_CFGR = (RCC_CFGR & ~(RCC_CFGR_HPRE_MASK | RCC_CFGR_PPRE1_MASK | RCC_CFGR_PPRE2_MASK)) | RCC_CFGR_PPRE1_DIV4 |
               RCC_CFGR_PPRE2_DIV2; /* HPRE = /1 */
    const uint32_t pll_m = (hsi ? HSI_HZ : HSE_HZ) / PLL_IN_HZ;
    RCC_PLLCFGR = (RCC_PLLCFGR & ~RCC_PLLCFGR_FIELDS_MASK) | (pll_m << RCC_PLLCFGR_PLLM_SHIFT) |
                  (PLL_N << RCC_PLLCFGR_PLLN_SHIFT) | (PLL_P_DIV2 << RCC_PLLCFGR_PLLP_SHIFT) |
                  (hsi ? 0u : RCC_PLLCFGR_PLLSRC_HSE) | (PLL_Q << RCC_PLLCFGR_PLLQ_SHIFT);
    if (gear_clock_pll_start(HSI_HZ) != 0) {
        return -GEAR_CLOCK_ETIMEOUT;
    }
    out->core_hz = GEAR_BOARD_CORE_HZ;
    out->can_pclk_hz = GEAR_BOARD_CAN_PCLK_HZ;
    return 0;
}
