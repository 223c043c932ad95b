/* Compiled twice by tests/firmware/test_opencr_core.py: against the real OpenCR core
 * (libraries, variant, cores/arduino) and against the stand-ins in tests/firmware/opencr_api/.
 * Every name and exact type the OpenCR layer (firmware/hal/opencr/hal_opencr.cpp) and its
 * tests rely on is taken here, so a stand-in that drifts from the real header fails to
 * compile in one of the two builds. Values of macros are the real core's (wiring_constants.h,
 * hw/def.h). Nothing here runs. */
#include <Arduino.h>
#include <EEPROM.h>
#include <IMU.h>

#include "dynamixel_sdk_guarded.h"
extern "C" {
#include <usbd_cdc_interface.h>
}
#include <wdg.h>

#ifndef min
#error min is a macro in the real Arduino.h
#endif
#if !defined(max) || !defined(abs) || !defined(constrain) || !defined(sq) || !defined(bit)
#error max/abs/constrain/sq/bit are macros in the real Arduino.h
#endif
#if !defined(radians) || !defined(degrees) || !defined(lowByte) || !defined(highByte)
#error radians/degrees/lowByte/highByte are macros in the real Arduino.h
#endif
#if !defined(millis) || !defined(UNUSED)
#error millis (hw/driver/delay.h) and UNUSED are macros in the real core
#endif
#if DEFAULT != 1 || CHANGE != 2 || FALLING != 3 || RISING != 4 || TRUE != 1 || FALSE != 0
#error wiring_constants.h / def.h values
#endif
#if HIGH != 1 || LOW != 0
#error HIGH/LOW
#endif

namespace {
/* macro behaviour as written in wiring_constants.h */
static_assert(constrain(5, 0, 3) == 3 && constrain(-1, 0, 3) == 0, "constrain");
static_assert(abs(-4) == 4 && sq(3) == 9 && bit(4) == 16UL, "abs/sq/bit");
static_assert(min(2, 3) == 2 && max(2, 3) == 3, "min/max");
static_assert(SET == 1 && RESET == 0, "FlagStatus");

/* functions: exact signatures */
int32_t (*const cdc_write)(uint8_t *, uint32_t) = &CDC_Itf_Write;
uint32_t (*const hal_tick)(void) = &HAL_GetTick;
uint32_t (*const us)(void) = &micros;
float (*const vin)(void) = &getPowerInVoltage;

/* USBSerial */
void (USBSerial::*const ser_begin)(uint32_t) = &USBSerial::begin;
int (USBSerial::*const ser_available)(void) = &USBSerial::available;
int (USBSerial::*const ser_read)(void) = &USBSerial::read;
size_t (USBSerial::*const ser_write)(const uint8_t *, size_t) = &USBSerial::write;
USBSerial *const ser = &Serial;

/* cIMU */
uint8_t (cIMU::*const imu_begin)(uint32_t) = &cIMU::begin;
uint16_t (cIMU::*const imu_update)(uint32_t) = &cIMU::update;
float (cIMU::*const imu_rpy)[3] = &cIMU::rpy;
int16_t (cIMU::*const imu_gyro)[3] = &cIMU::gyroData;
int16_t (cIMU::*const imu_gyro_raw)[3] = &cIMU::gyroRaw;
int16_t (cIMU::*const imu_acc_raw)[3] = &cIMU::accRaw;
int16_t (cIMU::*const imu_acc)[3] = &cIMU::accData;
bool cIMU::*const imu_connected = &cIMU::bConnected;

/* DynamixelSDK */
using dynamixel::PacketHandler;
using dynamixel::PortHandler;
PortHandler *(*const get_port)(const char *) = &PortHandler::getPortHandler;
PacketHandler *(*const get_packet)(float) = &PacketHandler::getPacketHandler;
bool (PortHandler::*const open_port)() = &PortHandler::openPort;
void (PortHandler::*const close_port)() = &PortHandler::closePort;
void (PortHandler::*const packet_timeout)(double) = &PortHandler::setPacketTimeout;
bool (PortHandler::*const set_baud)(const int) = &PortHandler::setBaudRate;
int (PacketHandler::*const rd1)(PortHandler *, uint8_t, uint16_t, uint8_t *, uint8_t *) =
    &PacketHandler::read1ByteTxRx;
int (PacketHandler::*const rd2)(PortHandler *, uint8_t, uint16_t, uint16_t *, uint8_t *) =
    &PacketHandler::read2ByteTxRx;
int (PacketHandler::*const wr1)(PortHandler *, uint8_t, uint16_t, uint8_t, uint8_t *) =
    &PacketHandler::write1ByteTxRx;
int (PacketHandler::*const wr2)(PortHandler *, uint8_t, uint16_t, uint16_t, uint8_t *) =
    &PacketHandler::write2ByteTxRx;
int (PacketHandler::*const rx)(PortHandler *, uint8_t, uint16_t, uint8_t *, uint8_t *) =
    &PacketHandler::readRx;
int (PacketHandler::*const srd)(PortHandler *, uint16_t, uint16_t, uint8_t *, uint16_t) =
    &PacketHandler::syncReadTx;
int (PacketHandler::*const swr)(PortHandler *, uint16_t, uint16_t, uint8_t *, uint16_t) =
    &PacketHandler::syncWriteTxOnly;
static_assert(COMM_SUCCESS == 0, "COMM_SUCCESS");

/* EEPROM library and its driver */
uint8_t (*const ee_rd)(int) = &drv_eeprom_read_byte;
void (*const ee_wr)(int, uint8_t) = &drv_eeprom_write_byte;
uint16_t (*const ee_len)(void) = &drv_eeprom_get_length;
uint8_t (EEPROMClass::*const ee_read)(int) = &EEPROMClass::read;
void (EEPROMClass::*const ee_update)(int, uint8_t) = &EEPROMClass::update;
void (EEPROMClass::*const ee_write)(int, uint8_t) = &EEPROMClass::write;
/* the IWDG driver (hw/driver/wdg.h; BOOL is hw/def.h's uint8_t) */
uint8_t (*const wdg_set)(uint32_t) = &wdg_setup;
uint8_t (*const wdg_ref)(void) = &wdg_refresh;
uint16_t (EEPROMClass::*const ee_length)() = &EEPROMClass::length;
EEPROMClass *const ee = &EEPROM;
}  // namespace

/* keep the pointers "used" for -Wunused */
void balbot_decls_touch(void);
void balbot_decls_touch(void) {
  (void)cdc_write; (void)hal_tick; (void)us; (void)vin; (void)ser_begin; (void)ser_available;
  (void)ser_read; (void)ser_write; (void)ser; (void)imu_begin; (void)imu_update; (void)imu_rpy;
  (void)imu_gyro; (void)imu_gyro_raw; (void)imu_acc_raw; (void)imu_acc; (void)imu_connected; (void)get_port;
  (void)get_packet; (void)open_port; (void)close_port; (void)set_baud; (void)rd1; (void)rd2;
  (void)wr1; (void)wr2; (void)rx; (void)srd; (void)swr; (void)ee_rd; (void)ee_wr; (void)ee_len;
  (void)ee_read; (void)ee_update; (void)ee_write; (void)ee_length; (void)ee; (void)wdg_set;
  (void)wdg_ref; (void)packet_timeout;
}
