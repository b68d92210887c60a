/* bxCAN driver, see gear_bxcan.h for the contract and the RM0090 sections followed. */
#include "gear_bxcan.h"

#include "gear_board.h"
#include "gear_stm32_regs.h"

#define CAN CAN1_BASE

static volatile gear_bxcan_frame_t rx_ring[GEAR_BXCAN_RX_RING];
static volatile uint32_t rx_head; /* written by the ISR only */
static volatile uint32_t rx_tail; /* written by the main loop only */
static volatile gear_bxcan_counters_t counters;
static volatile uint32_t esr_flags; /* EWGF | EPVF | BOFF as last seen by the ISR */

/* 16-bit filter format (RM0090 32.7.4 Figure 342): STID[10:0] in bits 15..5, RTR bit 4 = 0 and
 * IDE bit 3 = 0, so only standard data frames match. */
static uint32_t filter16(uint16_t id) { return ((uint32_t)id & 0x7FFu) << CAN_FILTER16_STID_SHIFT; }

int gear_bxcan_init(const gear_bxcan_cfg_t *cfg)
{
    gear_bxcan_timing_t t;
    if ((cfg == 0) || (cfg->rx_id_count == 0u) || (cfg->rx_id_count > GEAR_BXCAN_RX_IDS_MAX)) {
        return -GEAR_BXCAN_EINVAL;
    }
    for (uint32_t i = 0u; i < cfg->rx_id_count; i++) {
        if (cfg->rx_ids[i] > 0x7FFu) {
            return -GEAR_BXCAN_EINVAL;
        }
    }
    if (gear_bxcan_compute_timing(cfg->pclk_hz, cfg->bitrate, cfg->sample_permille, cfg->min_tolerance_ppm, &t) !=
        0) {
        return -GEAR_BXCAN_EINVAL;
    }
    const uint32_t loops = GEAR_WAIT_LOOPS(GEAR_BXCAN_MODE_WAIT_US, cfg->core_hz);

    /* 32.9.2 CAN_MCR RESET: back to the reset state (sleep mode), so that a retry starts clean. */
    CAN_MCR(CAN) = CAN_MCR_RESET;
    if (!gear_reg_wait(&CAN_MSR(CAN), CAN_MSR_SLAK, CAN_MSR_SLAK, loops)) {
        return -GEAR_BXCAN_ETIMEOUT;
    }
    /* 32.4.1: leave sleep mode, request initialization mode. */
    CAN_MCR(CAN) = (CAN_MCR(CAN) & ~CAN_MCR_SLEEP) | CAN_MCR_INRQ;
    if (!gear_reg_wait(&CAN_MSR(CAN), CAN_MSR_INAK | CAN_MSR_SLAK, CAN_MSR_INAK, loops)) {
        return -GEAR_BXCAN_ETIMEOUT;
    }
    /* Automatic bus-off recovery, transmit in request order; automatic retransmission stays on;
     * RFLM stays 0 (see the header: the FIFO keeps the newest frame). */
    CAN_MCR(CAN) = CAN_MCR_INRQ | CAN_MCR_ABOM | CAN_MCR_TXFP;
    uint32_t btr = ((uint32_t)t.sjw << CAN_BTR_SJW_SHIFT) | ((uint32_t)t.ts2 << CAN_BTR_TS2_SHIFT) |
                   ((uint32_t)t.ts1 << CAN_BTR_TS1_SHIFT) | ((uint32_t)t.brp << CAN_BTR_BRP_SHIFT);
    if (cfg->loopback) {
        btr |= CAN_BTR_LBKM | CAN_BTR_SILM;
    }
    CAN_BTR(CAN) = btr;

    /* 32.7.4: filter bank 0, identifier list mode, dual 16-bit scale, FIFO0; unused slots repeat
     * the first ID so no extra identifier passes. */
    uint16_t ids[GEAR_BXCAN_RX_IDS_MAX];
    for (uint32_t i = 0u; i < GEAR_BXCAN_RX_IDS_MAX; i++) {
        ids[i] = (i < cfg->rx_id_count) ? cfg->rx_ids[i] : cfg->rx_ids[0];
    }
    CAN_FMR(CAN) |= CAN_FMR_FINIT;
    CAN_FA1R(CAN) &= ~CAN_FILTER_BANK0;
    CAN_FM1R(CAN) |= CAN_FILTER_BANK0;   /* list mode */
    CAN_FS1R(CAN) &= ~CAN_FILTER_BANK0;  /* 16-bit scale */
    CAN_FFA1R(CAN) &= ~CAN_FILTER_BANK0; /* FIFO0 */
    CAN_FR1(CAN, 0u) = filter16(ids[0]) | (filter16(ids[1]) << 16);
    CAN_FR2(CAN, 0u) = filter16(ids[2]) | (filter16(ids[3]) << 16);
    CAN_FA1R(CAN) |= CAN_FILTER_BANK0;
    CAN_FMR(CAN) &= ~CAN_FMR_FINIT;

    rx_head = 0u;
    rx_tail = 0u;
    esr_flags = 0u;
    CAN_ESR(CAN) = CAN_ESR_LEC_SOFTWARE << CAN_ESR_LEC_SHIFT; /* so the first hardware code is seen */
    /* 32.8: FIFO0 message pending and overrun; the error status changes by kind (ERRIE gates them). */
    CAN_IER(CAN) = CAN_IER_FMPIE0 | CAN_IER_FOVIE0 | CAN_IER_EWGIE | CAN_IER_EPVIE | CAN_IER_BOFIE | CAN_IER_LECIE |
                   CAN_IER_ERRIE;

    /* 32.4.2: normal mode once 11 recessive bits were seen. */
    CAN_MCR(CAN) &= ~CAN_MCR_INRQ;
    if (!gear_reg_wait(&CAN_MSR(CAN), CAN_MSR_INAK, 0u, loops)) {
        return -GEAR_BXCAN_ETIMEOUT;
    }
    return 0;
}

int gear_bxcan_send(const gear_bxcan_frame_t *frame)
{
    if ((frame == 0) || (frame->dlc > 8u) || (frame->id > 0x7FFu)) {
        return -GEAR_BXCAN_EINVAL;
    }
    uint32_t tsr = CAN_TSR(CAN);
    if ((tsr & CAN_TSR_TME_MASK) == 0u) {
        counters.tx_busy++;
        return -GEAR_BXCAN_EBUSY;
    }
    /* 32.9.2 CAN_TSR CODE[1:0]: the number of the next empty mailbox. */
    uint32_t m = (tsr & CAN_TSR_CODE_MASK) >> CAN_TSR_CODE_SHIFT;
    const uint8_t *d = frame->data;
    /* Explicit little-endian byte order into the data registers (32.9.3 CAN_TDLxR/TDHxR). */
    CAN_TDLR(CAN, m) = (uint32_t)d[0] | ((uint32_t)d[1] << 8) | ((uint32_t)d[2] << 16) | ((uint32_t)d[3] << 24);
    CAN_TDHR(CAN, m) = (uint32_t)d[4] | ((uint32_t)d[5] << 8) | ((uint32_t)d[6] << 16) | ((uint32_t)d[7] << 24);
    CAN_TDTR(CAN, m) = frame->dlc & CAN_TDTR_DLC_MASK;
    CAN_TIR(CAN, m) = (frame->id << CAN_TIR_STID_SHIFT) | CAN_TIR_TXRQ;
    counters.tx_frames++;
    return 0;
}

bool gear_bxcan_receive(gear_bxcan_frame_t *frame)
{
    uint32_t tail = rx_tail;
    if (tail == rx_head) {
        return false;
    }
    const volatile gear_bxcan_frame_t *src = &rx_ring[tail % GEAR_BXCAN_RX_RING];
    frame->id = src->id;
    frame->dlc = src->dlc;
    for (uint32_t i = 0u; i < 8u; i++) {
        frame->data[i] = src->data[i];
    }
    rx_tail = tail + 1u;
    return true;
}

/* 32.9.2 CAN_ESR after an ERRI: the flags that turned on since the last look, and a new LEC. */
static void count_errors(void)
{
    const uint32_t esr = CAN_ESR(CAN);
    const uint32_t flags = esr & (CAN_ESR_EWGF | CAN_ESR_EPVF | CAN_ESR_BOFF);
    const uint32_t rose = flags & ~esr_flags;
    esr_flags = flags;
    counters.error_warning += ((rose & CAN_ESR_EWGF) != 0u) ? 1u : 0u;
    counters.error_passive += ((rose & CAN_ESR_EPVF) != 0u) ? 1u : 0u;
    counters.bus_off += ((rose & CAN_ESR_BOFF) != 0u) ? 1u : 0u;
    const uint32_t lec = (esr & CAN_ESR_LEC_MASK) >> CAN_ESR_LEC_SHIFT;
    if ((lec != 0u) && (lec != CAN_ESR_LEC_SOFTWARE)) {
        counters.lec_events++;
        counters.last_error_code = (uint8_t)lec;
        CAN_ESR(CAN) = CAN_ESR_LEC_SOFTWARE << CAN_ESR_LEC_SHIFT; /* the next hardware code is new */
    }
}

void gear_bxcan_isr(void)
{
    /* 32.7.6: read the output mailbox of FIFO0, then release it (RFOM0) until FMP0 = 0. */
    while ((CAN_RF0R(CAN) & CAN_RF0R_FMP0_MASK) != 0u) {
        uint32_t rir = CAN_RI0R(CAN);
        uint32_t rdtr = CAN_RDT0R(CAN);
        uint32_t lo = CAN_RDL0R(CAN);
        uint32_t hi = CAN_RDH0R(CAN);
        CAN_RF0R(CAN) = CAN_RF0R_RFOM0;
        uint32_t head = rx_head;
        if (((rir & (CAN_RIR_IDE | CAN_RIR_RTR)) != 0u) || ((head - rx_tail) >= GEAR_BXCAN_RX_RING)) {
            counters.rx_dropped++; /* the ring is full: the newest frame is the one lost */
            continue;
        }
        volatile gear_bxcan_frame_t *dst = &rx_ring[head % GEAR_BXCAN_RX_RING];
        dst->id = rir >> CAN_RIR_STID_SHIFT;
        dst->dlc = (uint8_t)(rdtr & CAN_RDTR_DLC_MASK);
        for (uint32_t i = 0u; i < 4u; i++) {
            dst->data[i] = (uint8_t)(lo >> (8u * i));
            dst->data[4u + i] = (uint8_t)(hi >> (8u * i));
        }
        rx_head = head + 1u;
        counters.rx_frames++;
    }
    if ((CAN_RF0R(CAN) & CAN_RF0R_FOVR0) != 0u) {
        CAN_RF0R(CAN) = CAN_RF0R_FOVR0; /* rc_w1; the hardware kept the newest frame (RFLM = 0) */
        counters.rx_dropped++;
    }
    if ((CAN_MSR(CAN) & CAN_MSR_ERRI) != 0u) {
        CAN_MSR(CAN) = CAN_MSR_ERRI; /* rc_w1 */
        count_errors();
    }
}

void gear_bxcan_counters(gear_bxcan_counters_t *out)
{
    gear_irq_disable();
    count_errors(); /* a flag that fell without an interrupt is seen here, so its next rise counts */
    out->rx_frames = counters.rx_frames;
    out->rx_dropped = counters.rx_dropped;
    out->tx_frames = counters.tx_frames;
    out->tx_busy = counters.tx_busy;
    out->error_warning = counters.error_warning;
    out->error_passive = counters.error_passive;
    out->bus_off = counters.bus_off;
    out->lec_events = counters.lec_events;
    out->last_error_code = counters.last_error_code;
    gear_irq_enable();
}
