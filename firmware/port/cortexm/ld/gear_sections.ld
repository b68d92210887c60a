/* Output sections shared by every Cortex-M image. The board script defines the FLASH and RAM
 * regions and GEAR_STACK_SIZE, then INCLUDEs this file. No heap section exists: the images
 * never allocate (tests/test_arm_images.py checks that malloc, free and _sbrk are not linked). */
ENTRY(gear_reset_handler)

SECTIONS
{
    .isr_vector : ALIGN(4)
    {
        KEEP(*(.isr_vector))
    } > FLASH

    .text : ALIGN(4)
    {
        *(.text .text.*)
        *(.rodata .rodata.*)
        KEEP(*(.init)) KEEP(*(.fini))
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > FLASH

    /* The stack first, at the bottom of RAM: an overflow runs off the start of SRAM into
     * unmapped space (a bus fault, then HardFault) instead of silently into .bss. One sized
     * section, so the RAM figure of `size` includes it. */
    .stack (NOLOAD) : ALIGN(8)
    {
        _sstack = .;
        . = . + GEAR_STACK_SIZE;
        . = ALIGN(8);
        _estack = .;
    } > RAM

    _sidata = LOADADDR(.data);
    .data : ALIGN(4)
    {
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH

    .bss (NOLOAD) : ALIGN(4)
    {
        _sbss = .;
        *(.bss .bss.*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM

    /DISCARD/ : { *(.note.GNU-stack) *(.comment) *(.ARM.attributes.discard) }
}
