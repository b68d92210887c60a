/* System clock set-up of the STM32 application images, with a per-board clock source.
 *
 * The source is the board's choice (GEAR_BOARD_CLOCK, gear_board.h, from the CMake cache variable
 * GEAR_CLOCK): an 8 MHz HSE crystal, HSE bypass (an 8 MHz clock driven into OSC_IN, as the on-board
 * ST-LINK's MCO does on Nucleo boards), or the internal HSI. When an HSE source does not become
 * ready within its bounded wait (no crystal fitted, no MCO, a broken oscillator), the HSE is
 * switched off and the chip runs on the HSI instead, with the same PLL output: the caller then
 * recomputes the CAN bit timing for the HSI's tolerance and reports the fallback (GearStatus
 * ClockSource / ClockFallback). Every wait is bounded well inside the watchdog's timeout.
 *
 * STM32F405 (gear_clock_stm32f4.c): PLL input 2 MHz (HSE / 4 or HSI / 8) -> 168 MHz SYSCLK = HCLK,
 * APB1 42 MHz (bxCAN), APB2 84 MHz. STM32F072 (gear_clock_stm32f0.c): HSE / 1 x 6 or HSI / 2 x 12
 * -> 48 MHz, APB 48 MHz. */
#ifndef GEAR_CLOCK_H
#define GEAR_CLOCK_H

#include <stdbool.h>
#include <stdint.h>

#define GEAR_CLOCK_ETIMEOUT 1 /* the HSI or the PLL did not become ready: the caller resets the chip */
#define GEAR_CLOCK_EINVAL 2   /* an unknown source, or a NULL argument */

/* The values are the DBC's GearStatus.ClockSource values (0 is HOST, the Linux port). */
typedef enum {
    GEAR_CLOCK_HSE_CRYSTAL = 1,
    GEAR_CLOCK_HSE_BYPASS = 2,
    GEAR_CLOCK_HSI = 3
} gear_clock_source_t;

typedef struct {
    gear_clock_source_t source; /* the source the PLL runs from */
    bool fallback;              /* the board's HSE did not start: source is the HSI */
    uint32_t core_hz;
    uint32_t can_pclk_hz;       /* the APB clock of bxCAN */
} gear_clock_status_t;

/* Sets up the clock tree from board_source, falling back to the HSI as above. Returns 0 with *out
 * filled, -GEAR_CLOCK_EINVAL, or -GEAR_CLOCK_ETIMEOUT (*out says which source was tried).
 * Bounded: at most GEAR_CLOCK_WAIT_MS_MAX milliseconds of waiting in all. */
int gear_clock_init(gear_clock_source_t board_source, gear_clock_status_t *out);

/* The two halves the chip files share (gear_clock.c): the source with its fallback (validates
 * board_source, fills *out with the source used), and the PLL lock and the switch to it. Both
 * return 0 or a negative code as gear_clock_init. reset_hz: the clock the waits run at. */
int gear_clock_source_start(gear_clock_source_t board_source, uint32_t reset_hz, gear_clock_status_t *out);
int gear_clock_pll_start(uint32_t reset_hz);

/* The waits, in milliseconds at the clock of the moment (each poll takes at least 4 cycles, so a
 * wait is at most this long at that clock, and longer only by flash wait states). */
#define GEAR_CLOCK_HSE_WAIT_MS 20u /* an 8 MHz crystal starts in about 2 ms (data sheets: tSU(HSE)) */
#define GEAR_CLOCK_PLL_WAIT_MS 2u  /* lock time about 0.1 ms */
#define GEAR_CLOCK_SW_WAIT_MS 1u
#define GEAR_CLOCK_WAIT_MS_MAX (GEAR_CLOCK_HSE_WAIT_MS + 2u * GEAR_CLOCK_PLL_WAIT_MS + GEAR_CLOCK_SW_WAIT_MS)

#endif /* GEAR_CLOCK_H */
