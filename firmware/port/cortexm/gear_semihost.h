/* ARM semihosting (ARM IHI 0080 "Semihosting for AArch32 and AArch64"): text output, the command
 * line and exit with a status, used by the QEMU self-test images only (qemu-system-arm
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
/* The host's command line for the image (SYS_GET_CMDLINE): under QEMU the -semihosting-config
 * arg=... values joined by single blanks (or, without any arg, the -kernel file and -append text),
 * NUL-terminated in buf. Returns its length, or -1 when the host refused (no command line, or it
 * does not fit in size bytes with its NUL). */
int32_t gear_semihost_cmdline(char *buf, uint32_t size);
/* Ends the emulation with this exit status (SYS_EXIT_EXTENDED, ADP_Stopped_ApplicationExit). */
__attribute__((noreturn)) void gear_semihost_exit(uint32_t status);

#endif /* GEAR_SEMIHOST_H */
