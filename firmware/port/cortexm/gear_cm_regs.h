/* Cortex-M core registers used by the port (System Control Space, 0xE000E000).
 *
 * Sources: ARMv7-M Architecture Reference Manual (DDI 0403) B3.2 System Control Space,
 * B3.3 SysTick, B3.4 NVIC, B3.2.20 CPACR; ST PM0214 (STM32F4 programming manual) 4.3 NVIC,
 * 4.4.x SCB, 4.5 SysTick, 4.6.1 CPACR. The same addresses hold on ARMv6-M (DDI 0419 B3.2),
 * which has no CPACR, no VTOR on some parts, and 2 NVIC priority bits. */
#ifndef GEAR_CM_REGS_H
#define GEAR_CM_REGS_H

#include <stdbool.h>
#include <stdint.h>

/* A memory-mapped register. The host test of the register-level code (GEAR_HOST_SIM,
 * host/test_boot_sim.c) routes every access into a simulated register file instead. */
#if defined(GEAR_HOST_SIM)
volatile uint32_t *gear_sim_reg(uintptr_t addr);
#define GEAR_REG32(addr) (*gear_sim_reg((uintptr_t)(addr)))
#else
#define GEAR_REG32(addr) (*(volatile uint32_t *)(uintptr_t)(addr))
#endif

/* SysTick (DDI 0403 B3.3.2, PM0214 4.5). */
#define SYST_CSR GEAR_REG32(0xE000E010u)
#define SYST_RVR GEAR_REG32(0xE000E014u)
#define SYST_CVR GEAR_REG32(0xE000E018u)
#define SYST_CSR_ENABLE (1u << 0)
#define SYST_CSR_TICKINT (1u << 1)
#define SYST_CSR_CLKSOURCE (1u << 2) /* 1 = processor clock */
#define SYST_CSR_COUNTFLAG (1u << 16)
#define SYST_RVR_MAX 0x00FFFFFFu

/* NVIC (DDI 0403 B3.4.3): ISER/ICER/ICPR as arrays of 32-bit words, IPR byte-addressed. */
#define NVIC_ISER(n) GEAR_REG32(0xE000E100u + 4u * (n))
#define NVIC_ICER(n) GEAR_REG32(0xE000E180u + 4u * (n))
#define NVIC_ICPR(n) GEAR_REG32(0xE000E280u + 4u * (n))
#define NVIC_IPR_WORD(n) GEAR_REG32(0xE000E400u + 4u * (n)) /* word access works on v6-M too */

/* SCB (DDI 0403 B3.2.2). */
#define SCB_ICSR GEAR_REG32(0xE000ED04u)
#define SCB_VTOR GEAR_REG32(0xE000ED08u)
#define SCB_AIRCR GEAR_REG32(0xE000ED0Cu)
#define SCB_SHPR3 GEAR_REG32(0xE000ED20u) /* SysTick priority in bits [31:24] */
#define SCB_CPACR GEAR_REG32(0xE000ED88u) /* v7-M only */
#define SCB_ICSR_PENDSTSET (1u << 26)
#define SCB_SHPR3_PRI15_SHIFT 24u /* PRI_15: the SysTick exception's priority byte */
#define SCB_SHPR3_PRI15_MASK (0xFFu << 24)
#define SCB_PRIO_LOWEST 0xFFu /* a priority byte's lowest value (the implemented top bits all 1) */
#define SCB_CPACR_CP10_CP11_FULL (0xFu << 20) /* CP10 and CP11 (the FPU): full access */
#define SCB_AIRCR_VECTKEY (0x05FAu << 16)
#define SCB_AIRCR_SYSRESETREQ (1u << 2)

#if defined(GEAR_HOST_SIM)
/* The host test of the register-level code: no core instructions; a reset is the simulator's. */
static inline void gear_irq_disable(void) {}
static inline void gear_irq_enable(void) {}
static inline void gear_wfi(void) {}
static inline void gear_dsb_isb(void) {}
__attribute__((noreturn)) void gear_system_reset(void);
#else
static inline void gear_irq_disable(void) { __asm__ volatile("cpsid i" ::: "memory"); }
static inline void gear_irq_enable(void) { __asm__ volatile("cpsie i" ::: "memory"); }
static inline void gear_wfi(void) { __asm__ volatile("wfi"); }
static inline void gear_dsb_isb(void) { __asm__ volatile("dsb\n\tisb" ::: "memory"); }

/* Requests a system reset (DDI 0403 B3.2.6 AIRCR.SYSRESETREQ; DDI 0419 the same on v6-M) and waits
 * for it. */
__attribute__((noreturn)) static inline void gear_system_reset(void)
{
    gear_dsb_isb();
    SCB_AIRCR = SCB_AIRCR_VECTKEY | SCB_AIRCR_SYSRESETREQ;
    gear_dsb_isb();
    for (;;) {
    }
}
#endif

#if defined(GEAR_HOST_SIM)
void gear_sim_poll(volatile uint32_t *reg); /* the simulator advances its hardware by one poll */
#endif

/* Loop bound of a wait of `us` microseconds at `hz` (a poll takes at least 4 cycles). */
#define GEAR_WAIT_LOOPS(us, hz) ((uint32_t)(((uint64_t)(us) * ((hz) / 1000000u)) / 4u))

/* The one bounded wait of the port: polls until (*reg & mask) == want, at most `loops` reads.
 * Returns true when it came. */
static inline bool gear_reg_wait(volatile uint32_t *reg, uint32_t mask, uint32_t want, uint32_t loops)
{
    for (uint32_t i = 0u; i < loops; i++) {
#if defined(GEAR_HOST_SIM)
        gear_sim_poll(reg);
#endif
        if ((*reg & mask) == want) {
            return true;
        }
    }
    return false;
}

static inline void gear_nvic_enable(uint32_t irqn) { NVIC_ISER(irqn / 32u) = 1u << (irqn % 32u); }

/* Priority: the upper bits of an 8-bit field are implemented (4 on STM32F4, 2 on v6-M);
 * the value is given in the implemented top bits' scale 0..255. */
static inline void gear_nvic_set_priority(uint32_t irqn, uint8_t prio)
{
    uint32_t shift = 8u * (irqn % 4u);
    uint32_t word = NVIC_IPR_WORD(irqn / 4u);
    word = (word & ~(0xFFu << shift)) | ((uint32_t)prio << shift);
    NVIC_IPR_WORD(irqn / 4u) = word;
}

#endif /* GEAR_CM_REGS_H */
