/* mps2-an386.ld: the PIL firmware on QEMU's mps2-an386 (Cortex-M4F), sized as the cortex-m4f
 * target board of codegen/targets.toml (STM32F405: 1 MB flash, 192 KB RAM), so a solver that
 * does not fit the board does not link.  QEMU maps 4 MB of SSRAM at both addresses. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 1024K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 192K
}

INCLUDE pil_sections.ld
