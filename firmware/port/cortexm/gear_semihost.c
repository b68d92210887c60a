/* ARM semihosting calls (IHI 0080 sections 5.4 SYS_WRITE0, 5.6 SYS_GET_CMDLINE, 5.17 SYS_EXIT_EXTENDED). */
#include "gear_semihost.h"

enum {
    SEMI_SYS_WRITE0 = 0x04,
    SEMI_SYS_GET_CMDLINE = 0x15,
    SEMI_SYS_EXIT_EXTENDED = 0x20,
    SEMI_ADP_STOPPED_APPLICATION_EXIT = 0x20026,
};

static uint32_t semihost_call(uint32_t op, const void *arg)
{
    register uint32_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    /* BKPT 0xAB is the M-profile semihosting trap (IHI 0080 4.1). */
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void gear_semihost_puts(const char *s) { (void)semihost_call(SEMI_SYS_WRITE0, s); }

void gear_semihost_put_u32(uint32_t v)
{
    char buf[11];
    unsigned i = sizeof buf - 1u;
    buf[i] = '\0';
    do {
        buf[--i] = (char)('0' + (char)(v % 10u));
        v /= 10u;
    } while (v != 0u);
    gear_semihost_puts(&buf[i]);
}

void gear_semihost_put_i32(int32_t v)
{
    if (v < 0) {
        gear_semihost_puts("-");
        /* Negate in unsigned arithmetic so INT32_MIN is well defined. */
        gear_semihost_put_u32(0u - (uint32_t)v);
    } else {
        gear_semihost_put_u32((uint32_t)v);
    }
}

void gear_semihost_put_hex32(uint32_t v)
{
    static const char digits[] = "0123456789abcdef";
    char buf[11];
    buf[0] = '0';
    buf[1] = 'x';
    for (unsigned i = 0u; i < 8u; i++) {
        buf[2u + i] = digits[(v >> (28u - 4u * i)) & 0xFu];
    }
    buf[10] = '\0';
    gear_semihost_puts(buf);
}

int32_t gear_semihost_cmdline(char *buf, uint32_t size)
{
    /* the parameter block: the buffer and its size in; the length of the text (without NUL) out */
    uint32_t block[2] = {(uint32_t)(uintptr_t)buf, size};
    if ((buf == 0) || (size == 0u) || (semihost_call(SEMI_SYS_GET_CMDLINE, block) != 0u) || (block[1] >= size)) {
        return -1;
    }
    buf[block[1]] = '\0';
    return (int32_t)block[1];
}

void gear_semihost_exit(uint32_t status)
{
    const uint32_t block[2] = {SEMI_ADP_STOPPED_APPLICATION_EXIT, status};
    (void)semihost_call(SEMI_SYS_EXIT_EXTENDED, block);
    for (;;) {
        /* not reached under QEMU; on a debugger-less target the BKPT already halted */
    }
}
