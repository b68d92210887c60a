/* Independent watchdog (RM0090 21 "Independent watchdog (IWDG)": 21.3.2 start, 21.3.3
 * register access protection, 21.4 registers; RM0091 has the same block on STM32F0).
 * Clocked by the LSI RC (RM0090 7.2.5: about 32 kHz on STM32F4, 17..47 kHz over the data-sheet
 * range; RM0091: 40 kHz on STM32F0). Once started it cannot be stopped; only a refresh
 * (gear_iwdg_refresh) within the timeout keeps the chip from resetting. */
#ifndef GEAR_IWDG_H
#define GEAR_IWDG_H

#include <stdint.h>

#define GEAR_IWDG_EINVAL 1

/* Starts the watchdog with the timeout nearest timeout_ms at the nominal lsi_hz (prescaler
 * /4../256, 12-bit reload). Returns 0 or -GEAR_IWDG_EINVAL (timeout not representable). */
int gear_iwdg_start(uint32_t timeout_ms, uint32_t lsi_hz);
void gear_iwdg_refresh(void);

#endif /* GEAR_IWDG_H */
