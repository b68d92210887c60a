/* gear_app_can: the application (gear_app.h) on the CAN driver interface (gear_bxcan.h), for the
 * images whose main loop joins them: the STM32 application (gear_app_main.c, the bxCAN driver) and the
 * PIL image (pil/gear_pil_main.c, the SLCAN driver behind the same interface). One place for what the
 * application's frames and port status are in the driver's terms.
 *
 * Static functions in the header (not inline, not a .c of their own): each image gets its own copy,
 * which the compiler places or inlines in its main loop as it sees fit, with no call across files (the
 * STM32F072 image has about a hundred bytes of flash to spare; measured with tests/bench/arm_size.py:
 * 64 B less there than the two images' own copies, which GCC inlined at both send calls). Every file
 * that includes this header calls all three. */
#ifndef GEAR_APP_CAN_H
#define GEAR_APP_CAN_H

#include <stdbool.h>
#include <stdint.h>

#include "gear_app.h"
#include "gear_board.h"
#include "gear_bxcan.h"
#include "gear_cm_regs.h"

/* Queues one application frame with the driver. Returns gear_bxcan_send's result (0, or negative:
 * all mailboxes full, counted by the driver as well). */
static int gear_app_can_send(const gear_app_frame_t *f)
{
    gear_bxcan_frame_t tx = {f->id, f->dlc, {0}};
    for (uint32_t i = 0u; (i < f->dlc) && (i < 8u); i++) {
        tx.data[i] = f->data[i];
    }
    return gear_bxcan_send(&tx);
}

/* Hands the driver's error counts and the given clock to the application (gear_app_note_port, GearStatus
 * page 5); valid by construction (the driver's last error code is a 3-bit field, clock a source). */
static void gear_app_can_note_port(gear_app_t *app, gear_clock_src_t clock, bool clock_fallback)
{
    gear_bxcan_counters_t c;
    gear_bxcan_counters(&c);
    const gear_app_port_status_t st = {
        .error_warning = c.error_warning,
        .error_passive = c.error_passive,
        .bus_off = c.bus_off,
        .lec_events = c.lec_events,
        .rx_dropped = c.rx_dropped,
        .last_error_code = c.last_error_code,
        .clock = clock,
        .clock_fallback = clock_fallback,
    };
    (void)gear_app_note_port(app, &st);
}

/* Enables the CAN driver's interrupts at priority 0x40, above SysTick's 0xFF: reception preempts the
 * step (a frame is taken from the controller, or the UART, as it comes; the step runs in thread mode
 * after SysTick). */
static void gear_app_can_irq_enable(void)
{
    gear_nvic_set_priority(GEAR_BOARD_IRQN_CAN_RX0, 0x40u);
    gear_nvic_enable(GEAR_BOARD_IRQN_CAN_RX0);
#if GEAR_BOARD_IRQN_CAN_SCE != GEAR_BOARD_IRQN_CAN_RX0
    gear_nvic_set_priority(GEAR_BOARD_IRQN_CAN_SCE, 0x40u);
    gear_nvic_enable(GEAR_BOARD_IRQN_CAN_SCE);
#endif
}

#endif /* GEAR_APP_CAN_H */
