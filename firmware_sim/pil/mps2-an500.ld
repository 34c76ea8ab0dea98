/* mps2-an500.ld: the PIL firmware on QEMU's mps2-an500 (Cortex-M7), sized as the cortex-m7
 * target board of codegen/targets.toml (STM32H743: 2 MB flash, 1 MB RAM), so a solver that
 * does not fit the board does not link.  QEMU maps 4 MB of SSRAM at both addresses. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 2048K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 1024K
}

INCLUDE pil_sections.ld
