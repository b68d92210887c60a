/* Application image for the STM32 boards (STM32F405: Cortex-M4F, 168 MHz; STM32F072: Cortex-M0,
 * 48 MHz): start-up (gear_boot.h: watchdog first, clock with HSI fallback, bxCAN with a bounded
 * retry), the 100 Hz tick with deadline monitoring and the watchdog around the
 * platform-independent application step of firmware/app (gear_app.h).
 *
 * Time line of one period: SysTick (lowest priority) starts the period; the main loop drains
 * the frames received by the CAN RX0 interrupt (higher priority) into gear_app_on_frame, hands
 * the CAN controller's error counts and the clock to gear_app_note_port, runs gear_app_tick
 * (supervision + controller step + frames out), queues the torque frame first (TXFP: request
 * order) and the status frame, hands its measured duration to gear_app_note_timing, and
 * refreshes the independent watchdog. A step that hangs stops the refreshes: the IWDG resets the
 * chip after GEAR_IWDG_TIMEOUT_MS. A fault handler, or a start-up step that failed after its
 * retries, resets the chip at once (gear_port_fault). A deadline miss is counted and reported in
 * the status frame, not reset. */
#include <stdint.h>

#include "gear_app.h"
#include "gear_app_can.h"
#include "gear_board.h"
#include "gear_boot.h"
#include "gear_bxcan.h"
#include "gear_iwdg.h"
#include "gear_startup.h"
#include "gear_stm32_regs.h"
#include "gear_tick.h"

#ifndef GEAR_PERIOD_US
#define GEAR_PERIOD_US 10000u /* 100 Hz */
#endif
#ifndef GEAR_DEADLINE_US
#define GEAR_DEADLINE_US 5000u /* half a period: the torque must follow the state well inside it */
#endif
#if (GEAR_DEADLINE_US < 100u) || (GEAR_DEADLINE_US > GEAR_PERIOD_US)
#error "GEAR_DEADLINE_US must be in [100, GEAR_PERIOD_US]"
#endif
#if (GEAR_IWDG_TIMEOUT_MS * 1000u) < (3u * GEAR_PERIOD_US)
#error "GEAR_IWDG_TIMEOUT_MS must cover at least three periods"
#endif
#if !defined(GEAR_BOARD_STM32F405) && !defined(GEAR_BOARD_STM32F072)
#error "the application image runs on the STM32 boards only"
#endif
_Static_assert((int)GEAR_CLOCK_HSE_CRYSTAL == (int)GEAR_CLOCK_SRC_HSE_CRYSTAL &&
                   (int)GEAR_CLOCK_HSE_BYPASS == (int)GEAR_CLOCK_SRC_HSE_BYPASS &&
                   (int)GEAR_CLOCK_HSI == (int)GEAR_CLOCK_SRC_HSI,
               "gear_clock_source_t and gear_clock_src_t are both the DBC's ClockSource values");

static gear_app_t app;

__attribute__((noreturn)) void gear_port_fault(uint32_t exception_number)
{
    (void)exception_number;
    gear_irq_disable();
    gear_system_reset(); /* the watchdog, running since start-up, is the backstop */
}

void gear_isr_can_rx0(void) { gear_bxcan_isr(); }
void gear_isr_can_sce(void) { gear_bxcan_isr(); }

int main(void)
{
    gear_app_cfg_t cfg;
    gear_app_default_cfg(&cfg);
    if (gear_app_init(&app, &cfg) != 0) { /* a bounded computation: see gear_boot.h, step 1 */
        gear_port_fault(0u);
    }
    static const uint16_t rx_ids[] = {GEAR_CAN_ID_PLANT_STATE, GEAR_CAN_ID_COMMAND};
    gear_boot_t boot;
    if (gear_boot(&boot, rx_ids, (uint8_t)(sizeof rx_ids / sizeof rx_ids[0])) != 0) {
        gear_port_fault(0u); /* after the bounded retries: from reset again */
    }
    /* CAN reception preempts the step (priority 0x40 vs SysTick 0xFF). */
    gear_app_can_irq_enable();
    const gear_tick_cfg_t tick_cfg = {boot.clock.core_hz, GEAR_PERIOD_US, GEAR_DEADLINE_US};
    if (gear_tick_start(&tick_cfg) != 0) {
        gear_port_fault(0u);
    }

    uint64_t now_us = 0u;
    for (;;) {
        now_us += (uint64_t)gear_tick_wait() * GEAR_PERIOD_US;
        gear_tick_begin();
        gear_bxcan_frame_t rx;
        while (gear_bxcan_receive(&rx)) { /* at most GEAR_BXCAN_RX_RING frames are queued */
            (void)gear_app_on_frame(&app, rx.id, rx.data, rx.dlc, now_us); /* rejections are counted */
        }
        gear_app_can_note_port(&app, (gear_clock_src_t)boot.clock.source, boot.clock.fallback);
        gear_app_out_t out;
        int n = gear_app_tick(&app, now_us, &out);
        if (n >= 1) {
            /* a full mailbox set is counted by the driver (tx_busy) */
            (void)gear_app_can_send(&out.torque);
            if (out.status_valid) {
                (void)gear_app_can_send(&out.status);
            }
        }
        bool met = gear_tick_end();
        gear_tick_stats_t st;
        gear_tick_stats(&st);
        gear_app_note_timing(&app, st.last_us, !met);
        gear_iwdg_refresh();
    }
}
