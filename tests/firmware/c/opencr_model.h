/* Behavioural stand-ins for the OpenCR core / IMU / DynamixelSDK symbols the OpenCR layer
 * links against (declared by tests/firmware/opencr_api/, which are checked against the real
 * headers). They model what the real ones do, as far as the layer depends on it:
 * - the clock (HAL_GetTick / micros) advances only when the model says so;
 * - getPortHandler returns a handler on "Serial3" whose constructor switches the Dynamixel
 *   power off, openPort() switches it on and takes 1.1 s, setBaudRate() another 0.1 s
 *   (OpenCR libraries/DynamixelSDK port_handler_arduino.cpp);
 * - four XM430 control tables answer Protocol 2.0 calls; an EEPROM item (address < 64) is
 *   refused with torque on (status error 7, access error; e-manual: "Data in the EEPROM Area
 *   can only be written when the value of Torque Enable(64) is cleared to 0");
 * - CDC_Itf_Write: all or nothing (0 when length >= free slots of the 2048 B ring, -1 with no
 *   host), as usbd_cdc_interface.c. */
#ifndef BALBOT_OPENCR_MODEL_H
#define BALBOT_OPENCR_MODEL_H
#include <stdint.h>

struct model_servo {
  uint8_t id;
  uint8_t ct[256];
  int eeprom_writes;        /* accepted writes to an EEPROM item */
  int eeprom_refused;       /* EEPROM writes refused (torque on) */
  uint32_t first_packet_ms; /* clock of the first packet addressed to it (0: none yet) */
};
struct model_state {
  uint64_t now_us;
  bool power_on;            /* Dynamixel bus power (switched by the port handler) */
  uint32_t power_on_ms;     /* clock when openPort switched it on */
  uint32_t baud_set_ms;     /* clock when setBaudRate returned */
  int port_handlers;        /* getPortHandler calls */
  model_servo servo[4];
  bool host;                /* a host has the USB port open */
  uint32_t usb_used;        /* bytes in the 2048 B CDC TX ring */
  uint32_t usb_accepted, usb_refused;
  float rpy[3];
  int16_t gyro[3];
  int16_t acc[3];           /* cIMU::accData */
  uint8_t eeprom[4096];     /* drv_eeprom_* (the EEPROM library's flash emulation) */
  unsigned eeprom_byte_writes;
  uint32_t iwdg_reload;     /* wdg_setup's reload (ms); 0: not started */
  unsigned iwdg_refreshes;
  double packet_timeout_ms; /* the port handler's setPacketTimeout(double) */
};
extern model_state model;
void model_reset(const uint8_t ids[4]);
model_servo *model_find(uint8_t id);
uint32_t model_get(const model_servo *s, uint16_t addr, int len);
void model_set(model_servo *s, uint16_t addr, int len, uint32_t v);
#endif
