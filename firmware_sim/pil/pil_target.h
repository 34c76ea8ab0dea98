/* pil_target.h: what the PIL firmware needs from the emulated board: Arm semihosting (files
 * and console on the host, exit code) and an instruction counter built on SysTick.
 *
 * Instruction counting: QEMU run with -icount shift=5 advances its virtual clock by 2^5 ns per
 * guest instruction; SysTick on the processor clock (CLKSOURCE = 1, 25 MHz on the MPS2 boards,
 * 40 ns per tick) therefore ticks once per 1.25 instructions, deterministically.  SysTick is a
 * 24-bit down-counter: pil_ticks() extends it with the number of wraps (counted by
 * SysTick_Handler, plus one still pending) to 64 bits.
 */
#ifndef PIL_TARGET_H
#define PIL_TARGET_H

#include <stdint.h>

#define PIL_EXIT_OK 0
#define PIL_EXIT_IO 10          /* a semihosting file could not be opened, read or written */
#define PIL_EXIT_PROTOCOL 11    /* test vectors of another solver or format */
#define PIL_EXIT_FAULT 70       /* a fault or unexpected exception (startup.S) */

/* Semihosting (Arm "Semihosting for AArch32 and AArch64", operations used here). */
int pil_open(const char *path, int write);          /* binary mode; handle, or -1 */
int pil_close(int handle);
int pil_read(int handle, void *buf, uint32_t bytes);        /* 0 when all bytes were read */
int pil_write(int handle, const void *buf, uint32_t bytes); /* 0 when all bytes were written */
void pil_print(const char *text);                   /* console (QEMU's stdout) */
void pil_print_uint(const char *label, uint32_t value);  /* "label value\n" */
void pil_exit(int code);                            /* startup.S: QEMU exits with code */

/* Counter: SysTick free-running from reset of the count; see above. */
void pil_ticks_start(void);
uint64_t pil_ticks(void);

/* A loop of exactly `body` + 1 instructions per iteration (subs, `body` nops, bne), run n >= 1
 * times: the known workload that proves the counter counts instructions. */
void pil_count_loop(uint32_t n, uint32_t body);

/* Stack painting: fill the free stack below the caller with a pattern, and after the work find
 * the deepest word that was overwritten.  pil_stack_paint returns the stack pointer it painted
 * below; pil_stack_used the bytes used below it since. */
uintptr_t pil_stack_paint(void);
uint32_t pil_stack_used(uintptr_t sp);

#endif /* PIL_TARGET_H */
