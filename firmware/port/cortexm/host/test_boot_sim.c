/*
 * The register-level start-up code of the STM32 images (gear_boot.c, gear_clock*.c, gear_bxcan.c,
 * gear_iwdg.c), compiled for the host with GEAR_HOST_SIM: every register access goes to a simulated
 * register file, and every bounded wait lets a small model of the hardware react (an HSE that
 * starts or not, a PLL that locks, a bxCAN that leaves initialization mode only when the bus is
 * recessive). QEMU has no model of RCC or bxCAN, so this is where the init state machine is
 * checked: the watchdog is the first register touched, the HSE fallback to the HSI with the bit
 * timing recomputed, HSEBYP only written while the HSE is off, the bounded CAN retry, and the
 * error counting by kind of the interrupt handler.
 *
 * Built twice (CMakeLists.txt next to it): GEAR_BOARD_STM32F405 and GEAR_BOARD_STM32F072.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "gear_board.h"
#include "gear_boot.h"
#include "gear_bxcan.h"
#include "gear_check.h"
#include "gear_clock.h"
#include "gear_iwdg.h"
#include "gear_sim_regs.h"
#include "gear_stm32_regs.h"

/* ------------------------------------------------------------------ the hardware model */

/* on the simulated register file (gear_sim_regs.h) */
static struct {
    int hse_works;
    int pll_works;
    int can_enter_init;   /* INRQ -> INAK */
    int can_leave_after;  /* INAK clears on leaving init only from this gear_bxcan_init call on (0: never) */
    int can_inits;        /* gear_bxcan_init calls seen (MCR RESET writes) */
    unsigned hse_polls;   /* polls of HSERDY before it sets */
} sim;

volatile uint32_t *gear_sim_reg(uintptr_t addr) { return gear_sim_regs_access(addr); }

static void sim_reset(int hse_works, int pll_works, int can_enter_init, int can_leave_after)
{
    memset(&sim, 0, sizeof sim);
    gear_sim_regs_reset();
    sim.hse_works = hse_works;
    sim.pll_works = pll_works;
    sim.can_enter_init = can_enter_init;
    sim.can_leave_after = can_leave_after;
    /* reset values: HSI on and ready (RCC_CR = 0x83), bxCAN asleep (MCR = 0x10002, MSR = 0xC02) */
    *gear_sim_reg(RCC_BASE + 0x00u) = RCC_CR_HSION | RCC_CR_HSIRDY | (0x10u << 3);
    *gear_sim_reg(CAN1_BASE + 0x000u) = 0x00010002u;
    *gear_sim_reg(CAN1_BASE + 0x004u) = 0x00000C02u;
    gear_sim_regs_clear_log();
}

/* The hardware reacts to what software wrote, once per poll of a bounded wait. */
void gear_sim_poll(volatile uint32_t *reg)
{
    (void)reg;
    volatile uint32_t *cr = gear_sim_regs_cell(RCC_BASE + 0x00u);
    if ((*cr & RCC_CR_HSEON) != 0u && sim.hse_works) {
        if (++sim.hse_polls > 3u) {
            *cr |= RCC_CR_HSERDY;
        }
    } else {
        *cr &= ~RCC_CR_HSERDY;
    }
    if ((*cr & RCC_CR_HSION) != 0u) {
        *cr |= RCC_CR_HSIRDY;
    }
    if ((*cr & RCC_CR_PLLON) != 0u && sim.pll_works) {
        *cr |= RCC_CR_PLLRDY;
    }
#if defined(GEAR_BOARD_STM32F405)
    volatile uint32_t *cfgr = gear_sim_regs_cell(RCC_BASE + 0x08u);
#else
    volatile uint32_t *cfgr = gear_sim_regs_cell(RCC_BASE + 0x04u);
#endif
    if ((*cr & RCC_CR_PLLRDY) != 0u) {
        *cfgr = (*cfgr & ~RCC_CFGR_SWS_MASK) | ((*cfgr & RCC_CFGR_SW_MASK) << 2);
    }
    (*gear_sim_regs_cell(IWDG_BASE + 0x0Cu)) = 0u; /* PVU/RVU done */
    volatile uint32_t *mcr = gear_sim_regs_cell(CAN1_BASE + 0x000u);
    volatile uint32_t *msr = gear_sim_regs_cell(CAN1_BASE + 0x004u);
    if ((*mcr & CAN_MCR_RESET) != 0u) {
        sim.can_inits++;
        *mcr = 0x00010002u; /* RESET self-clears, SLEEP set */
        *msr = (*msr & ~CAN_MSR_INAK) | CAN_MSR_SLAK;
    }
    if ((*mcr & CAN_MCR_SLEEP) != 0u) {
        *msr |= CAN_MSR_SLAK;
    } else {
        *msr &= ~CAN_MSR_SLAK;
    }
    if ((*mcr & CAN_MCR_INRQ) != 0u) {
        if (sim.can_enter_init) {
            *msr |= CAN_MSR_INAK;
        }
    } else if (sim.can_leave_after != 0 && sim.can_inits >= sim.can_leave_after) {
        *msr &= ~CAN_MSR_INAK; /* 11 recessive bits seen */
    }
}

__attribute__((noreturn)) void gear_system_reset(void) { abort(); }

/* ------------------------------------------------------------------ helpers */

static uint32_t reg(uintptr_t addr) { return (*gear_sim_regs_cell(addr)); }

static unsigned first_access(uintptr_t lo, uintptr_t hi)
{
    const gear_sim_access_t *log = NULL;
    const unsigned n = gear_sim_regs_log(&log);
    for (unsigned i = 0; i < n; i++) {
        if (log[i].addr >= lo && log[i].addr < hi) {
            return i;
        }
    }
    return GEAR_SIM_LOG;
}

/* Whether any logged value of the register at addr had a bit of mask set (or has it now). */
static int ever_set(uintptr_t addr, uint32_t mask)
{
    const gear_sim_access_t *log = NULL;
    const unsigned n = gear_sim_regs_log(&log);
    for (unsigned i = 0; i < n; i++) {
        if (log[i].addr == addr && (log[i].before & mask) != 0u) {
            return 1;
        }
    }
    return (reg(addr) & mask) != 0u;
}

/* HSEBYP may change only while HSEON is 0 (RM0090 7.3.1, RM0091 7.4.1): checked on every pair of
 * consecutive RCC_CR values the log saw. */
static int hsebyp_rule_kept(void)
{
    int have = 0;
    uint32_t prev = 0u;
    const gear_sim_access_t *log = NULL;
    const unsigned n = gear_sim_regs_log(&log);
    for (unsigned i = 0; i < n; i++) {
        if (log[i].addr != RCC_BASE + 0x00u) {
            continue;
        }
        const uint32_t v = log[i].before;
        if (have && ((v ^ prev) & RCC_CR_HSEBYP) != 0u && (((v | prev) & RCC_CR_HSEON) != 0u)) {
            return 0;
        }
        prev = v;
        have = 1;
    }
    return 1;
}

static const uint16_t IDS[2] = {0x020u, 0x030u};

static void expect_timing(gear_clock_source_t src)
{
    gear_bxcan_timing_t t;
    const uint32_t tol = (src == GEAR_CLOCK_HSI) ? GEAR_BOOT_HSI_TOLERANCE_PPM : GEAR_BOOT_HSE_TOLERANCE_PPM;
    CHECK_EQ_INT(gear_bxcan_compute_timing(GEAR_BOARD_CAN_PCLK_HZ, 500000u, 875u, tol, &t), 0);
    const uint32_t btr = reg(CAN1_BASE + 0x01Cu);
    CHECK_EQ_INT((btr >> CAN_BTR_BRP_SHIFT) & 0x3FFu, t.brp);
    CHECK_EQ_INT((btr >> CAN_BTR_TS1_SHIFT) & 0xFu, t.ts1);
    CHECK_EQ_INT((btr >> CAN_BTR_TS2_SHIFT) & 0x7u, t.ts2);
    CHECK_EQ_INT((btr >> CAN_BTR_SJW_SHIFT) & 0x3u, t.sjw);
    CHECK(gear_bxcan_tolerance_ppm(&t) >= tol);
    CHECK_EQ_INT(btr & (CAN_BTR_LBKM | CAN_BTR_SILM), 0);
}

static void expect_pll(int from_hsi)
{
#if defined(GEAR_BOARD_STM32F405)
    const uint32_t pll = reg(RCC_BASE + 0x04u);
    CHECK_EQ_INT((pll >> RCC_PLLCFGR_PLLM_SHIFT) & 0x3Fu, from_hsi ? 8 : 4); /* 2 MHz VCO input */
    CHECK_EQ_INT((pll >> RCC_PLLCFGR_PLLN_SHIFT) & 0x1FFu, 168);
    CHECK_EQ_INT((pll >> RCC_PLLCFGR_PLLP_SHIFT) & 0x3u, 0);
    CHECK_EQ_INT((pll >> RCC_PLLCFGR_PLLQ_SHIFT) & 0xFu, 7);
    CHECK_EQ_INT((pll & RCC_PLLCFGR_PLLSRC_HSE) != 0u, !from_hsi);
    CHECK_EQ_INT(reg(FLASH_BASE_R) & FLASH_ACR_LATENCY_MASK, 5);
    CHECK_EQ_INT(reg(RCC_BASE + 0x08u) & RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL);
#else
    const uint32_t cfgr = reg(RCC_BASE + 0x04u);
    CHECK_EQ_INT(cfgr & RCC_CFGR_PLLSRC_MASK, from_hsi ? RCC_CFGR_PLLSRC_HSI_DIV2 : RCC_CFGR_PLLSRC_HSE_PREDIV);
    CHECK_EQ_INT((cfgr & RCC_CFGR_PLLMUL_MASK) >> RCC_CFGR_PLLMUL_SHIFT, from_hsi ? 12 - 2 : 6 - 2);
    CHECK_EQ_INT(reg(FLASH_BASE_R) & FLASH_ACR_LATENCY_MASK, 1);
    CHECK_EQ_INT(cfgr & RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL);
#endif
}

/* ------------------------------------------------------------------ the cases */

static void test_watchdog_first_and_board_clock(void)
{
    sim_reset(1, 1, 1, 1);
    gear_boot_t b;
    CHECK_EQ_INT(gear_boot(&b, IDS, 2u), 0);
    /* the independent watchdog is the first register touched, before any step that can block */
    CHECK_EQ_INT(first_access(IWDG_BASE, IWDG_BASE + 0x10u), 0);
    CHECK(first_access(RCC_BASE, RCC_BASE + 0x400u) > first_access(IWDG_BASE, IWDG_BASE + 0x10u));
    CHECK_EQ_INT(reg(IWDG_BASE + 0x00u), IWDG_KEY_RELOAD);
    const uint32_t want_rlr = (uint32_t)((uint64_t)GEAR_BOARD_LSI_HZ * GEAR_IWDG_TIMEOUT_MS / (1000u * 4u));
    CHECK_EQ_INT(reg(IWDG_BASE + 0x04u), 0);
    CHECK_EQ_INT(reg(IWDG_BASE + 0x08u), want_rlr);
    CHECK_EQ_INT(b.clock.source, GEAR_BOARD_CLOCK);
    CHECK_EQ_INT(b.clock.fallback, 0);
    CHECK_EQ_INT(b.clock.core_hz, GEAR_BOARD_CORE_HZ);
    CHECK_EQ_INT(b.can_tries, 1);
    CHECK_EQ_INT((reg(RCC_BASE) & RCC_CR_HSEBYP) != 0u, GEAR_BOARD_CLOCK == GEAR_CLOCK_HSE_BYPASS);
    CHECK(hsebyp_rule_kept());
    expect_pll(0);
    expect_timing(GEAR_CLOCK_HSE_CRYSTAL);
    /* every error event kind is enabled, with the FIFO0 interrupts */
    const uint32_t ier = reg(CAN1_BASE + 0x014u);
    CHECK_EQ_INT(ier, CAN_IER_FMPIE0 | CAN_IER_FOVIE0 | CAN_IER_EWGIE | CAN_IER_EPVIE | CAN_IER_BOFIE |
                          CAN_IER_LECIE | CAN_IER_ERRIE);
    CHECK_EQ_INT(reg(CAN1_BASE) & CAN_MCR_RFLM, 0); /* the FIFO keeps the newest frame */
    CHECK_EQ_INT(reg(CAN1_BASE) & (CAN_MCR_ABOM | CAN_MCR_TXFP), CAN_MCR_ABOM | CAN_MCR_TXFP);
    /* list-mode filter bank 0 with our two IDs (the unused slots repeat the first) */
    CHECK_EQ_INT(reg(CAN1_BASE + 0x240u), (0x020u << 5) | ((0x030u << 5) << 16));
    CHECK_EQ_INT(reg(CAN1_BASE + 0x244u), (0x020u << 5) | ((0x020u << 5) << 16));
    /* PB8/PB9: alternate function selected in AFRH before MODER switches the pins to it */
    const uint32_t afrh = reg(GPIOB_BASE + 0x24u);
    CHECK_EQ_INT(afrh & 0xFFu, GEAR_BOARD_CAN_PIN_AF | (GEAR_BOARD_CAN_PIN_AF << 4));
    CHECK_EQ_INT((reg(GPIOB_BASE) >> 16) & 0xFu, 0xAu);
    CHECK(first_access(GPIOB_BASE + 0x24u, GPIOB_BASE + 0x28u) < first_access(GPIOB_BASE, GPIOB_BASE + 4u));
}

static void test_each_source(void)
{
    const gear_clock_source_t srcs[] = {GEAR_CLOCK_HSE_CRYSTAL, GEAR_CLOCK_HSE_BYPASS, GEAR_CLOCK_HSI};
    for (unsigned k = 0; k < 3u; k++) {
        for (int hse_works = 0; hse_works <= 1; hse_works++) {
            sim_reset(hse_works, 1, 1, 1);
            gear_clock_status_t st;
            CHECK_EQ_INT(gear_clock_init(srcs[k], &st), 0);
            const int falls_back = (srcs[k] != GEAR_CLOCK_HSI) && !hse_works;
            CHECK_EQ_INT(st.fallback, falls_back);
            CHECK_EQ_INT(st.source, falls_back ? GEAR_CLOCK_HSI : srcs[k]);
            CHECK_EQ_INT(st.can_pclk_hz, GEAR_BOARD_CAN_PCLK_HZ);
            const uint32_t cr = reg(RCC_BASE);
            /* after a fallback the HSE is off and HSEBYP cleared; HSI boards never start it */
            CHECK_EQ_INT((cr & RCC_CR_HSEON) != 0u, st.source != GEAR_CLOCK_HSI);
            CHECK_EQ_INT((cr & RCC_CR_HSEBYP) != 0u, st.source == GEAR_CLOCK_HSE_BYPASS);
            if (srcs[k] == GEAR_CLOCK_HSI) {
                CHECK_EQ_INT(ever_set(RCC_BASE, RCC_CR_HSEON | RCC_CR_HSEBYP), 0); /* never touched */
            }
            CHECK(hsebyp_rule_kept());
            expect_pll(st.source == GEAR_CLOCK_HSI);
        }
    }
    gear_clock_status_t st;
    CHECK_EQ_INT(gear_clock_init((gear_clock_source_t)0, &st), -GEAR_CLOCK_EINVAL);
    CHECK_EQ_INT(gear_clock_init(GEAR_CLOCK_HSI, NULL), -GEAR_CLOCK_EINVAL);
}

static void test_fallback_boot_recomputes_the_bit_timing(void)
{
    sim_reset(0, 1, 1, 1); /* the board's HSE never starts */
    gear_boot_t b;
    CHECK_EQ_INT(gear_boot(&b, IDS, 2u), 0);
    CHECK_EQ_INT(b.clock.source, GEAR_CLOCK_HSI);
    CHECK_EQ_INT(b.clock.fallback, 1);
    expect_timing(GEAR_CLOCK_HSI);
    CHECK(gear_bxcan_tolerance_ppm(&b.can_timing) >= GEAR_BOOT_HSI_TOLERANCE_PPM);
}

static void test_pll_that_never_locks_is_reported(void)
{
    sim_reset(1, 0, 1, 1);
    gear_boot_t b;
    CHECK_EQ_INT(gear_boot(&b, IDS, 2u), -GEAR_CLOCK_ETIMEOUT);
    CHECK_EQ_INT(b.clock_rc, -GEAR_CLOCK_ETIMEOUT);
    CHECK_EQ_INT(b.can_tries, 0); /* CAN never started on a wrong clock */
    CHECK_EQ_INT(first_access(CAN1_BASE, CAN1_BASE + 0x400u), GEAR_SIM_LOG);
}

static void test_can_init_retried_then_given_up(void)
{
    /* the bus is held dominant: bxCAN never leaves initialization mode */
    sim_reset(1, 1, 1, 0);
    gear_boot_t b;
    CHECK_EQ_INT(gear_boot(&b, IDS, 2u), -GEAR_BXCAN_ETIMEOUT);
    CHECK_EQ_INT(b.can_tries, GEAR_BOOT_CAN_TRIES);
    CHECK_EQ_INT(sim.can_inits, GEAR_BOOT_CAN_TRIES); /* each try from a master reset */
    CHECK_EQ_INT(reg(IWDG_BASE), IWDG_KEY_RELOAD);     /* refreshed between the tries */
    /* a transient fault: the bus is released before the second try */
    sim_reset(1, 1, 1, 2);
    CHECK_EQ_INT(gear_boot(&b, IDS, 2u), 0);
    CHECK_EQ_INT(b.can_tries, 2);
    /* bxCAN that never enters initialization mode */
    sim_reset(1, 1, 0, 1);
    CHECK_EQ_INT(gear_boot(&b, IDS, 2u), -GEAR_BXCAN_ETIMEOUT);
    CHECK_EQ_INT(b.can_tries, GEAR_BOOT_CAN_TRIES);
}

/* An error status change as the hardware makes it: the flags and a last error code in CAN_ESR and
 * ERRI in CAN_MSR, then the interrupt. CAN_ESR's flags are read-only on the chip: the simulated
 * register is plain memory, so they are put back after the driver's write of the LEC field. */
static void error_interrupt(uint32_t flags, uint32_t lec)
{
    volatile uint32_t *esr = gear_sim_reg(CAN1_BASE + 0x018u);
    *esr = flags | (lec << CAN_ESR_LEC_SHIFT);
    *gear_sim_reg(CAN1_BASE + 0x004u) |= CAN_MSR_ERRI;
    gear_bxcan_isr();
    *esr = (*esr & CAN_ESR_LEC_MASK) | flags;
}

static void test_error_events_counted_by_kind(void)
{
    sim_reset(1, 1, 1, 1);
    gear_boot_t b;
    CHECK_EQ_INT(gear_boot(&b, IDS, 2u), 0);
    volatile uint32_t *esr = gear_sim_reg(CAN1_BASE + 0x018u);
    CHECK_EQ_INT((*esr & CAN_ESR_LEC_MASK) >> CAN_ESR_LEC_SHIFT, CAN_ESR_LEC_SOFTWARE); /* armed at init */
    gear_bxcan_counters_t c;
    error_interrupt(CAN_ESR_EWGF, 1u); /* error warning, with a stuff error */
    gear_bxcan_counters(&c);
    CHECK_EQ_INT(c.error_warning, 1);
    CHECK_EQ_INT(c.lec_events, 1);
    CHECK_EQ_INT(c.last_error_code, 1);
    CHECK_EQ_INT((*esr & CAN_ESR_LEC_MASK) >> CAN_ESR_LEC_SHIFT, CAN_ESR_LEC_SOFTWARE); /* re-armed */
    /* still warning, now passive and an acknowledgment error: one more of each, no second warning */
    error_interrupt(CAN_ESR_EWGF | CAN_ESR_EPVF, 3u);
    gear_bxcan_counters(&c);
    CHECK_EQ_INT(c.error_warning, 1);
    CHECK_EQ_INT(c.error_passive, 1);
    CHECK_EQ_INT(c.lec_events, 2);
    CHECK_EQ_INT(c.last_error_code, 3);
    /* bus-off; LEC 7 is software's own value, not an event */
    error_interrupt(CAN_ESR_EWGF | CAN_ESR_EPVF | CAN_ESR_BOFF, CAN_ESR_LEC_SOFTWARE);
    gear_bxcan_counters(&c);
    CHECK_EQ_INT(c.bus_off, 1);
    CHECK_EQ_INT(c.lec_events, 2);
    /* recovery: the flags fall without an interrupt (the tick's counters call sees it), then a new
     * warning counts again */
    *esr = CAN_ESR_LEC_SOFTWARE << CAN_ESR_LEC_SHIFT;
    gear_bxcan_counters(&c);
    error_interrupt(CAN_ESR_EWGF, CAN_ESR_LEC_SOFTWARE);
    gear_bxcan_counters(&c);
    CHECK_EQ_INT(c.error_warning, 2);
    CHECK_EQ_INT(c.error_passive, 1);
    CHECK_EQ_INT(c.bus_off, 1);
    /* a FIFO overrun counts as a dropped frame */
    *gear_sim_reg(CAN1_BASE + 0x00Cu) = CAN_RF0R_FOVR0;
    gear_bxcan_isr();
    gear_bxcan_counters(&c);
    CHECK_EQ_INT(c.rx_dropped, 1);
}

static void test_bit_timing_tables(void)
{
    /* The values gear_bxcan.h documents, and their tolerances (Bosch CAN 2.0 conditions). */
    static const struct {
        uint32_t hz, tol;
        unsigned brp, ts1, ts2, sjw, tol_min;
    } rows[] = {
        {42000000u, 3000u, 5u, 10u, 1u, 1u, 5500u},  /* 1 + 11 + 2 tq, SJW 2 */
        {42000000u, 10000u, 5u, 8u, 3u, 3u, 11200u}, /* 1 + 9 + 4 tq, SJW 4 */
        {48000000u, 3000u, 5u, 12u, 1u, 1u, 4800u},  /* 1 + 13 + 2 tq, SJW 2 */
        {48000000u, 10000u, 5u, 9u, 4u, 3u, 12300u}, /* 1 + 10 + 5 tq, SJW 4 */
    };
    for (unsigned i = 0; i < sizeof rows / sizeof rows[0]; i++) {
        gear_bxcan_timing_t t = {0u, 0u, 0u, 0u};
        CHECK_EQ_INT(gear_bxcan_compute_timing(rows[i].hz, 500000u, 875u, rows[i].tol, &t), 0);
        CHECK_EQ_INT(t.brp, rows[i].brp);
        CHECK_EQ_INT(t.ts1, rows[i].ts1);
        CHECK_EQ_INT(t.ts2, rows[i].ts2);
        CHECK_EQ_INT(t.sjw, rows[i].sjw);
        CHECK(gear_bxcan_tolerance_ppm(&t) >= rows[i].tol_min);
        const uint32_t nbt = 3u + t.ts1 + t.ts2;
        CHECK_EQ_INT(rows[i].hz % ((t.brp + 1u) * nbt), 0);
        CHECK_EQ_INT(rows[i].hz / ((t.brp + 1u) * nbt), 500000);
    }
    gear_bxcan_timing_t t = {1u, 2u, 3u, 0u};
    const gear_bxcan_timing_t before = t;
    CHECK_EQ_INT(gear_bxcan_compute_timing(1100000u, 500000u, 875u, 0u, &t), -GEAR_BXCAN_EINVAL);
    CHECK_EQ_INT(gear_bxcan_compute_timing(42000000u, 500000u, 875u, 30000u, &t), -GEAR_BXCAN_EINVAL);
    CHECK_EQ_INT(memcmp(&t, &before, sizeof t), 0);
    CHECK_EQ_INT(gear_bxcan_tolerance_ppm(NULL), 0);
}

int main(void)
{
    test_watchdog_first_and_board_clock();
    test_each_source();
    test_fallback_boot_recomputes_the_bit_timing();
    test_pll_that_never_locks_is_reported();
    test_can_init_retried_then_given_up();
    test_error_events_counted_by_kind();
    test_bit_timing_tables();
#if defined(GEAR_BOARD_STM32F405)
    return gear_check_report("test_boot_sim_stm32f405");
#else
    return gear_check_report("test_boot_sim_stm32f072");
#endif
}
