/* Bare-metal runtime for the processor-in-the-loop tests: vector table, reset (data/bss,
 * FPU on), semihosting output and exit, SysTick instruction counting. */
#include "pil_rt.h"

#include <string.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void pil_reset(void);

static int semihost(int op, const void *arg) {
  register int r0 __asm__("r0") = op;
  register const void *r1 __asm__("r1") = arg;
  __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
  return r0;
}

void pil_puts(const char *s) { semihost(0x04, s); /* SYS_WRITE0 */ }

void pil_exit(int ok) {
  /* SYS_EXIT: ApplicationExit -> QEMU exits 0; RunTimeErrorUnknown -> exits 1. */
  semihost(0x18, (const void *)(uintptr_t)(ok ? 0x20026u : 0x20023u));
  for (;;) {
  }
}

static void fault(void) {
  pil_puts("PIL FAULT\n");
  pil_exit(0);
}

__attribute__((section(".vectors"), used)) static const void *const vectors[16] = {
    &_estack, (const void *)pil_reset, (const void *)fault, (const void *)fault,
    (const void *)fault, (const void *)fault, (const void *)fault, 0, 0, 0, 0,
    (const void *)fault, (const void *)fault, 0, (const void *)fault, (const void *)fault};

#define CPACR (*(volatile uint32_t *)0xE000ED88u)
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

void pil_reset(void) {
  memcpy(&_sdata, &_sidata, (size_t)((char *)&_edata - (char *)&_sdata));
  memset(&_sbss, 0, (size_t)((char *)&_ebss - (char *)&_sbss));
  CPACR |= 0xFu << 20; /* CP10, CP11 full access: the FPU */
  __asm__ volatile("dsb\n\tisb" ::: "memory");
  /* SysTick on the processor clock, free running; QEMU has no DWT cycle counter. */
  SYST_RVR = 0x00FFFFFFu;
  SYST_CVR = 0u;
  SYST_CSR = 0x5u;
  pil_exit(main() == 0);
}

uint32_t pil_ticks(void) { return SYST_CVR; }

uint32_t pil_elapsed(uint32_t before, uint32_t after) { return (before - after) & 0x00FFFFFFu; }

void pil_spin(uint32_t n) { /* exactly 2 instructions per iteration: subs, bne */
  __asm__ volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(n)::"cc");
}

static char hexd(unsigned v) { return (char)(v < 10 ? '0' + v : 'a' + v - 10); }

void pil_put_hex(uint32_t v, char end) {
  char b[10];
  for (int i = 0; i < 8; ++i) b[i] = hexd((v >> (28 - 4 * i)) & 0xFu);
  b[8] = end;
  b[9] = '\0';
  pil_puts(b);
}
