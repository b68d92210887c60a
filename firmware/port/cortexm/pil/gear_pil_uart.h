/* The UART under the SLCAN driver, per QEMU board (one GEAR_BOARD_* from CMake): a few inline
 * operations, so gear_slcan.c has no register in it.
 *
 * mps2-an386: CMSDK APB UART0 at 0x40004000 (ARM DDI 0479 "Cortex-M System Design Kit" 4.2, the
 * APB UART; QEMU hw/char/cmsdk-apb-uart.c, hw/arm/mps2.c: UART0 RX interrupt = IRQ 0, TX = IRQ 1,
 * the overrun interrupts of UART0..2 ORed into IRQ 12). One byte of RX buffer.
 * microbit: the nRF51822's UART0 at 0x40002000 (nRF51 Series Reference Manual v3.0, 29 UART;
 * QEMU hw/char/nrf51_uart.c: a 6-byte RX FIFO, interrupt ID 2). RXDRDY is cleared before RXD is
 * read (29.4: the event is generated again while the FIFO holds bytes).
 * QEMU's models take a byte from the host only while they have room, so neither overruns by itself;
 * the driver still counts the overrun flags, as the silicon sets them. */
#ifndef GEAR_PIL_UART_H
#define GEAR_PIL_UART_H

#include <stdbool.h>
#include <stdint.h>

#include "gear_cm_regs.h"

#if defined(GEAR_BOARD_MPS2_AN386)
#define GEAR_PIL_UART_BASE 0x40004000u
#define GEAR_PIL_UART_DATA GEAR_REG32(GEAR_PIL_UART_BASE + 0x000u)
#define GEAR_PIL_UART_STATE GEAR_REG32(GEAR_PIL_UART_BASE + 0x004u)
#define GEAR_PIL_UART_CTRL GEAR_REG32(GEAR_PIL_UART_BASE + 0x008u)
#define GEAR_PIL_UART_INTSTATUS GEAR_REG32(GEAR_PIL_UART_BASE + 0x00Cu) /* write 1s: INTCLEAR */
#define GEAR_PIL_UART_BAUDDIV GEAR_REG32(GEAR_PIL_UART_BASE + 0x010u)
#define GEAR_PIL_UART_STATE_TXFULL (1u << 0)
#define GEAR_PIL_UART_STATE_RXFULL (1u << 1)
#define GEAR_PIL_UART_STATE_TXOR (1u << 2) /* write 1 to clear */
#define GEAR_PIL_UART_STATE_RXOR (1u << 3) /* write 1 to clear */
#define GEAR_PIL_UART_CTRL_TXEN (1u << 0)
#define GEAR_PIL_UART_CTRL_RXEN (1u << 1)
#define GEAR_PIL_UART_CTRL_RXINTEN (1u << 3)
#define GEAR_PIL_UART_CTRL_RXORINTEN (1u << 5)
#define GEAR_PIL_UART_INT_RX (1u << 1)
#define GEAR_PIL_UART_INT_RXOR (1u << 3)
#define GEAR_PIL_UART_BAUDDIV_MIN 16u /* DDI 0479: the divisor must be at least 16 */

static inline bool gear_pil_uart_init(uint32_t pclk_hz, uint32_t baud)
{
    if ((baud == 0u) || (pclk_hz / baud < GEAR_PIL_UART_BAUDDIV_MIN)) {
        return false;
    }
    GEAR_PIL_UART_CTRL = 0u;
    GEAR_PIL_UART_BAUDDIV = pclk_hz / baud;
    GEAR_PIL_UART_STATE = GEAR_PIL_UART_STATE_RXOR | GEAR_PIL_UART_STATE_TXOR;
    GEAR_PIL_UART_INTSTATUS = GEAR_PIL_UART_INT_RX | GEAR_PIL_UART_INT_RXOR;
    GEAR_PIL_UART_CTRL = GEAR_PIL_UART_CTRL_TXEN | GEAR_PIL_UART_CTRL_RXEN | GEAR_PIL_UART_CTRL_RXINTEN |
                         GEAR_PIL_UART_CTRL_RXORINTEN;
    return true;
}
/* Interrupt side, first: whether a byte was lost (the flag is cleared), and the interrupt acknowledged. */
static inline bool gear_pil_uart_take_overrun(void)
{
    const bool lost = (GEAR_PIL_UART_STATE & GEAR_PIL_UART_STATE_RXOR) != 0u;
    if (lost) {
        GEAR_PIL_UART_STATE = GEAR_PIL_UART_STATE_RXOR;
    }
    GEAR_PIL_UART_INTSTATUS = GEAR_PIL_UART_INT_RX | GEAR_PIL_UART_INT_RXOR;
    return lost;
}
/* One received byte, if there is one. */
static inline bool gear_pil_uart_read(uint8_t *b)
{
    if ((GEAR_PIL_UART_STATE & GEAR_PIL_UART_STATE_RXFULL) == 0u) {
        return false;
    }
    *b = (uint8_t)GEAR_PIL_UART_DATA;
    return true;
}
/* Writes one byte after at most `loops` polls of the transmitter; false when it stayed busy. */
static inline bool gear_pil_uart_write(uint8_t b, uint32_t loops)
{
    if (!gear_reg_wait(&GEAR_PIL_UART_STATE, GEAR_PIL_UART_STATE_TXFULL, 0u, loops)) {
        return false;
    }
    GEAR_PIL_UART_DATA = b;
    return true;
}
#elif defined(GEAR_BOARD_MICROBIT)
#define GEAR_PIL_UART_BASE 0x40002000u
#define GEAR_PIL_UART_TASKS_STARTRX GEAR_REG32(GEAR_PIL_UART_BASE + 0x000u)
#define GEAR_PIL_UART_TASKS_STARTTX GEAR_REG32(GEAR_PIL_UART_BASE + 0x008u)
#define GEAR_PIL_UART_EVENTS_RXDRDY GEAR_REG32(GEAR_PIL_UART_BASE + 0x108u)
#define GEAR_PIL_UART_EVENTS_TXDRDY GEAR_REG32(GEAR_PIL_UART_BASE + 0x11Cu)
#define GEAR_PIL_UART_EVENTS_ERROR GEAR_REG32(GEAR_PIL_UART_BASE + 0x124u)
#define GEAR_PIL_UART_INTENSET GEAR_REG32(GEAR_PIL_UART_BASE + 0x304u)
#define GEAR_PIL_UART_ERRORSRC GEAR_REG32(GEAR_PIL_UART_BASE + 0x480u) /* write 1s to clear */
#define GEAR_PIL_UART_ENABLE GEAR_REG32(GEAR_PIL_UART_BASE + 0x500u)
#define GEAR_PIL_UART_RXD GEAR_REG32(GEAR_PIL_UART_BASE + 0x518u)
#define GEAR_PIL_UART_TXD GEAR_REG32(GEAR_PIL_UART_BASE + 0x51Cu)
#define GEAR_PIL_UART_BAUDRATE GEAR_REG32(GEAR_PIL_UART_BASE + 0x524u)
#define GEAR_PIL_UART_INT_RXDRDY (1u << 2)
#define GEAR_PIL_UART_INT_ERROR (1u << 9)
#define GEAR_PIL_UART_ERRORSRC_OVERRUN (1u << 0)
#define GEAR_PIL_UART_ENABLE_ON 4u
#define GEAR_PIL_UART_BAUDRATE_115200 0x01D7E000u /* 29.8.10 BAUDRATE */

static inline bool gear_pil_uart_init(uint32_t pclk_hz, uint32_t baud)
{
    (void)pclk_hz;
    if (baud != 115200u) {
        return false; /* the one rate the table entry above gives */
    }
    GEAR_PIL_UART_BAUDRATE = GEAR_PIL_UART_BAUDRATE_115200;
    GEAR_PIL_UART_ENABLE = GEAR_PIL_UART_ENABLE_ON;
    GEAR_PIL_UART_ERRORSRC = GEAR_PIL_UART_ERRORSRC_OVERRUN;
    GEAR_PIL_UART_EVENTS_RXDRDY = 0u;
    GEAR_PIL_UART_EVENTS_ERROR = 0u;
    GEAR_PIL_UART_INTENSET = GEAR_PIL_UART_INT_RXDRDY | GEAR_PIL_UART_INT_ERROR;
    GEAR_PIL_UART_TASKS_STARTRX = 1u;
    GEAR_PIL_UART_TASKS_STARTTX = 1u;
    return true;
}
static inline bool gear_pil_uart_take_overrun(void)
{
    bool lost = false;
    if (GEAR_PIL_UART_EVENTS_ERROR != 0u) {
        GEAR_PIL_UART_EVENTS_ERROR = 0u;
        lost = (GEAR_PIL_UART_ERRORSRC & GEAR_PIL_UART_ERRORSRC_OVERRUN) != 0u;
        GEAR_PIL_UART_ERRORSRC = GEAR_PIL_UART_ERRORSRC_OVERRUN;
    }
    return lost;
}
static inline bool gear_pil_uart_read(uint8_t *b)
{
    if (GEAR_PIL_UART_EVENTS_RXDRDY == 0u) {
        return false;
    }
    GEAR_PIL_UART_EVENTS_RXDRDY = 0u;
    *b = (uint8_t)GEAR_PIL_UART_RXD;
    return true;
}
static inline bool gear_pil_uart_write(uint8_t b, uint32_t loops)
{
    GEAR_PIL_UART_EVENTS_TXDRDY = 0u;
    GEAR_PIL_UART_TXD = b;
    return gear_reg_wait(&GEAR_PIL_UART_EVENTS_TXDRDY, 1u, 1u, loops);
}
#else
#error "the PIL images have a UART driver for mps2-an386 and microbit only"
#endif

#endif /* GEAR_PIL_UART_H */
