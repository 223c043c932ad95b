/* Host test of the OpenCR layer's IMU freshness (firmware/hal/opencr/hal_opencr.cpp) with
 * scripted stand-ins for millis() and cIMU::update(): cIMU::bConnected never goes false, so
 * a stalled or frozen IMU must be caught from update()'s "new sample" result and the raw
 * words. Exit 0 = pass. */
#include <Arduino.h>
#include <IMU.h>
#include <stdio.h>

#include "dynamixel_sdk_guarded.h"
extern "C" {
#include <usbd_cdc_interface.h>
}
#include "hal.h"
#include "hal_opencr.h"

static uint32_t now_ms = 1000;
static bool produce = true; /* update() computes a new sample */
static bool frozen = false; /* ...with unchanged raw words */
static int16_t counter = 0;

extern "C" {
uint32_t millis(void) { return now_ms; }
uint32_t micros(void) { return now_ms * 1000u; }
int32_t CDC_Itf_Write(uint8_t *, uint32_t) { return -1; } /* no host */
uint8_t drv_eeprom_read_byte(int) { return 0xFF; }
void drv_eeprom_write_byte(int, uint8_t) {}
uint16_t drv_eeprom_get_length(void) { return 0; }
uint8_t wdg_setup(uint32_t) { return 1; }
uint8_t wdg_refresh(void) { return 1; }
}
float getPowerInVoltage(void) { return 12.0f; }
void USBSerial::begin(uint32_t) {}
int USBSerial::available(void) { return 0; }
int USBSerial::read(void) { return -1; }
size_t USBSerial::write(const uint8_t *, size_t size) { return size; }
USBSerial::operator bool() { return false; }
USBSerial Serial;
cIMU::cIMU() : rpy(), gyroData(), gyroRaw(), accRaw(), bConnected(false) {}
uint8_t cIMU::begin(uint32_t) { return 0; }
uint16_t cIMU::update(uint32_t) {
  bConnected = true; /* as after begin(): set once, never cleared */
  if (!produce) return 0;
  if (!frozen) ++counter;
  accRaw[0] = (int16_t)(counter & 7); /* sensor noise in the low bits */
  gyroRaw[2] = (int16_t)(counter % 5);
  return 2500;
}
dynamixel::PortHandler *dynamixel::PortHandler::getPortHandler(const char *) { return 0; }
dynamixel::PacketHandler *dynamixel::PacketHandler::getPacketHandler(float) { return 0; }

static int failures;
#define CHECK(cond, msg)                                            \
  do {                                                              \
    if (!(cond)) {                                                  \
      failures++;                                                   \
      fprintf(stderr, "%s:%d: %s (t=%u ms)\n", __FILE__, __LINE__, msg, (unsigned)now_ms); \
    }                                                               \
  } while (0)

/* The sketch's loop: update every loop, the core reads at most every control period. */
static bool run_ms(uint32_t ms) {
  bool ok = true;
  hal_imu_t imu;
  for (uint32_t i = 0; i < ms; ++i) {
    now_ms++;
    balbot_opencr_update();
    ok = hal_imu_read(&imu);
  }
  return ok;
}

int main() {
  hal_imu_t imu;
  CHECK(!hal_imu_read(&imu), "ready before the first sample");
  CHECK(run_ms(100), "a live IMU reported not ready");
  produce = false; /* update() stops producing samples (bConnected stays true) */
  CHECK(run_ms(10), "not ready within 10 ms of the last sample");
  CHECK(!run_ms(30), "a stalled IMU still reported ready");
  produce = true;
  CHECK(run_ms(5), "not ready again once samples come back");
  frozen = true; /* samples keep coming, bit-identical: a dead sensor */
  CHECK(run_ms(20), "frozen flagged too early");
  CHECK(!run_ms(100), "a frozen IMU still reported ready");
  frozen = false;
  CHECK(run_ms(5), "not ready again once the raw words move");
  return failures ? 1 : 0;
}
