/* STM32F072 clock tree, following RM0091 7.2 (clocks), 7.4.1 RCC_CR (HSEBYP is written while
 * HSEON = 0), 7.4.2 RCC_CFGR (PLLSRC[16:15] = 10: HSE/PREDIV, 00: HSI/2; PLLMUL[21:18] = mul - 2),
 * 7.4.12 RCC_CFGR2 (PREDIV /1) and 3.5.1 FLASH_ACR (1 wait state for 24 MHz < SYSCLK <= 48 MHz).
 * SYSCLK = HCLK = PCLK = 48 MHz from HSE 8 MHz x 6 or from HSI 8 MHz / 2 x 12: the same from either
 * source, so only the CAN bit timing's tolerance changes with a fallback. */
#include "gear_board.h"
#include "gear_clock.h"
#include "gear_stm32_regs.h"

#define HSE_HZ 8000000u
#define HSI_HZ 8000000u /* also the clock at reset, during the waits below */
#define PLL_MUL_HSE 6u
#define PLL_MUL_HSI 12u /* of HSI / 2 */
#define FLASH_WAIT_STATES 1u

_Static_assert(HSE_HZ * PLL_MUL_HSE == GEAR_BOARD_CORE_HZ, "PLL settings do not give 48 MHz");
_Static_assert(HSI_HZ / 2u * PLL_MUL_HSI == GEAR_BOARD_CORE_HZ, "PLL settings do not give 48 MHz");

int gear_clock_init(gear_clock_source_t board_source, gear_clock_status_t *out)
{
    const int rc = gear_clock_source_start(board_source, HSI_HZ, out);
    if (rc != 0) {
        return rc;
    }
    const bool hsi = out->source == GEAR_CLOCK_HSI;
    FLASH_ACR = (FLASH_ACR & ~FLASH_ACR_LATENCY_MASK) | FLASH_WAIT_STATES | FLASH_ACR_PRFTBE;
    RCC_CFGR2 = RCC_CFGR2 & ~RCC_CFGR2_PREDIV_MASK; /* PREDIV /1 */
    const uint32_t mul = hsi ? PLL_MUL_HSI : PLL_MUL_HSE;
    RCC_CFGR = (RCC_CFGR & ~(RCC_CFGR_PLLMUL_MASK | RCC_CFGR_PLLSRC_MASK | RCC_CFGR_HPRE_MASK | RCC_CFGR_PPRE_MASK)) |
               ((mul - 2u) << RCC_CFGR_PLLMUL_SHIFT) | (hsi ? RCC_CFGR_PLLSRC_HSI_DIV2 : RCC_CFGR_PLLSRC_HSE_PREDIV);
    if (gear_clock_pll_start(HSI_HZ) != 0) {
        return -GEAR_CLOCK_ETIMEOUT;
    }
    out->core_hz = GEAR_BOARD_CORE_HZ;
    out->can_pclk_hz = GEAR_BOARD_CAN_PCLK_HZ;
    return 0;
}
