/* Memory of QEMU's mps2-an386 (as AN385): ZBT SSRAM1 at 0 holds code and the vector
 * table (QEMU loads the ELF there; it is RAM, but used like flash), ZBT SSRAM2/3 at
 * 0x20000000 holds data and the stack. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}

ENTRY(Reset_Handler)

STACK_SIZE = 16K;

SECTIONS
{
    .isr_vector : {
        KEEP(*(.isr_vector))
    } > FLASH

    .text : {
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH

    /* Unwind tables of libgcc/libm objects; nothing unwinds, but the linker wants them placed. */
    .ARM.exidx : {
        *(.ARM.exidx* .gnu.linkonce.armexidx.*)
    } > FLASH

    .data : {
        . = ALIGN(4);
        _sdata = .;
        *(.data*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH
    _sidata = LOADADDR(.data);

    .bss (NOLOAD) : {
        . = ALIGN(4);
        _sbss = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM

    /* No heap: the firmware never allocates. `end` is what newlib's sbrk would start from. */
    end = _ebss;
    _end = _ebss;

    /* Full-descending stack from the top of RAM, 8-byte aligned as the AAPCS wants. */
    _estack = ORIGIN(RAM) + LENGTH(RAM);
    ASSERT(_ebss + STACK_SIZE <= _estack, "data and bss leave less than STACK_SIZE for the stack")
}
