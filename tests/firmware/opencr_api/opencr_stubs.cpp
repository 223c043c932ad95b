/* Link-time stand-ins for the OpenCR core/library symbols the sketch uses, so the sketch's
 * own code can be linked and sized (arm-none-eabi-size) without the OpenCR core installed.
 * They do nothing: the image is measured, never run. */
#include <Arduino.h>
#include <IMU.h>
#include "dynamixel_sdk_guarded.h"
extern "C" {
#include <usbd_cdc_interface.h>
}

extern "C" {
uint32_t millis(void) { return 0; }
uint32_t micros(void) { return 0; }
int32_t CDC_Itf_Write(uint8_t *, uint32_t) { return -1; } /* no host */
uint8_t drv_eeprom_read_byte(int) { return 0xFF; }
void drv_eeprom_write_byte(int, uint8_t) {}
uint16_t drv_eeprom_get_length(void) { return 0; }
uint8_t wdg_setup(uint32_t) { return 1; }
uint8_t wdg_refresh(void) { return 1; }
}
float getPowerInVoltage(void) { return 0.0f; }
void USBSerial::begin(uint32_t) {}
int USBSerial::available(void) { return 0; }
int USBSerial::read(void) { return -1; }
size_t USBSerial::write(const uint8_t *, size_t size) { return size; }
USBSerial::operator bool() { return false; }
USBSerial Serial;
cIMU::cIMU() : rpy(), gyroData(), gyroRaw(), accRaw(), bConnected(false) {}
uint8_t cIMU::begin(uint32_t) { return 0; }
uint16_t cIMU::update(uint32_t) { return 0; }
dynamixel::PortHandler *dynamixel::PortHandler::getPortHandler(const char *) { return 0; }
dynamixel::PacketHandler *dynamixel::PacketHandler::getPacketHandler(float) { return 0; }

void setup();
void loop();
int main() {
  setup();
  for (;;) loop();
}
