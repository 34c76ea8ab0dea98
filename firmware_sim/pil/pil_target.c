/* pil_target.c: semihosting calls, the SysTick instruction counter and the stack gauge of the
 * PIL firmware (see pil_target.h).  Freestanding: no libc. */
#include "pil_target.h"

/* Semihosting operation numbers */
#define SYS_OPEN 0x01
#define SYS_CLOSE 0x02
#define SYS_WRITE0 0x04
#define SYS_WRITE 0x05
#define SYS_READ 0x06

/* SysTick and the System Control Block (Armv7-M ARM, B3.3 and B3.2) */
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)   /* control and status */
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)   /* reload value */
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)   /* current value */
#define SCB_ICSR (*(volatile uint32_t *)0xE000ED04u)   /* interrupt control and state */
#define SYST_CSR_ENABLE (1u << 0)
#define SYST_CSR_TICKINT (1u << 1)
#define SYST_CSR_CLKSOURCE_CPU (1u << 2)
#define SCB_ICSR_PENDSTSET (1u << 26)
#define SYSTICK_RELOAD 0x00FFFFFFu                      /* full 24-bit range */

#define PIL_STACK_PATTERN 0x5AC3A5C3u                  /* as in pil_asm.S */

extern uint32_t __stack_limit[];                       /* pil_sections.ld */

static volatile uint32_t systick_wraps;                /* SysTick reloads since start */

static int semihost(int op, const void *arg)
{
    register int r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

static uint32_t length(const char *s)
{
    uint32_t n = 0;
    while (s[n] != '\0') {
        ++n;
    }
    return n;
}

int pil_open(const char *path, int write)
{
    uint32_t args[3];
    args[0] = (uint32_t)(uintptr_t)path;
    args[1] = write ? 5u : 1u;          /* fopen modes "wb" and "rb" */
    args[2] = length(path);
    return semihost(SYS_OPEN, args);
}

int pil_close(int handle)
{
    uint32_t args[1];
    args[0] = (uint32_t)handle;
    return semihost(SYS_CLOSE, args);
}

int pil_read(int handle, void *buf, uint32_t bytes)
{
    uint32_t args[3];
    args[0] = (uint32_t)handle;
    args[1] = (uint32_t)(uintptr_t)buf;
    args[2] = bytes;
    return semihost(SYS_READ, args);    /* bytes not read */
}

int pil_write(int handle, const void *buf, uint32_t bytes)
{
    uint32_t args[3];
    args[0] = (uint32_t)handle;
    args[1] = (uint32_t)(uintptr_t)buf;
    args[2] = bytes;
    return semihost(SYS_WRITE, args);   /* bytes not written */
}

void pil_print(const char *text)
{
    (void)semihost(SYS_WRITE0, text);
}

void pil_print_uint(const char *label, uint32_t value)
{
    char digits[12];
    int i = 10;
    digits[11] = '\0';
    digits[10] = '\n';
    do {
        digits[--i] = (char)('0' + value % 10u);
        value /= 10u;
    } while (value != 0u && i > 0);
    pil_print(label);
    pil_print(" ");
    pil_print(digits + i);
}

void SysTick_Handler(void);
void SysTick_Handler(void)
{
    systick_wraps = systick_wraps + 1u;
}

void pil_ticks_start(void)
{
    SYST_CSR = 0u;
    systick_wraps = 0u;
    SYST_RVR = SYSTICK_RELOAD;
    SYST_CVR = 0u;                      /* any write clears the counter (and COUNTFLAG) */
    SYST_CSR = SYST_CSR_ENABLE | SYST_CSR_TICKINT | SYST_CSR_CLKSOURCE_CPU;
}

/* Ticks since pil_ticks_start.  With interrupts masked: read the wraps and the counter; if a
 * wrap is pending (it happened before or just after that read) count it and re-read the
 * counter, which is then certainly past the reload. */
uint64_t pil_ticks(void)
{
    uint32_t wraps, value;
    __asm__ volatile("cpsid i" ::: "memory");
    wraps = systick_wraps;
    value = SYST_CVR;
    if (SCB_ICSR & SCB_ICSR_PENDSTSET) {
        value = SYST_CVR;
        wraps += 1u;
    }
    __asm__ volatile("cpsie i" ::: "memory");
    return ((uint64_t)wraps << 24) + (uint64_t)(SYSTICK_RELOAD - value);
}

uint32_t pil_stack_used(uintptr_t sp)
{
    const uint32_t *p = __stack_limit;
    while ((uintptr_t)p < sp && *p == PIL_STACK_PATTERN) {
        ++p;
    }
    return (uint32_t)(sp - (uintptr_t)p);
}
