/* Declarations of the few OpenCR Arduino core APIs balbot's OpenCR layer uses, so CI can
 * compile firmware/hal/opencr against them without the OpenCR core installed.
 * Declarations only (signatures as in ROBOTIS-GIT/OpenCR 1.5.x), no implementation. */
#ifndef BALBOT_TEST_ARDUINO_H
#define BALBOT_TEST_ARDUINO_H

#include <stddef.h>
#include <stdint.h>

/* Arduino.h's function-like macros: the reason DynamixelSDK.h needs a guard. */
#define min(a, b) ((a) < (b) ? (a) : (b))
#define max(a, b) ((a) > (b) ? (a) : (b))

extern "C" {
uint32_t millis(void);
uint32_t micros(void);
}
float getPowerInVoltage(void); /* variants/OpenCR/variant.h */

class USBSerial {
 public:
  void begin(uint32_t baud_count);
  int available(void);
  int read(void);
  size_t write(const uint8_t *buffer, size_t size);
  operator bool();
};
extern USBSerial Serial;

#endif
