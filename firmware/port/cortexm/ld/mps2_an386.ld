/* QEMU mps2-an386 (ARM AN386, Cortex-M4): QEMU hw/arm/mps2.c maps 4 MiB ZBT SSRAM1 at 0x0
 * (code, the vector table at reset) and 4 MiB SSRAM2/3 at 0x20000000 (data). The image uses a
 * small part of each; the regions are sized like an STM32F405 so a self-test that links here
 * also fits that chip. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 1024K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
}
GEAR_STACK_SIZE = DEFINED(GEAR_STACK_SIZE) ? GEAR_STACK_SIZE : 6144;
INCLUDE gear_sections.ld
