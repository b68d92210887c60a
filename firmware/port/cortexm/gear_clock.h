/* System clock set-up of the STM32 application images.
 * STM32F405 (gear_clock_stm32f4.c): HSE 8 MHz -> PLL -> SYSCLK = HCLK 168 MHz, APB1 42 MHz
 * (bxCAN), APB2 84 MHz. STM32F072 (gear_clock_stm32f0.c): HSE 8 MHz -> PLL x6 -> 48 MHz,
 * APB 48 MHz. */
#ifndef GEAR_CLOCK_H
#define GEAR_CLOCK_H

#include <stdint.h>

#define GEAR_CLOCK_ETIMEOUT 1 /* HSE or PLL did not become ready: the chip stays on HSI */

/* Returns 0, or -GEAR_CLOCK_ETIMEOUT (bounded waits; the caller reports and keeps running on
 * the internal oscillator, with the CAN bit timing then wrong: it must not join the bus). */
int gear_clock_init(void);

/* Shared by the chip files: polls until (*reg & mask) == want, at most `loops` reads.
 * Returns 0, or -GEAR_CLOCK_ETIMEOUT. */
static inline int gear_clock_wait(volatile uint32_t *reg, uint32_t mask, uint32_t want, uint32_t loops)
{
    for (uint32_t i = 0u; i < loops; i++) {
        if ((*reg & mask) == want) {
            return 0;
        }
    }
    return -GEAR_CLOCK_ETIMEOUT;
}

#endif /* GEAR_CLOCK_H */
