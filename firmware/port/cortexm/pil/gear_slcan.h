/* SLCAN (Lawicel CANUSB ASCII protocol) over a UART: the CAN driver of the processor-in-the-loop
 * (PIL) images. It implements the bxCAN driver's interface (gear_bxcan.h: init, send, receive, isr,
 * counters), so the application main and everything above it are the same code as on the STM32.
 *
 * The link: the board's UART carries SLCAN lines, each ended by CR (an LF is ignored):
 *   tIIILDD..   a classic data frame: 3 hex digits of standard ID, the DLC (0..8), 2*DLC hex digits
 *               of data (upper or lower case). Received: answered "z\r" and, when its ID passes the
 *               software filter (cfg->rx_ids), handed to gear_bxcan_receive(); sent: the same form.
 *   O, L, C     open / listen-only / close the channel: answered "\r". C also ends a PIL run
 *               (gear_slcan_closed(): the image reports its figures and exits).
 *   S0..S8, sxxyy, Zn, Xn, Mxxxxxxxx, mxxxxxxxx  bit rate, timing, time stamps, auto-poll,
 *               acceptance code/mask: answered "\r" and ignored (the link has no bit timing).
 *   V, v, N     version "V1013\r", "vGEAR\r", serial number "NGEAR\r".
 *   F           status flags "Fxx\r": bit 3 (0x08) data overrun since the last F (cleared by F).
 * Anything else is a malformed line: answered BEL ("\a"), counted (malformed) and otherwise ignored:
 * a wrong length for the DLC, a non-hex digit, DLC > 8, an extended or remote frame (T, r, R: the
 * contract is classic CAN with standard data frames only), an unknown command, and a line longer
 * than GEAR_SLCAN_LINE_MAX (counted as too_long; its bytes are skipped up to the next CR).
 *
 * Reception: the UART's RX interrupt (gear_bxcan_isr) moves each byte into a ring of
 * GEAR_SLCAN_RX_RING bytes (single producer = ISR, single consumer = main loop). Lost bytes: a
 * hardware receive overrun (the UART's RXOR flag: a byte came before the previous one was read) is
 * counted in uart_overruns, a full ring drops the incoming byte (ring_drops); either way the line
 * being received is incomplete, so the next CR ends it as a lost line (lost_lines, no reply) instead
 * of parsing what is left of it. All three sum into the driver's rx_dropped, which the application
 * reports in the status frame (page 5). Every count only increases; the link survives each case.
 * Transmission: polled, byte by byte, at most GEAR_SLCAN_TX_WAIT_LOOPS polls per byte; a UART that
 * does not take a byte in time loses the rest of the frame (tx_busy, -GEAR_BXCAN_EBUSY).
 * Every function is O(1) or bounded by the ring and line sizes. */
#ifndef GEAR_SLCAN_H
#define GEAR_SLCAN_H

#include <stdbool.h>
#include <stdint.h>

#include "gear_bxcan.h"

#ifndef GEAR_SLCAN_RX_RING
#define GEAR_SLCAN_RX_RING 256u /* > 5 lines of 22 bytes: a sample's frames and a tick */
#endif
#if (GEAR_SLCAN_RX_RING < 32u) || (GEAR_SLCAN_RX_RING > 4096u) || ((GEAR_SLCAN_RX_RING & (GEAR_SLCAN_RX_RING - 1u)) != 0u)
#error "GEAR_SLCAN_RX_RING must be a power of two in [32, 4096]"
#endif
/* The longest line: "tIIIL" + 16 hex digits + CR = 22 bytes; longer ones are malformed. */
#define GEAR_SLCAN_LINE_MAX 30u
#ifndef GEAR_SLCAN_UART_BAUD
#define GEAR_SLCAN_UART_BAUD 115200u /* the divisor only: QEMU's UART models move bytes at once */
#endif
#define GEAR_SLCAN_TX_WAIT_LOOPS 100000u

typedef struct {
    uint32_t lines;         /* lines ended by CR (all kinds) */
    uint32_t frames;        /* well-formed 't' lines */
    uint32_t filtered;      /* of those, IDs not in cfg->rx_ids (answered, not delivered) */
    uint32_t commands;      /* well-formed command lines */
    uint32_t malformed;     /* lines answered BEL (see the file comment) */
    uint32_t too_long;      /* of those, longer than GEAR_SLCAN_LINE_MAX */
    uint32_t uart_overruns; /* RXOR events of the UART */
    uint32_t ring_drops;    /* bytes dropped: the RX ring was full */
    uint32_t lost_lines;    /* lines cut by an overrun or a ring drop (discarded, no reply) */
    uint32_t rx_bytes;      /* bytes taken from the UART */
    uint32_t tx_bytes;      /* bytes handed to the UART */
} gear_slcan_counters_t;

/* Pure: parses one SLCAN frame line without its CR ("t7F08..."); true with *out filled for a
 * well-formed classic standard data frame, false otherwise (out untouched). */
bool gear_slcan_parse_frame(const char *line, uint32_t len, gear_bxcan_frame_t *out);
/* Pure: writes the frame's line with its CR into buf (at least GEAR_SLCAN_LINE_MAX bytes); returns its
 * length, 0 when the frame is invalid (id > 0x7FF, dlc > 8). */
uint32_t gear_slcan_format_frame(const gear_bxcan_frame_t *frame, char *buf);

/* Whether a byte is waiting in the RX ring (the main loop sleeps while none is). */
bool gear_slcan_rx_pending(void);
/* Whether the host closed the channel ("C"). */
bool gear_slcan_closed(void);
/* Bytes taken from the UART so far (the host's activity). */
uint32_t gear_slcan_rx_bytes(void);
/* A consistent copy of the SLCAN counters. */
void gear_slcan_counters(gear_slcan_counters_t *out);

#endif /* GEAR_SLCAN_H */
