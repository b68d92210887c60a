/* STM32F405xG: 1 MiB flash at 0x08000000 (RM0090 3.3 Table 5, sectors 0..11), 112 + 16 KiB
 * contiguous SRAM1/SRAM2 at 0x20000000 (RM0090 2.3.1), 64 KiB CCM data RAM at 0x10000000
 * (RM0090 2.3.1; not used: the image fits in SRAM). Boot from main flash aliases 0x08000000 at 0
 * (RM0090 2.4), so the vector table is found at reset without setting VTOR. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
    CCMRAM (rw) : ORIGIN = 0x10000000, LENGTH = 64K
}
/* 3 KiB: the static bound (./gear size) is about 2.5 KB since the GPC design workspace moved
 * from the stack to a file-scope static (firmware/core/gear_gpc.c, gpc_ws); it was 5120. */
GEAR_STACK_SIZE = DEFINED(GEAR_STACK_SIZE) ? GEAR_STACK_SIZE : 3072;
INCLUDE gear_sections.ld
