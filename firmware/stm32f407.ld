/* STM32F407: 1 MB flash at 0x08000000, 192 KB RAM (112 + 16 KB SRAM at 0x20000000, 64 KB CCM
 * at 0x10000000, data only: no DMA). Used for the target image and for the Thumb mailbox image
 * that runs under Unicorn (the same memory map, so its flash and RAM figures are real). */
ENTRY(d4_reset_entry)

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
    CCM   (rw)  : ORIGIN = 0x10000000, LENGTH = 64K
}

_estack = ORIGIN(RAM) + LENGTH(RAM);
_min_stack = 4K;

SECTIONS
{
    .isr_vector : { KEEP(*(.isr_vector)) } > FLASH
    .text : {
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH
    .ARM.exidx : { *(.ARM.exidx*) } > FLASH

    _sidata = LOADADDR(.data);
    .data : {
        . = ALIGN(4);
        _sdata = .;
        *(.data*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH

    .bss (NOLOAD) : {
        . = ALIGN(4);
        _sbss = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM

    .ccm (NOLOAD) : { *(.ccm*) } > CCM

    ASSERT(_ebss + _min_stack <= _estack, "RAM overflow: no room left for the stack")
}
