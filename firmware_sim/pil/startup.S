/* startup.S: reset and exception entry of the PIL firmware on the MPS2 boards
 * (mps2-an386 Cortex-M4F, mps2-an500 Cortex-M7), flash at 0x00000000, RAM at 0x20000000.
 *
 * Reset_Handler enables the FPU (CPACR CP10/CP11 full access) before any C runs, since the
 * C is compiled for -mfloat-abi=hard and may touch an FPU register in its first instruction;
 * then copies .data from flash, zeroes .bss, calls main and hands main's return value to the
 * host through semihosting SYS_EXIT_EXTENDED, so QEMU exits with that code.
 * A fault reports itself on the semihosting console and exits with PIL_EXIT_FAULT.
 */
    .syntax unified
    .thumb

    .equ CPACR, 0xE000ED88
    .equ SYS_WRITE0, 0x04
    .equ SYS_EXIT_EXTENDED, 0x20
    .equ ADP_STOPPED_APPLICATION_EXIT, 0x20026
    .equ PIL_EXIT_FAULT, 70

/* ------------------------------------------------------------------ vector table */
    .section .isr_vector, "a", %progbits
    .align 2
    .global pil_vector_table
pil_vector_table:
    .word __stack_top           /* initial main stack pointer */
    .word Reset_Handler         /* 1 reset */
    .word Fault_Handler         /* 2 NMI */
    .word Fault_Handler         /* 3 HardFault */
    .word Fault_Handler         /* 4 MemManage */
    .word Fault_Handler         /* 5 BusFault */
    .word Fault_Handler         /* 6 UsageFault */
    .word 0, 0, 0, 0            /* 7-10 reserved */
    .word Fault_Handler         /* 11 SVCall */
    .word Fault_Handler         /* 12 DebugMonitor */
    .word 0                     /* 13 reserved */
    .word Fault_Handler         /* 14 PendSV */
    .word SysTick_Handler       /* 15 SysTick: counts wraps of the 24-bit counter */
    .rept 32
    .word Fault_Handler         /* external interrupts: none is enabled */
    .endr

/* ------------------------------------------------------------------ reset */
    .text
    .thumb_func
    .global Reset_Handler
    .type Reset_Handler, %function
Reset_Handler:
    /* FPU on: CP10 and CP11 full access, then synchronise before the first FP instruction. */
    ldr r0, =CPACR
    ldr r1, [r0]
    orr r1, r1, #(0xF << 20)
    str r1, [r0]
    dsb
    isb

    /* .data: copy its initial values from flash (LMA) to RAM (VMA). */
    ldr r0, =__data_load
    ldr r1, =__data_start
    ldr r2, =__data_end
1:  cmp r1, r2
    bhs 2f
    ldr r3, [r0], #4
    str r3, [r1], #4
    b 1b
2:
    /* .bss: zero. */
    ldr r1, =__bss_start
    ldr r2, =__bss_end
    movs r3, #0
3:  cmp r1, r2
    bhs 4f
    str r3, [r1], #4
    b 3b
4:
    bl main
    /* main returned r0: exit QEMU with it. */
    bl pil_exit
5:  b 5b
    .size Reset_Handler, . - Reset_Handler

/* void pil_exit(int code): semihosting SYS_EXIT_EXTENDED {ADP_Stopped_ApplicationExit, code}. */
    .thumb_func
    .global pil_exit
    .type pil_exit, %function
pil_exit:
    sub sp, sp, #8
    ldr r1, =ADP_STOPPED_APPLICATION_EXIT
    str r1, [sp]
    str r0, [sp, #4]
    movs r0, #SYS_EXIT_EXTENDED
    mov r1, sp
    bkpt 0xAB
6:  b 6b
    .size pil_exit, . - pil_exit

/* Any fault or unexpected exception: say so and stop with PIL_EXIT_FAULT. */
    .thumb_func
    .global Fault_Handler
    .type Fault_Handler, %function
Fault_Handler:
    movs r0, #SYS_WRITE0
    ldr r1, =fault_message
    bkpt 0xAB
    movs r0, #PIL_EXIT_FAULT
    b pil_exit
    .size Fault_Handler, . - Fault_Handler

    .section .rodata
fault_message:
    .asciz "pil: fault or unexpected exception on the target\n"
