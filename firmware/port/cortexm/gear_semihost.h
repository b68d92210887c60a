/* ARM semihosting (ARM IHI 0080 "Semihosting for AArch32 and AArch64"): text output and exit
 * with a status, used by the QEMU self-test images only (qemu-system-arm
 * -semihosting-config enable=on,target=native). On a real chip without a debugger a BKPT
 * halts the core, so the STM32 application never links this module. */
#ifndef GEAR_SEMIHOST_H
#define GEAR_SEMIHOST_H

#include <stdint.h>

/* Writes a NUL-terminated string to the host's stdout (SYS_WRITE0). */
void gear_semihost_puts(const char *s);
/* Appends decimal / signed decimal / 0x-hex text; helpers so no printf (and no heap) is linked. */
void gear_semihost_put_u32(uint32_t v);
void gear_semihost_put_i32(int32_t v);
void gear_semihost_put_hex32(uint32_t v);
/* Ends the emulation with this exit status (SYS_EXIT_EXTENDED, ADP_Stopped_ApplicationExit). */
__attribute__((noreturn)) void gear_semihost_exit(uint32_t status);

#endif /* GEAR_SEMIHOST_H */
