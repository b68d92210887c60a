/* Facts of each supported board, selected by one GEAR_BOARD_* definition from CMake
 * (firmware/port/cortexm/CMakeLists.txt checks the combination of board, core and numeric build).
 * GEAR_BOARD_CLOCK (a gear_clock_source_t, gear_clock.h) is the board's clock source; CMake's
 * GEAR_CLOCK=crystal|bypass|hsi overrides the default. */
#ifndef GEAR_BOARD_H
#define GEAR_BOARD_H

#if defined(GEAR_BOARD_STM32F405)
/* STM32F405 (Cortex-M4F), RM0090 12.1.2 Table 61: 82 maskable interrupts. */
#define GEAR_BOARD_NAME "stm32f405"
#define GEAR_BOARD_IRQ_COUNT 82u
#define GEAR_BOARD_IRQN_CAN_RX0 20u
#define GEAR_BOARD_IRQN_CAN_SCE 22u
#define GEAR_BOARD_CORE_HZ 168000000u
#define GEAR_BOARD_CAN_PCLK_HZ 42000000u /* APB1 */
#define GEAR_BOARD_HAS_CAN 1
#define GEAR_BOARD_LSI_HZ 32000u /* RM0090 7.2.5 */
#define GEAR_BOARD_CAN_PIN_AF 9u /* PB8 = CAN1_RX, PB9 = CAN1_TX (STM32F405 data sheet, alternate functions) */
#ifndef GEAR_BOARD_CLOCK
#define GEAR_BOARD_CLOCK GEAR_CLOCK_HSE_CRYSTAL /* an 8 MHz crystal, as on most F405 boards */
#endif
#elif defined(GEAR_BOARD_STM32F072)
/* STM32F072 (Cortex-M0), RM0091 "Interrupts and events", vector table: 32 interrupts; bxCAN shares IRQ 30 with CEC. */
#define GEAR_BOARD_NAME "stm32f072"
#define GEAR_BOARD_IRQ_COUNT 32u
#define GEAR_BOARD_IRQN_CAN_RX0 30u
#define GEAR_BOARD_IRQN_CAN_SCE 30u
#define GEAR_BOARD_CORE_HZ 48000000u
#define GEAR_BOARD_CAN_PCLK_HZ 48000000u /* APB */
#define GEAR_BOARD_HAS_CAN 1
#define GEAR_BOARD_LSI_HZ 40000u /* RM0091 7.2.5 */
#define GEAR_BOARD_CAN_PIN_AF 4u /* PB8 = CAN_RX, PB9 = CAN_TX (STM32F072 data sheet, alternate functions) */
#ifndef GEAR_BOARD_CLOCK
#define GEAR_BOARD_CLOCK GEAR_CLOCK_HSE_BYPASS /* Nucleo-F072RB: the ST-LINK's 8 MHz MCO on OSC_IN */
#endif
#elif defined(GEAR_BOARD_MPS2_AN386)
/* QEMU mps2-an386 (Cortex-M4F): 32 external interrupts in QEMU's model; SysTick runs on the
 * 25 MHz system clock. */
#define GEAR_BOARD_NAME "mps2-an386"
#define GEAR_BOARD_IRQ_COUNT 32u
#define GEAR_BOARD_CORE_HZ 25000000u
#define GEAR_BOARD_HAS_CAN 0
#if defined(GEAR_PIL)
/* The PIL image (pil/gear_slcan.h): SLCAN on CMSDK UART0, whose RX interrupt (IRQ 0) and the
 * UART0..2 overrun interrupt (IRQ 12) take the bxCAN RX0 and SCE vectors' places. */
#define GEAR_BOARD_IRQN_CAN_RX0 0u
#define GEAR_BOARD_IRQN_CAN_SCE 12u
#endif
#elif defined(GEAR_BOARD_MICROBIT)
/* QEMU microbit (nRF51822, Cortex-M0): 32 interrupts; QEMU's SysTick runs at 16 MHz. */
#define GEAR_BOARD_NAME "microbit"
#define GEAR_BOARD_IRQ_COUNT 32u
#define GEAR_BOARD_CORE_HZ 16000000u
#define GEAR_BOARD_HAS_CAN 0
#if defined(GEAR_PIL)
/* The PIL image (pil/gear_slcan.h): SLCAN on UART0, whose one interrupt (ID 2: RXDRDY and ERROR)
 * takes the bxCAN RX0 vector's place (one shared vector, as on the STM32F072). */
#define GEAR_BOARD_IRQN_CAN_RX0 2u
#define GEAR_BOARD_IRQN_CAN_SCE 2u
#endif
#else
#error "define one GEAR_BOARD_* (STM32F405, STM32F072, MPS2_AN386, MICROBIT)"
#endif

#endif /* GEAR_BOARD_H */
