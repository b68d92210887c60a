/* Start-up contract between gear_startup.c (vector table, reset) and the image's main. */
#ifndef GEAR_STARTUP_H
#define GEAR_STARTUP_H

#include <stdint.h>

/* Defined by each image's main file: what to do on HardFault, NMI, an unexpected interrupt or a
 * start-up step that failed. The STM32 application resets the chip at once (AIRCR.SYSRESETREQ;
 * the independent watchdog, started before any step that can block, is the backstop); the QEMU
 * self-test prints and exits with a failure status. Never returns. */
__attribute__((noreturn)) void gear_port_fault(uint32_t exception_number);

/* Interrupt handlers the images may define; unused ones fall to gear_port_fault. */
void gear_isr_systick(void);
void gear_isr_can_rx0(void);
void gear_isr_can_sce(void);

/* Stack paint (filled with GEAR_STACK_PAINT by the reset handler): the high-water mark in bytes
 * of the stack region used so far, from the first overwritten word. */
#define GEAR_STACK_PAINT 0xC0DEC0DEu
uint32_t gear_stack_used_bytes(void);
uint32_t gear_stack_size_bytes(void);

#endif /* GEAR_STARTUP_H */
