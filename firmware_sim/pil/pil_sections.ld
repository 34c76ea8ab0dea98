/* pil_sections.ld: section layout shared by the MPS2 linker scripts (included after MEMORY).
 * Vector table at the start of flash (VTOR = 0 at reset), code and const data in flash,
 * .data copied to RAM by Reset_Handler, .bss zeroed by it, the main stack at the top of RAM.
 * PIL_STACK_SIZE bytes are reserved for the stack; the firmware paints them to measure the
 * solver's real stack use. */
ENTRY(Reset_Handler)

PIL_STACK_SIZE = 16K;

SECTIONS
{
    .isr_vector ORIGIN(FLASH) :
    {
        KEEP(*(.isr_vector))
    } > FLASH

    .text :
    {
        *(.text .text.*)
        *(.glue_7 .glue_7t .vfp11_veneer .v4_bx)
    } > FLASH

    .rodata :
    {
        . = ALIGN(4);
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx :
    {
        *(.ARM.exidx* .gnu.linkonce.armexidx.*)
    } > FLASH

    .data : ALIGN(4)
    {
        __data_start = .;
        *(.data .data.*)
        . = ALIGN(4);
        __data_end = .;
    } > RAM AT > FLASH
    __data_load = LOADADDR(.data);

    .bss (NOLOAD) : ALIGN(4)
    {
        __bss_start = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(4);
        __bss_end = .;
    } > RAM

    __stack_top = ORIGIN(RAM) + LENGTH(RAM);
    __stack_limit = __stack_top - PIL_STACK_SIZE;
    ASSERT(__bss_end <= __stack_limit, "pil: .data + .bss leave no room for the stack")

    /DISCARD/ : { *(.ARM.attributes.discard) }
}
