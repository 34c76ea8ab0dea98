/* pil_asm.S: the two PIL helpers whose instruction stream must be exactly known.
 *
 * pil_count_loop(n, body): a loop of (subs, `body` nops, bne), n >= 1 times; the counter test
 *   expects (body + 2) * n instructions plus a constant.
 * pil_stack_paint(): paints the stack from __stack_limit up to the caller's stack pointer
 *   (a bl pushes nothing, so sp here is the caller's) and returns that stack pointer.
 */
    .syntax unified
    .thumb
    .text

    .equ PIL_STACK_PATTERN, 0x5AC3A5C3

    .thumb_func
    .global pil_count_loop
    .type pil_count_loop, %function
pil_count_loop:
    cmp r1, #1
    beq 2f
1:  subs r0, r0, #1
    bne 1b
    bx lr
2:  subs r0, r0, #1
    nop
    bne 2b
    bx lr
    .size pil_count_loop, . - pil_count_loop

    .thumb_func
    .global pil_stack_paint
    .type pil_stack_paint, %function
pil_stack_paint:
    mov r0, sp
    ldr r1, =__stack_limit
    ldr r2, =PIL_STACK_PATTERN
3:  cmp r1, r0
    bhs 4f
    str r2, [r1], #4
    b 3b
4:  bx lr
    .size pil_stack_paint, . - pil_stack_paint
