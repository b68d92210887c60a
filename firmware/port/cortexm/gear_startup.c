/* Vector table and reset handler for every Cortex-M image (C only, no assembly file).
 *
 * ARMv7-M ARM (DDI 0403) B1.5.3 vector table, B1.5.5 reset behaviour; RM0090 12.1.2 (STM32F405
 * vector table, Table 61); PM0214 4.6.1 CPACR (FPU enable before any FP instruction).
 * Linker symbols come from ld/gear_sections.ld. */
#include <stdint.h>

#include "gear_board.h"
#include "gear_cm_regs.h"
#include "gear_startup.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _sstack, _estack;

int main(void);
void gear_reset_handler(void);
void gear_nmi_handler(void);
void gear_hardfault_handler(void);
void gear_default_handler(void);

/* One vector: the initial stack pointer is a data address, every other entry a handler. */
typedef union {
    void (*handler)(void);
    const void *address;
} gear_vector_t;

__attribute__((weak, alias("gear_default_handler"))) void gear_isr_systick(void);
__attribute__((weak, alias("gear_default_handler"))) void gear_isr_can_rx0(void);
__attribute__((weak, alias("gear_default_handler"))) void gear_isr_can_sce(void);

/* Interrupts the port never enables in the NVIC keep a zero vector (an unreachable slot). */
__attribute__((section(".isr_vector"), used)) const gear_vector_t gear_vector_table[16u + GEAR_BOARD_IRQ_COUNT] = {
    [0] = {.address = &_estack},
    [1] = {.handler = gear_reset_handler},
    [2] = {.handler = gear_nmi_handler},
    [3] = {.handler = gear_hardfault_handler},
#if __ARM_ARCH >= 7
    [4] = {.handler = gear_default_handler}, /* MemManage */
    [5] = {.handler = gear_default_handler}, /* BusFault */
    [6] = {.handler = gear_default_handler}, /* UsageFault */
    [12] = {.handler = gear_default_handler}, /* DebugMonitor */
#endif
    [11] = {.handler = gear_default_handler}, /* SVCall */
    [14] = {.handler = gear_default_handler}, /* PendSV */
    [15] = {.handler = gear_isr_systick},
#if defined(GEAR_BOARD_IRQN_CAN_RX0)
    /* Transmission polls the mailboxes (no TX interrupt); on parts where bxCAN has one shared
     * vector (STM32F072) the RX0 handler also serves the status-change/error events. */
    [16u + GEAR_BOARD_IRQN_CAN_RX0] = {.handler = gear_isr_can_rx0},
#if GEAR_BOARD_IRQN_CAN_SCE != GEAR_BOARD_IRQN_CAN_RX0
    [16u + GEAR_BOARD_IRQN_CAN_SCE] = {.handler = gear_isr_can_sce},
#endif
#endif
};

static uint32_t exception_number(void)
{
    uint32_t ipsr;
    __asm__ volatile("mrs %0, ipsr" : "=r"(ipsr));
    return ipsr & 0x1FFu;
}

void gear_nmi_handler(void) { gear_port_fault(exception_number()); }
void gear_hardfault_handler(void) { gear_port_fault(exception_number()); }
void gear_default_handler(void) { gear_port_fault(exception_number()); }

/* Paints the stack below the reset handler's own frame; used by gear_stack_used_bytes(). */
__attribute__((noinline)) static void paint_stack(void)
{
    uint32_t here = (uint32_t)(uintptr_t)__builtin_frame_address(0);
    for (uint32_t *p = &_sstack; (uint32_t)(uintptr_t)p + 64u < here; p++) {
        *p = GEAR_STACK_PAINT;
    }
}

uint32_t gear_stack_used_bytes(void)
{
    const uint32_t *p = &_sstack;
    while (p < &_estack && *p == GEAR_STACK_PAINT) {
        p++;
    }
    return (uint32_t)((uintptr_t)&_estack - (uintptr_t)p);
}

uint32_t gear_stack_size_bytes(void) { return (uint32_t)((uintptr_t)&_estack - (uintptr_t)&_sstack); }

void gear_reset_handler(void)
{
    /* Word copies: the linker script aligns .data and .bss to 4 bytes. */
    const uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata; dst++) {
        *dst = *src++;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss; dst++) {
        *dst = 0u;
    }
#if defined(__ARM_FP)
    /* CP10 and CP11 full access (PM0214 4.6.1) before the first FP instruction. */
    SCB_CPACR |= SCB_CPACR_CP10_CP11_FULL;
    gear_dsb_isb();
#endif
    paint_stack();
    (void)main();
    gear_port_fault(0u);
}
