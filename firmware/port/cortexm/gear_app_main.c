/* Application image for the STM32 boards (STM32F405: Cortex-M4F, 168 MHz; STM32F072: Cortex-M0,
 * 48 MHz): clock, bxCAN, the 100 Hz tick with deadline monitoring and the watchdog around the
 * platform-independent application step of firmware/app (gear_app.h).
 *
 * Time line of one period: SysTick (lowest priority) starts the period; the main loop drains
 * the frames received by the CAN RX0 interrupt (higher priority) into gear_app_on_frame, runs
 * gear_app_tick (supervision + controller step + frames out), queues the torque frame first
 * (TXFP: request order) and the status frame, hands its measured duration to
 * gear_app_note_timing, and refreshes the independent watchdog. A step that hangs, or a fault
 * handler, stops the refreshes: the IWDG resets the chip after GEAR_IWDG_TIMEOUT_MS. A deadline
 * miss is counted and reported in the status frame, not reset. */
#include <stdint.h>

#include "gear_app.h"
#include "gear_board.h"
#include "gear_bxcan.h"
#include "gear_clock.h"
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
#ifndef GEAR_IWDG_TIMEOUT_MS
#define GEAR_IWDG_TIMEOUT_MS 100u /* 10 periods at the nominal LSI; >= 68 ms at its fastest */
#endif
#if (GEAR_DEADLINE_US < 100u) || (GEAR_DEADLINE_US > GEAR_PERIOD_US)
#error "GEAR_DEADLINE_US must be in [100, GEAR_PERIOD_US]"
#endif
#if (GEAR_IWDG_TIMEOUT_MS * 1000u) < (3u * GEAR_PERIOD_US)
#error "GEAR_IWDG_TIMEOUT_MS must cover at least three periods"
#endif

#if defined(GEAR_BOARD_STM32F405)
#define LSI_HZ 32000u /* RM0090 7.2.5 */
#define CAN_PIN_AF 9u /* PB8 = CAN1_RX, PB9 = CAN1_TX (STM32F405 data sheet, alternate functions) */
#elif defined(GEAR_BOARD_STM32F072)
#define LSI_HZ 40000u /* RM0091 7.2.5 */
#define CAN_PIN_AF 4u /* PB8 = CAN_RX, PB9 = CAN_TX (STM32F072 data sheet, alternate functions) */
#else
#error "the application image runs on the STM32 boards only"
#endif

static gear_app_t app;

__attribute__((noreturn)) void gear_port_fault(uint32_t exception_number)
{
    (void)exception_number;
    gear_irq_disable();
    for (;;) {
        /* no refresh: the independent watchdog resets the chip */
    }
}

void gear_isr_can_rx0(void) { gear_bxcan_isr(); }
void gear_isr_can_sce(void) { gear_bxcan_isr(); }

/* PB8/PB9 to the bxCAN alternate function (RM0090 8.3.2 / RM0091 9.3.2; MODER, OSPEEDR, PUPDR
 * and AFRH in RM0090 8.4.1, 8.4.3, 8.4.4, 8.4.10). */
static void can_pins_and_clock(void)
{
#if defined(GEAR_BOARD_STM32F405)
    RCC_AHB1ENR |= RCC_AHB1ENR_GPIOBEN;
    RCC_APB1ENR |= RCC_APB1ENR_CAN1EN;
#else
    RCC_AHBENR |= RCC_AHBENR_GPIOBEN;
    RCC_APB1ENR |= RCC_APB1ENR_CANEN;
#endif
    GPIO_MODER(GPIOB_BASE) = (GPIO_MODER(GPIOB_BASE) & ~(0xFu << 16)) | (0xAu << 16);
    GPIO_OSPEEDR(GPIOB_BASE) |= (0xFu << 16);
    GPIO_PUPDR(GPIOB_BASE) = (GPIO_PUPDR(GPIOB_BASE) & ~(0xFu << 16)) | (0x1u << 16); /* RX pull-up */
    GPIO_AFRH(GPIOB_BASE) = (GPIO_AFRH(GPIOB_BASE) & ~0xFFu) | (CAN_PIN_AF << 4) | CAN_PIN_AF;
}

static void send(const gear_app_frame_t *f)
{
    gear_bxcan_frame_t tx = {f->id, f->dlc, {0}};
    for (uint32_t i = 0u; (i < f->dlc) && (i < 8u); i++) {
        tx.data[i] = f->data[i];
    }
    (void)gear_bxcan_send(&tx); /* a full mailbox set is counted by the driver (tx_busy) */
}

int main(void)
{
    if (gear_clock_init() != 0) {
        /* Without the crystal the CAN bit timing is wrong: never join the bus. */
        gear_port_fault(0u);
    }
    gear_app_cfg_t cfg;
    gear_app_default_cfg(&cfg);
    if (gear_app_init(&app, &cfg) != 0) {
        gear_port_fault(0u);
    }
    can_pins_and_clock();
    const gear_bxcan_cfg_t can_cfg = {
        .pclk_hz = GEAR_BOARD_CAN_PCLK_HZ,
        .bitrate = 500000u,
        .sample_permille = 875u,
        .rx_ids = {GEAR_CAN_ID_PLANT_STATE, GEAR_CAN_ID_COMMAND},
        .rx_id_count = 2u,
        .loopback = false,
    };
    if (gear_bxcan_init(&can_cfg) != 0) {
        gear_port_fault(0u);
    }
    /* CAN reception preempts the step (priority 0x40 vs SysTick 0xFF). */
    gear_nvic_set_priority(GEAR_BOARD_IRQN_CAN_RX0, 0x40u);
    gear_nvic_enable(GEAR_BOARD_IRQN_CAN_RX0);
#if GEAR_BOARD_IRQN_CAN_SCE != GEAR_BOARD_IRQN_CAN_RX0
    gear_nvic_set_priority(GEAR_BOARD_IRQN_CAN_SCE, 0x40u);
    gear_nvic_enable(GEAR_BOARD_IRQN_CAN_SCE);
#endif
    const gear_tick_cfg_t tick_cfg = {GEAR_BOARD_CORE_HZ, GEAR_PERIOD_US, GEAR_DEADLINE_US};
    if ((gear_tick_start(&tick_cfg) != 0) || (gear_iwdg_start(GEAR_IWDG_TIMEOUT_MS, LSI_HZ) != 0)) {
        gear_port_fault(0u);
    }

    uint64_t now_us = 0u;
    for (;;) {
        now_us += (uint64_t)gear_tick_wait() * GEAR_PERIOD_US;
        gear_tick_begin();
        gear_bxcan_frame_t rx;
        while (gear_bxcan_receive(&rx)) {
            (void)gear_app_on_frame(&app, rx.id, rx.data, rx.dlc, now_us); /* rejections are counted */
        }
        gear_app_out_t out;
        int n = gear_app_tick(&app, now_us, &out);
        if (n >= 1) {
            send(&out.torque);
            if (out.status_valid) {
                send(&out.status);
            }
        }
        bool met = gear_tick_end();
        gear_tick_stats_t st;
        gear_tick_stats(&st);
        gear_app_note_timing(&app, st.last_us, !met);
        gear_iwdg_refresh();
    }
}
