#ifndef BALBOT_PIL_RT_H
#define BALBOT_PIL_RT_H
#include <stdint.h>
void pil_puts(const char *s);
void pil_exit(int ok);
uint32_t pil_ticks(void);                              /* SysTick current value (counts down) */
uint32_t pil_elapsed(uint32_t before, uint32_t after); /* ticks between two readings */
void pil_spin(uint32_t n);                             /* 2 n instructions, for calibration */
void pil_put_hex(uint32_t v, char end);
#endif
