/* STM32F072xB: 128 KiB flash at 0x08000000, 16 KiB SRAM at 0x20000000 (RM0091 2.2.2 memory
 * map, 3.2 flash organisation). Boot from main flash aliases it at 0. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 128K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 16K
}
/* 3 KiB: the static bound (./gear size) is about 2.5 KB since the GPC design workspace moved
 * from the stack to a file-scope static (firmware/core/gear_gpc.c, gpc_ws); it was 5120. */
GEAR_STACK_SIZE = DEFINED(GEAR_STACK_SIZE) ? GEAR_STACK_SIZE : 3072;
INCLUDE gear_sections.ld
