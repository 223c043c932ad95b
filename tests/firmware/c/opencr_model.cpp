/* See opencr_model.h. */
#include "opencr_model.h"

#include <Arduino.h>
#include <EEPROM.h>
#include <IMU.h>
#include <string.h>

#include "dynamixel_sdk_guarded.h"
extern "C" {
#include <usbd_cdc_interface.h>
}
#include <wdg.h>

model_state model;

namespace {
const uint16_t TORQUE = 64;
const uint8_t ACCESS_ERROR = 7; /* Protocol 2.0 status error: access error */
const uint32_t USB_RING = 2048; /* APP_TX_DATA_SIZE */

uint32_t now_ms() { return (uint32_t)(model.now_us / 1000u); }

void touch(model_servo *s) {
  if (s->first_packet_ms == 0) s->first_packet_ms = now_ms() ? now_ms() : 1;
}

int write_item(uint8_t id, uint16_t addr, int len, uint32_t v, uint8_t *error) {
  if (!model.power_on) return -3001; /* COMM_RX_TIMEOUT: no servo answers unpowered */
  model_servo *s = model_find(id);
  if (!s) return -3001;
  touch(s);
  if (addr < TORQUE && s->ct[TORQUE]) {
    s->eeprom_refused++;
    if (error) *error = ACCESS_ERROR;
    return COMM_SUCCESS; /* a status packet came back, with its error byte set */
  }
  if (addr < TORQUE) s->eeprom_writes++;
  model_set(s, addr, len, v);
  if (error) *error = 0;
  return COMM_SUCCESS;
}

class ModelPort : public dynamixel::PortHandler {
 public:
  ModelPort() { model.power_on = false; } /* the real constructor switches the power off */
  bool openPort() {
    model.power_on = true;
    model.power_on_ms = now_ms();
    model.now_us += 1100000u; /* delay(1000) + delay(100) in openPort */
    return true;
  }
  void closePort() { model.power_on = false; }
  void setPacketTimeout(uint16_t) {}
  void setPacketTimeout(double msec) { model.packet_timeout_ms = msec; }
  bool setBaudRate(const int) {
    model.now_us += 100000u; /* delay(100) */
    model.baud_set_ms = now_ms();
    return true;
  }
};

class ModelPacket : public dynamixel::PacketHandler {
 public:
  uint16_t sync_addr, sync_len;
  int read1ByteTxRx(dynamixel::PortHandler *, uint8_t id, uint16_t address, uint8_t *data,
                    uint8_t *error) {
    model_servo *s = model.power_on ? model_find(id) : 0;
    if (!s) return -3001;
    touch(s);
    *data = (uint8_t)model_get(s, address, 1);
    if (error) *error = 0;
    return COMM_SUCCESS;
  }
  int read2ByteTxRx(dynamixel::PortHandler *, uint8_t id, uint16_t address, uint16_t *data,
                    uint8_t *error) {
    model_servo *s = model.power_on ? model_find(id) : 0;
    if (!s) return -3001;
    touch(s);
    *data = (uint16_t)model_get(s, address, 2);
    if (error) *error = 0;
    return COMM_SUCCESS;
  }
  int write1ByteTxRx(dynamixel::PortHandler *, uint8_t id, uint16_t address, uint8_t data,
                     uint8_t *error) {
    return write_item(id, address, 1, data, error);
  }
  int write2ByteTxRx(dynamixel::PortHandler *, uint8_t id, uint16_t address, uint16_t data,
                     uint8_t *error) {
    return write_item(id, address, 2, data, error);
  }
  int ping(dynamixel::PortHandler *, uint8_t id, uint16_t *model_number, uint8_t *error) {
    model_servo *s = model.power_on ? model_find(id) : 0;
    if (!s) return -3001;
    touch(s);
    *model_number = (uint16_t)model_get(s, 0, 2);
    if (error) *error = 0;
    return COMM_SUCCESS;
  }
  int reboot(dynamixel::PortHandler *, uint8_t id, uint8_t *error) {
    model_servo *s = model.power_on ? model_find(id) : 0;
    if (!s) return -3001;
    memset(s->ct + TORQUE, 0, sizeof s->ct - TORQUE); /* RAM back to its defaults */
    model_set(s, 76, 2, 1920);
    model_set(s, 78, 2, 100);
    if (error) *error = 0;
    return COMM_SUCCESS;
  }
  int readTxRx(dynamixel::PortHandler *, uint8_t id, uint16_t address, uint16_t length,
               uint8_t *data, uint8_t *error) {
    model_servo *s = model.power_on ? model_find(id) : 0;
    if (!s) return -3001;
    touch(s);
    memcpy(data, s->ct + address, length);
    if (error) *error = 0;
    return COMM_SUCCESS;
  }
  int writeTxRx(dynamixel::PortHandler *, uint8_t id, uint16_t address, uint16_t length,
                uint8_t *data, uint8_t *error) {
    for (uint16_t k = 0; k < length; k += 4u) {
      const int n = length - k < 4 ? length - k : 4;
      uint32_t v = 0;
      for (int i = 0; i < n; ++i) v |= (uint32_t)data[k + i] << (8 * i);
      const int r = write_item(id, (uint16_t)(address + k), n, v, error);
      if (r != COMM_SUCCESS) return r;
    }
    return COMM_SUCCESS;
  }
  int syncReadTx(dynamixel::PortHandler *, uint16_t start_address, uint16_t data_length,
                 uint8_t *, uint16_t) {
    if (!model.power_on) return -1001; /* COMM_PORT_BUSY stands for "nothing sent" */
    sync_addr = start_address;
    sync_len = data_length;
    return COMM_SUCCESS;
  }
  int readRx(dynamixel::PortHandler *, uint8_t id, uint16_t length, uint8_t *data,
             uint8_t *error) {
    model_servo *s = model.power_on ? model_find(id) : 0;
    if (!s || length != sync_len) return -3001;
    memcpy(data, s->ct + sync_addr, length);
    if (error) *error = 0;
    return COMM_SUCCESS;
  }
  int syncWriteTxOnly(dynamixel::PortHandler *, uint16_t start_address, uint16_t data_length,
                      uint8_t *param, uint16_t param_length) {
    if (!model.power_on) return COMM_SUCCESS; /* nobody hears it */
    for (uint16_t k = 0; k + data_length < param_length + 1u; k += 1u + data_length) {
      model_servo *s = model_find(param[k]);
      if (!s) continue;
      touch(s);
      if (start_address < TORQUE && s->ct[TORQUE]) continue;
      memcpy(s->ct + start_address, param + k + 1, data_length);
    }
    return COMM_SUCCESS;
  }
};
ModelPacket the_packet;
}  // namespace

void model_reset(const uint8_t ids[4]) {
  memset(&model, 0, sizeof model);
  model.now_us = 1000u;
  model.power_on = true; /* until a port handler is constructed */
  for (int i = 0; i < 4; ++i) {
    model_servo *s = &model.servo[i];
    s->id = ids[i];
    s->ct[7] = ids[i];
    s->ct[9] = 250;                /* Return Delay Time factory default */
    s->ct[11] = 3;                 /* Operating Mode factory default: position */
    model_set(s, 76, 2, 1920);     /* Velocity I Gain default */
    model_set(s, 78, 2, 100);      /* Velocity P Gain default */
    model_set(s, 0, 2, 1020);      /* Model Number: XM430-W350 */
    s->ct[6] = 48;                 /* Firmware Version */
    model_set(s, 44, 4, 350);      /* Velocity Limit default */
    model_set(s, 48, 4, 4095);     /* Max Position Limit default */
    s->ct[TORQUE] = 1;             /* left on by the previous program */
  }
}

model_servo *model_find(uint8_t id) {
  for (int i = 0; i < 4; ++i)
    if (model.servo[i].id == id) return &model.servo[i];
  return 0;
}

uint32_t model_get(const model_servo *s, uint16_t addr, int len) {
  uint32_t v = 0;
  for (int i = 0; i < len; ++i) v |= (uint32_t)s->ct[addr + i] << (8 * i);
  return v;
}

void model_set(model_servo *s, uint16_t addr, int len, uint32_t v) {
  for (int i = 0; i < len; ++i) s->ct[addr + i] = (uint8_t)(v >> (8 * i));
}

extern "C" {
uint32_t HAL_GetTick(void) { return now_ms(); }
uint32_t micros(void) { return (uint32_t)model.now_us; }
int32_t CDC_Itf_Write(uint8_t *, uint32_t length) {
  if (!model.host) return -1;
  if (length >= USB_RING - model.usb_used) {
    model.usb_refused++;
    return 0;
  }
  model.usb_used += length;
  model.usb_accepted += length;
  return (int32_t)length;
}
}
uint8_t drv_eeprom_read_byte(int addr) {
  return addr >= 0 && addr < 4096 ? model.eeprom[addr] : 0u;
}
void drv_eeprom_write_byte(int index, uint8_t data_in) {
  if (index < 0 || index >= 4096) return;
  model.eeprom[index] = data_in;
  model.eeprom_byte_writes++;
}
uint16_t drv_eeprom_get_length(void) { return 4096; } /* NB_OF_VAR, after drv_eeprom_init */
extern "C" uint8_t wdg_setup(uint32_t reload_time) {
  model.iwdg_reload = reload_time;
  return 1;
}
extern "C" uint8_t wdg_refresh(void) {
  model.iwdg_refreshes++;
  return model.iwdg_reload != 0;
}
float getPowerInVoltage(void) { return 12.0f; }
void USBSerial::begin(uint32_t) {}
int USBSerial::available(void) { return 0; }
int USBSerial::read(void) { return -1; }
/* the real one busy-waits up to 100 ms on a full ring and returns 0 with no host */
size_t USBSerial::write(const uint8_t *, size_t size) {
  if (!model.host) return 0;
  if (size >= USB_RING - model.usb_used) {
    model.now_us += 100000u;
    return 0;
  }
  model.usb_used += (uint32_t)size;
  return size;
}
USBSerial::operator bool() { return model.host; }
USBSerial Serial;
cIMU::cIMU() : rpy(), gyroData(), gyroRaw(), accData(), accRaw(), bConnected(false) {}
uint8_t cIMU::begin(uint32_t) {
  bConnected = true;
  model.now_us += 2700000u; /* gyro calibration */
  return 0;
}
uint16_t cIMU::update(uint32_t) {
  for (int i = 0; i < 3; ++i) {
    rpy[i] = model.rpy[i];
    gyroData[i] = model.gyro[i];
    accData[i] = model.acc[i];
    gyroRaw[i] = (int16_t)(model.gyro[i] + (int16_t)(model.now_us / 1000u % 3)); /* noise */
    accRaw[i] = (int16_t)(model.now_us / 1000u % 5);
  }
  return 2500;
}
dynamixel::PortHandler *dynamixel::PortHandler::getPortHandler(const char *) {
  model.port_handlers++;
  return new ModelPort();
}
dynamixel::PacketHandler *dynamixel::PacketHandler::getPacketHandler(float) {
  return &the_packet;
}
