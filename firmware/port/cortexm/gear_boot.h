/* Start-up of the STM32 application images: the init steps in an order where none can hang the
 * chip, and a bounded retry of the one that depends on the outside world.
 *
 *   1. gear_app_init (by the caller, before gear_boot): a bounded computation (the controller
 *      design), no hardware, cannot block; it runs first because on the Cortex-M0 its soft-double
 *      design may take longer than the run-time watchdog timeout.
 *   2. The independent watchdog (gear_iwdg_start): from here a hang anywhere resets the chip
 *      after GEAR_IWDG_TIMEOUT_MS. Every later step is bounded well inside that timeout and the
 *      watchdog is refreshed between steps.
 *   3. The clock (gear_clock_init): the board's source, or the HSI when its HSE does not start.
 *   4. The CAN pins (AFRH before MODER, so a pin never drives a wrong alternate function) and
 *      the bxCAN clock.
 *   5. bxCAN (gear_bxcan_init) with the bit timing for the clock actually running (an HSI needs a
 *      timing that tolerates its 1 % accuracy), up to GEAR_BOOT_CAN_TRIES times: a bus held
 *      dominant or an unpowered transceiver keeps it in initialization mode.
 * A failure of 3 or 5 is returned; the caller resets the chip (gear_port_fault), so a transient
 * fault (a bus released later) is retried from reset. */
#ifndef GEAR_BOOT_H
#define GEAR_BOOT_H

#include <stdint.h>

#include "gear_bxcan.h"
#include "gear_clock.h"

#ifndef GEAR_IWDG_TIMEOUT_MS
#define GEAR_IWDG_TIMEOUT_MS 100u /* 10 periods at the nominal LSI; >= 68 ms at its fastest */
#endif
#ifndef GEAR_BOOT_CAN_TRIES
#define GEAR_BOOT_CAN_TRIES 3u
#endif
#if (GEAR_BOOT_CAN_TRIES < 1u) || (GEAR_BOOT_CAN_TRIES > 10u)
#error "GEAR_BOOT_CAN_TRIES must be in [1, 10]"
#endif
#define GEAR_BOOT_BITRATE 500000u
#define GEAR_BOOT_SAMPLE_PERMILLE 875u    /* CiA 301 */
#define GEAR_BOOT_HSE_TOLERANCE_PPM 3000u /* a crystal is within 100 ppm; a wide margin */
#define GEAR_BOOT_HSI_TOLERANCE_PPM 10000u /* the HSI's factory accuracy at 25 C (data sheets: 1 %) */

/* The watchdog and each bounded step fit (the handshakes at the core clock, the clock waits at the
 * reset clock, which is at least 8 MHz; a step is between two refreshes). */
#if (GEAR_CLOCK_WAIT_MS_MAX * 2u >= GEAR_IWDG_TIMEOUT_MS) || (3u * GEAR_BXCAN_MODE_WAIT_US / 1000u * 2u >= GEAR_IWDG_TIMEOUT_MS)
#error "GEAR_IWDG_TIMEOUT_MS must exceed twice every bounded boot step"
#endif

typedef struct {
    gear_clock_status_t clock;
    int clock_rc;
    int can_rc;
    uint32_t can_tries; /* gear_bxcan_init calls made */
    gear_bxcan_timing_t can_timing;
} gear_boot_t;

/* Steps 2..5 above. Returns 0, or the negative code of the step that failed (b says which). */
int gear_boot(gear_boot_t *b, const uint16_t *rx_ids, uint8_t rx_id_count);

#endif /* GEAR_BOOT_H */
