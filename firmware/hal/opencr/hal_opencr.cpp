/* balbot OpenCR board layer (firmware/core/hal.h on the OpenCR 1.5.x Arduino core).
 *
 * IMU: the IMU library's cIMU, rpy[] in degrees (0 roll, 1 pitch), gyroData[] raw LSB.
 * Servos: DynamixelSDK on Serial3 (the port name is ignored on the OpenCR; openPort()
 * switches the bus power), Protocol 2.0 at BALBOT_DXL_BAUD. The loop uses the packet
 * handler's sync read / sync write primitives directly with static buffers: the SDK's
 * GroupSyncRead/GroupSyncWrite re-allocate their parameter buffers on every call, and a
 * servo that does not answer must cost one bus timeout, not one per remaining servo.
 * Host: USB CDC `Serial`; writes only what fits the TX buffer (the core checks
 * hal_serial_tx_free() first), because a full buffer makes Serial.write busy-wait. */
#include <Arduino.h>
#include <IMU.h>

#include "dynamixel_sdk_guarded.h"

#include <string.h>

#include "balbot_config.h"
#include "hal.h"
#include "hal_opencr.h"

/* OpenCR core (variants/OpenCR/hw/usb_cdc/usbd_cdc_interface.c): free bytes of the 2 KB
 * USB CDC TX ring. Not in a public header; if a core version makes it static, this fails
 * to link (loudly) rather than letting Serial.write busy-wait. */
extern "C" uint32_t CDC_Itf_TxAvailable(void);

namespace {

/* XM430 control table, Protocol 2.0 */
const uint16_t ADDR_RETURN_DELAY = 9;
const uint16_t ADDR_OPERATING_MODE = 11;
const uint16_t ADDR_TORQUE_ENABLE = 64;
const uint16_t ADDR_GOAL_VELOCITY = 104;
const uint16_t ADDR_GOAL_POSITION = 116;
const uint16_t ADDR_PRESENT_VELOCITY = 128; /* 4 bytes, then present position at 132 */
const uint16_t READ_LEN = 8;
const uint8_t MODE_VELOCITY = 1;
const uint8_t MODE_POSITION = 3;

const uint8_t IDS[HAL_NUM_MOTORS] = {BALBOT_DXL_ID_WHEEL_L, BALBOT_DXL_ID_WHEEL_R,
                                     BALBOT_DXL_ID_KNEE_L, BALBOT_DXL_ID_KNEE_R};

cIMU imu;
dynamixel::PortHandler *port = 0;
dynamixel::PacketHandler *packet = 0;
bool bus_ok = false;

void put32(uint8_t *b, int32_t v) {
  const uint32_t u = (uint32_t)v;
  b[0] = (uint8_t)u;
  b[1] = (uint8_t)(u >> 8);
  b[2] = (uint8_t)(u >> 16);
  b[3] = (uint8_t)(u >> 24);
}

int32_t get32(const uint8_t *b) {
  return (int32_t)((uint32_t)b[0] | ((uint32_t)b[1] << 8) | ((uint32_t)b[2] << 16) |
                   ((uint32_t)b[3] << 24));
}

/* One SYNC WRITE of 4-byte values to two servos. */
bool write_pair(uint16_t addr, uint8_t id0, int32_t v0, uint8_t id1, int32_t v1) {
  uint8_t param[2 * 5];
  param[0] = id0;
  put32(param + 1, v0);
  param[5] = id1;
  put32(param + 6, v1);
  return packet->syncWriteTxOnly(port, addr, 4, param, sizeof param) == COMM_SUCCESS;
}

}  // namespace

extern "C" {

void balbot_opencr_setup(void) {
  Serial.begin(115200); /* USB CDC: the baud rate is ignored */
  imu.begin(2 * BALBOT_CONTROL_RATE_HZ); /* blocks ~2.7 s calibrating: board must be still */

  port = dynamixel::PortHandler::getPortHandler(""); /* Serial3 on the OpenCR */
  packet = dynamixel::PacketHandler::getPacketHandler(BALBOT_DXL_PROTOCOL);
  bus_ok = port->openPort() && port->setBaudRate(BALBOT_DXL_BAUD);
  if (!bus_ok) return; /* every motor call then fails: the core reports motor_missing */
  /* EEPROM items are writable only with torque off; boot leaves the robot limp anyway. */
  for (int i = 0; i < HAL_NUM_MOTORS; ++i) {
    uint8_t err = 0;
    packet->write1ByteTxRx(port, IDS[i], ADDR_TORQUE_ENABLE, 0, &err);
    packet->write1ByteTxRx(port, IDS[i], ADDR_RETURN_DELAY, BALBOT_DXL_RETURN_DELAY, &err);
    packet->write1ByteTxRx(port, IDS[i], ADDR_OPERATING_MODE,
                           i < 2 ? MODE_VELOCITY : MODE_POSITION, &err);
  }
}

void balbot_opencr_update(void) { imu.update(); }

uint64_t hal_time_us(void) {
  /* micros() wraps every 71.6 min; extend it (called every loop, far more often). */
  static uint32_t last = 0;
  static uint64_t high = 0;
  const uint32_t now = micros();
  if (now < last) high += (uint64_t)1 << 32;
  last = now;
  return high | now;
}

bool hal_imu_read(hal_imu_t *out) {
  if (!imu.bConnected) return false;
  for (int i = 0; i < 3; ++i) {
    out->rpy_deg[i] = imu.rpy[i];
    out->gyro_raw[i] = imu.gyroData[i];
  }
  return true;
}

bool hal_motors_read(hal_motors_t *out) {
  memset(out, 0, sizeof *out);
  if (!bus_ok) return false;
  uint8_t ids[HAL_NUM_MOTORS];
  memcpy(ids, IDS, sizeof ids);
  if (packet->syncReadTx(port, ADDR_PRESENT_VELOCITY, READ_LEN, ids, HAL_NUM_MOTORS) !=
      COMM_SUCCESS)
    return false;
  for (int i = 0; i < HAL_NUM_MOTORS; ++i) {
    uint8_t data[READ_LEN];
    uint8_t err = 0;
    /* The servos answer in ID-list order; after a silent one, stop: waiting for the others
     * would cost a bus timeout each. */
    if (packet->readRx(port, IDS[i], READ_LEN, data, &err) != COMM_SUCCESS) break;
    out->present_velocity[i] = get32(data);
    out->present_position[i] = get32(data + 4);
    out->hw_error[i] = err; /* status packet error byte; bit 7: hardware alert */
    out->ok_mask |= (uint8_t)(1u << i);
  }
  return out->ok_mask == (1u << HAL_NUM_MOTORS) - 1u;
}

bool hal_motors_write(const int32_t wheel_goal_velocity[2], const int32_t knee_goal_position[2]) {
  if (!bus_ok) return false;
  const bool w = write_pair(ADDR_GOAL_VELOCITY, IDS[HAL_WHEEL_L], wheel_goal_velocity[0],
                            IDS[HAL_WHEEL_R], wheel_goal_velocity[1]);
  const bool k = write_pair(ADDR_GOAL_POSITION, IDS[HAL_KNEE_L], knee_goal_position[0],
                            IDS[HAL_KNEE_R], knee_goal_position[1]);
  return w && k;
}

bool hal_motors_torque(bool wheels_on, bool knees_on) {
  if (!bus_ok) return false;
  uint8_t param[HAL_NUM_MOTORS * 2];
  for (int i = 0; i < HAL_NUM_MOTORS; ++i) {
    param[2 * i] = IDS[i];
    param[2 * i + 1] = (i < 2 ? wheels_on : knees_on) ? 1 : 0;
  }
  return packet->syncWriteTxOnly(port, ADDR_TORQUE_ENABLE, 1, param, sizeof param) == COMM_SUCCESS;
}

size_t hal_serial_read(uint8_t *buf, size_t max) {
  size_t n = 0;
  while (n < max && Serial.available() > 0) buf[n++] = (uint8_t)Serial.read();
  return n;
}

size_t hal_serial_tx_free(void) {
  if (!Serial) return 0; /* no host (DTR not set): the CDC layer would drop the bytes */
  const uint32_t avail = CDC_Itf_TxAvailable();
  return avail > 0 ? avail - 1u : 0u; /* CDC_Itf_Write refuses length >= available */
}

size_t hal_serial_write(const uint8_t *buf, size_t len) {
  if (len > hal_serial_tx_free()) return 0; /* never let Serial.write wait for room */
  return Serial.write(buf, len);
}

float hal_battery_voltage(void) { return getPowerInVoltage(); }

}  // extern "C"
