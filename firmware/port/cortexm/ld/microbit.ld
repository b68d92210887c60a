/* QEMU microbit (nRF51822 xxAA, Cortex-M0): 256 KiB code flash at 0x0 and 16 KiB RAM at
 * 0x20000000 (nRF51 Series Reference Manual 5 Memory; QEMU hw/arm/nrf51_soc.c). */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 256K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 16K
}
GEAR_STACK_SIZE = DEFINED(GEAR_STACK_SIZE) ? GEAR_STACK_SIZE : 6144;
INCLUDE gear_sections.ld
