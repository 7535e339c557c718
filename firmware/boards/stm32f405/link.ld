/* Memory of the STM32F405 (RM0090): 1 MiB flash at 0x08000000 (aliased at 0 when booting from
 * flash), 128 KiB SRAM (SRAM1 112 KiB + SRAM2 16 KiB, contiguous) at 0x20000000, 64 KiB CCM data
 * RAM at 0x10000000 (CPU data bus only: no DMA, no code; zero wait states like SRAM).
 *
 * Placement: code and the core's tables (const, .rodata) stay in flash, read through the ART
 * accelerator; .data, .bss (the core's workspace, the link buffers) and the stack in SRAM. CCM is
 * left unused: QEMU 7.2's netduinoplus2 does not map it (an access faults), and the same image
 * runs on QEMU and on the part. With make TABLES=ram the hot tables are copied to SRAM at start-up
 * instead (tables-ram/tables.ld; where they fit): bench/bench_stm32.py gives the cycles of both. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
    CCM   (rw)  : ORIGIN = 0x10000000, LENGTH = 64K
}

ENTRY(Reset_Handler)

STACK_SIZE = 16K;

SECTIONS
{
    .isr_vector : {
        KEEP(*(.isr_vector))
    } > FLASH

    /* Before .text, so that its patterns take those sections before .text's *(.rodata*) does. */
    .ram_tables : {
        . = ALIGN(4);
        _stables = .;
        INCLUDE tables.ld
        . = ALIGN(4);
        _etables = .;
    } > RAM AT > FLASH
    _sitables = LOADADDR(.ram_tables);

    .text : {
        /* The period maps on a flash line (128 bits): a node's six map reals (24 bytes, and the
         * nodes of a row a multiple of 16 bytes apart) then take two lines of the ART D-cache,
         * never three. */
        . = ALIGN(16);
        *(.rodata.hemsmc_maps)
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

    /* AT: its load address is its own, so an ELF loader does not try to zero flash. */
    .bss (NOLOAD) : AT(ADDR(.bss)) {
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

    /* Full-descending stack from the top of SRAM, 8-byte aligned as the AAPCS wants. */
    _estack = ORIGIN(RAM) + LENGTH(RAM);
    ASSERT(_ebss + STACK_SIZE <= _estack, "data and bss leave less than STACK_SIZE for the stack")
}
