/* bxCAN driver (STM32F4 CAN1, STM32F0 CAN): classic CAN, standard IDs only.
 *
 * Followed: RM0090 32.4 (operating modes: initialization, normal, sleep), 32.7.4 (identifier
 * filtering: 16-bit identifier list mode), 32.7.5 (transmission with the three TX mailboxes),
 * 32.7.6 (reception in FIFO0), 32.7.7 (bit timing), 32.8 (interrupts), 32.9 (registers).
 * RM0091 chapter 29 describes the same peripheral on STM32F0.
 *
 * Reception: the RX FIFO0 interrupt copies each frame into a ring of GEAR_BXCAN_RX_RING frames
 * (single producer = ISR, single consumer = main loop, no lock needed on a single core with
 * aligned word stores). What is lost, and which frame:
 *   - the hardware FIFO (3 frames) is used with RFLM = 0 (its reset value, kept on purpose: the
 *     newest data wins): on a FIFO overrun the incoming frame overwrites the last one stored, i.e.
 *     the hardware keeps the newest frame and loses the one before it (FOVR0, counted);
 *   - the ring, when full, drops the incoming (newest) frame: the ISR cannot move the consumer's
 *     index (counted in rx_dropped as well). The ring is emptied every tick, so it only fills when
 *     more than GEAR_BXCAN_RX_RING filtered frames arrive within one period.
 * Transmission: gear_bxcan_send() puts a frame into a free mailbox and returns at once;
 * TXFP = 1 keeps the mailboxes in request order, so the torque frame queued first goes first.
 * Filters: only standard data frames with the IDs in cfg->rx_ids reach FIFO0; the bxCAN
 * hardware drops everything else without CPU load.
 * Errors (RM0090 32.8, CAN_ESR): entries into error warning (EWGF) and error passive (EPVF),
 * bus-off (BOFF) and every hardware update of the last error code (LEC) raise the status-change
 * interrupt and are counted by kind; recovery from bus-off is automatic (ABOM = 1).
 * Every function is O(1) (bounded loops only) and never blocks beyond the bounded waits of init. */
#ifndef GEAR_BXCAN_H
#define GEAR_BXCAN_H

#include <stdbool.h>
#include <stdint.h>

#ifndef GEAR_BXCAN_RX_RING
#define GEAR_BXCAN_RX_RING 8u
#endif
#if (GEAR_BXCAN_RX_RING < 2u) || (GEAR_BXCAN_RX_RING > 64u) || ((GEAR_BXCAN_RX_RING & (GEAR_BXCAN_RX_RING - 1u)) != 0u)
#error "GEAR_BXCAN_RX_RING must be a power of two in [2, 64]"
#endif
/* Up to 4 IDs: one filter bank in 16-bit list mode (RM0090 32.7.4, Figure 342). */
#define GEAR_BXCAN_RX_IDS_MAX 4u
/* Bound of each initialization-mode handshake (INAK, SLAK; RM0090 32.4.1). Leaving initialization
 * needs 11 recessive bits (22 us at 500 kbit/s): a bus held dominant or an unpowered transceiver
 * never gives them, and the wait ends. */
#define GEAR_BXCAN_MODE_WAIT_US 5000u

#define GEAR_BXCAN_EINVAL 1   /* bad configuration (no bit timing for this clock, bad ID) */
#define GEAR_BXCAN_ETIMEOUT 2 /* the peripheral did not acknowledge a mode change */
#define GEAR_BXCAN_EBUSY 3    /* all three TX mailboxes are full */

typedef struct {
    uint32_t id; /* 11-bit standard identifier */
    uint8_t dlc; /* 0..8 */
    uint8_t data[8];
} gear_bxcan_frame_t;

typedef struct {
    uint32_t pclk_hz;           /* the APB clock feeding bxCAN */
    uint32_t core_hz;           /* the core clock (bounds the handshake waits) */
    uint32_t bitrate;           /* bit/s, e.g. 500000 */
    uint32_t sample_permille;   /* wanted sample point, e.g. 875 (CiA 301 recommendation) */
    uint32_t min_tolerance_ppm; /* the clock tolerance the timing must allow (gear_bxcan_tolerance_ppm) */
    uint16_t rx_ids[GEAR_BXCAN_RX_IDS_MAX];
    uint8_t rx_id_count; /* 1..4 */
    bool loopback;       /* LBKM + SILM: self-test without a bus (RM0090 32.5.3) */
} gear_bxcan_cfg_t;

/* CAN_BTR fields (RM0090 32.9.2 CAN_BTR): tq = (brp + 1) / pclk; bit = (1 + ts1 + 1 + ts2 + 1) tq. */
typedef struct {
    uint16_t brp; /* register value, prescaler - 1 */
    uint8_t ts1;  /* register value, segment 1 length - 1 (1..16 tq) */
    uint8_t ts2;  /* register value, segment 2 length - 1 (1..8 tq) */
    uint8_t sjw;  /* register value, resynchronisation jump width - 1 (SJW 1..4 tq) */
} gear_bxcan_timing_t;

typedef struct {
    uint32_t rx_frames;     /* frames accepted into the ring */
    uint32_t rx_dropped;    /* ring full or FIFO0 overrun */
    uint32_t tx_frames;     /* frames handed to a mailbox */
    uint32_t tx_busy;       /* send refused: no free mailbox */
    uint32_t error_warning; /* entries into error warning (TEC or REC >= 96) */
    uint32_t error_passive; /* entries into error passive (TEC or REC >= 128) */
    uint32_t bus_off;       /* bus-off events (recovery is automatic, ABOM = 1) */
    uint32_t lec_events;    /* last-error-code updates by the hardware (stuff, form, ack, bit, CRC) */
    uint8_t last_error_code; /* the last LEC the hardware wrote, 1..6 (0: none yet) */
} gear_bxcan_counters_t;

/* Pure: the bit timing for pclk_hz and bitrate whose oscillator tolerance is at least
 * min_tolerance_ppm, with the sample point closest to sample_permille (ties: more time quanta),
 * using 8..25 time quanta, an exact integer prescaler (1..1024), phase segment 2 of at least 2 tq
 * and the widest resynchronisation jump SJW = min(4, phase segment 2). Returns 0, or
 * -GEAR_BXCAN_EINVAL when no such timing exists (out untouched). 500 kbit/s, 875 permille:
 * 42 MHz (STM32F405 APB1) with 3000 ppm -> prescaler 6, 14 tq = 1 + 11 + 2, sample point 85.7 %;
 * with 10000 ppm (HSI) -> prescaler 6, 14 tq = 1 + 9 + 4, 71.4 %, tolerance 11200 ppm. 48 MHz
 * (STM32F072) with 3000 ppm -> prescaler 6, 16 tq = 1 + 13 + 2, 87.5 %; with 10000 ppm -> prescaler
 * 6, 16 tq = 1 + 10 + 5, 68.75 %. No floating point. */
int gear_bxcan_compute_timing(uint32_t pclk_hz, uint32_t bitrate, uint32_t sample_permille,
                              uint32_t min_tolerance_ppm, gear_bxcan_timing_t *out);

/* Pure: the largest deviation of each node's clock from nominal that the timing tolerates, in ppm
 * (Bosch CAN 2.0 / ISO 11898-1 conditions: df <= SJW / (20 NBT) and df <= min(TS1, TS2) /
 * (2 (13 NBT - TS2)), segment lengths in tq). 0 for a NULL timing. */
uint32_t gear_bxcan_tolerance_ppm(const gear_bxcan_timing_t *t);

/* The peripheral side (STM32 images only). Master-resets the peripheral (a retry starts from its
 * reset state), enters initialization mode, programs bit timing, the filter bank and the
 * interrupts, then normal mode. The caller has enabled the peripheral clock and set the pins.
 * Returns 0 or a negative code; on -GEAR_BXCAN_ETIMEOUT the peripheral is left in initialization
 * mode (off the bus). Bounded: at most 3 handshakes of GEAR_BXCAN_MODE_WAIT_US. */
int gear_bxcan_init(const gear_bxcan_cfg_t *cfg);
/* Queues one frame; 0, -GEAR_BXCAN_EINVAL (dlc > 8, id > 0x7FF) or -GEAR_BXCAN_EBUSY. */
int gear_bxcan_send(const gear_bxcan_frame_t *frame);
/* Main-loop side: takes the oldest received frame; false when none. */
bool gear_bxcan_receive(gear_bxcan_frame_t *frame);
/* Interrupt side: call from the CAN RX0 and SCE vectors. */
void gear_bxcan_isr(void);
/* A consistent copy of the counters. */
void gear_bxcan_counters(gear_bxcan_counters_t *out);

#endif /* GEAR_BXCAN_H */
