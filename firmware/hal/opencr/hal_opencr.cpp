/* balbot OpenCR board layer (firmware/core/hal.h on the OpenCR 1.5.x Arduino core).
 *
 * IMU: the IMU library's cIMU, rpy[] in degrees (0 roll, 1 pitch), gyroData[] raw LSB.
 * cIMU::bConnected is set once, in begin(), and never cleared: it says nothing about a
 * sensor that stops later. cIMU::update() returns non-zero only when it computed a new
 * sample (its time gate, 1/hz, passed); it reads the sensor without checking it answered.
 * So hal_imu_read() reports not-ready when update() has produced no new sample for
 * IMU_STALE_MS, or when the raw accelerometer and gyro words have not changed at all for
 * IMU_FROZEN_SAMPLES samples (sensor noise makes that impossible for a live sensor).
 * Servos: DynamixelSDK on Serial3 (the port name is ignored on the OpenCR; openPort()
 * switches the bus power), Protocol 2.0 at BALBOT_DXL_BAUD. The loop uses the packet
 * handler's sync read / sync write primitives directly: the SDK's GroupSyncRead /
 * GroupSyncWrite delete[]/new[] their parameter buffer whenever a parameter changes (every
 * period here), and a servo that does not answer must cost one bus timeout, not one per
 * remaining servo. Not heap-free, though: Protocol2PacketHandler::readRx malloc()s and
 * free()s its receive buffer on every call (once per servo per group read); only the
 * parameter buffers here are on the stack.
 * Bus timeout of a silent servo: syncReadTx sets the port handler's packet timeout to
 * (11 + READ_LEN) * 4 bytes * 10 bit times + 2 * LATENCY_TIMER + 2 ms, counted in millis().
 * LATENCY_TIMER is 4 ms in the ROBOTIS copies checked (OpenCR libraries/DynamixelSDK and
 * DynamixelSDK c++/src port_handler_arduino.cpp): ~11 ms at 1 Mbit/s; a port handler with
 * 16 ms (seen in other copies of that file) makes it ~35 ms. So right after syncReadTx the
 * timeout is set again, to HAL_MOTORS_READ_TIMEOUT_MS (setPacketTimeout(double msec): the
 * USB latency timer is no part of the OpenCR's UART): a silent servo costs 2-3 ms, within
 * one control period. The core's read back-off (balbot.c read_motors) keeps the rate too.
 * Parameters: hal_nv_* on the core's EEPROM library (param_store.c writes only on a host
 * command in mode idle).
 * Host: USB CDC. Reads through `Serial`; writes through the core's public, non-blocking
 * CDC_Itf_Write (variants/OpenCR/hw/usb_cdc/usbd_cdc_interface.h), which takes the whole
 * buffer or nothing: 0 when it does not fit the 2 KB TX ring, -1 when no host is attached.
 * Not Serial.write: that busy-waits up to 100 ms when the ring is full. (The ring's free
 * space, CDC_Itf_TxAvailable, is static in the core: calling it linked to address 0.) */
#include <Arduino.h>
#include <EEPROM.h>
#include <IMU.h>

#include "dynamixel_sdk_guarded.h"

#include <string.h>

#include "balbot_config.h"
#include "balbot_proto.h"
#include "balbot_xm430.h"
#include "hal.h"
#include "hal_opencr.h"

extern "C" {
#include <usbd_cdc_interface.h> /* a C header without extern "C" of its own */
}
#include <wdg.h> /* the core's IWDG driver (variants/OpenCR/hw/driver/wdg.c) */

namespace {

/* XM430 control table, Protocol 2.0: balbot_xm430.h, generated from codegen/xm430.toml */
const uint16_t ADDR_RETURN_DELAY = XM430_ADDR_RETURN_DELAY_TIME;
const uint16_t ADDR_OPERATING_MODE = XM430_ADDR_OPERATING_MODE;
const uint16_t ADDR_TORQUE_ENABLE = XM430_ADDR_TORQUE_ENABLE;
const uint16_t ADDR_VELOCITY_I_GAIN = XM430_ADDR_VELOCITY_I_GAIN; /* RAM, 2 bytes */
const uint16_t ADDR_VELOCITY_P_GAIN = XM430_ADDR_VELOCITY_P_GAIN; /* RAM, 2 bytes */
const uint16_t ADDR_GOAL_VELOCITY = XM430_ADDR_GOAL_VELOCITY;
const uint16_t ADDR_GOAL_POSITION = XM430_ADDR_GOAL_POSITION;
const uint16_t ADDR_PRESENT_VELOCITY = XM430_ADDR_PRESENT_VELOCITY; /* then present position */
const uint16_t READ_LEN = XM430_SIZE_PRESENT_VELOCITY + XM430_SIZE_PRESENT_POSITION;
/* one sync read covers present velocity and present position (C++98: no static_assert) */
typedef char present_fields_adjacent[XM430_ADDR_PRESENT_POSITION == XM430_ADDR_PRESENT_VELOCITY +
                                                                   XM430_SIZE_PRESENT_VELOCITY
                                         ? 1 : -1];
const uint8_t MODE_VELOCITY = XM430_OPERATING_MODE_VELOCITY;
const uint8_t MODE_POSITION = XM430_OPERATING_MODE_POSITION;

/* IMU freshness (see the top of this file). update() computes at 2 * control rate. */
const uint32_t IMU_STALE_MS = 20;        /* 40 IMU samples (begin(2 * rate)) at 200 Hz */
const uint32_t IMU_FROZEN_SAMPLES = 40;  /* 100 ms of bit-identical raw samples */

const uint8_t IDS[HAL_NUM_MOTORS] = {BALBOT_DXL_ID_WHEEL_L, BALBOT_DXL_ID_WHEEL_R,
                                     BALBOT_DXL_ID_KNEE_L, BALBOT_DXL_ID_KNEE_R};

cIMU imu;
dynamixel::PortHandler *port = 0;
dynamixel::PacketHandler *packet = 0;
bool bus_ok = false;

bool imu_seen = false;        /* update() has produced a sample since boot */
uint32_t imu_fresh_ms = 0;    /* millis() of the last new sample */
uint32_t imu_same = 0;        /* consecutive new samples with unchanged raw words */
int16_t imu_raw_prev[6];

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

/* An EEPROM item (Return Delay Time, Operating Mode): read it first and write only when it
 * differs, so a boot does not wear the servo's EEPROM. Writable only with torque off. */
bool set_eeprom1(uint8_t id, uint16_t addr, uint8_t want) {
  uint8_t have = 0, err = 0;
  if (packet->read1ByteTxRx(port, id, addr, &have, &err) == COMM_SUCCESS && err == 0 &&
      have == want)
    return true;
  err = 0;
  return packet->write1ByteTxRx(port, id, addr, want, &err) == COMM_SUCCESS && err == 0;
}

}  // namespace

extern "C" {

void balbot_opencr_setup(void) {
  Serial.begin(115200); /* USB CDC: the baud rate is ignored */
  imu.begin(2 * BALBOT_CONTROL_RATE_HZ); /* blocks ~2.7 s calibrating: board must be still */

  /* Serial3 on the OpenCR; the SDK new()s it and its constructor switches the bus power
   * off: one handler per boot, never a second */
  if (port == 0) port = dynamixel::PortHandler::getPortHandler("");
  packet = dynamixel::PacketHandler::getPacketHandler(BALBOT_DXL_PROTOCOL);
  bus_ok = port->openPort() && port->setBaudRate(BALBOT_DXL_BAUD);
  if (!bus_ok) return; /* every motor call then fails: the core reports motor_missing */
  /* EEPROM items are writable only with torque off; boot leaves the robot limp anyway. */
  for (int i = 0; i < HAL_NUM_MOTORS; ++i) {
    uint8_t err = 0;
    packet->write1ByteTxRx(port, IDS[i], ADDR_TORQUE_ENABLE, 0, &err);
    set_eeprom1(IDS[i], ADDR_RETURN_DELAY, BALBOT_DXL_RETURN_DELAY);
    set_eeprom1(IDS[i], ADDR_OPERATING_MODE, i < 2 ? MODE_VELOCITY : MODE_POSITION);
  }
  /* the checks and the RAM items (the wheels' gains, the knees' profiles): hal_motors_setup,
   * which balbot_init runs (and the core again after a servo rebooted) */
}

void balbot_opencr_update(void) {
  if (imu.update() == 0) return; /* no new sample this call */
  imu_seen = true;
  imu_fresh_ms = millis();
  int16_t raw[6];
  for (int i = 0; i < 3; ++i) {
    raw[i] = imu.accRaw[i];
    raw[3 + i] = imu.gyroRaw[i];
  }
  if (memcmp(raw, imu_raw_prev, sizeof raw) == 0) {
    if (imu_same < IMU_FROZEN_SAMPLES) imu_same++;
  } else {
    imu_same = 0;
    memcpy(imu_raw_prev, raw, sizeof raw);
  }
}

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
  if (!imu.bConnected || !imu_seen) return false;
  if ((uint32_t)(millis() - imu_fresh_ms) > IMU_STALE_MS) return false; /* stalled */
  if (imu_same >= IMU_FROZEN_SAMPLES) return false;                      /* frozen */
  for (int i = 0; i < 3; ++i) {
    out->rpy_deg[i] = imu.rpy[i];
    out->gyro_raw[i] = imu.gyroData[i];
    out->acc_raw[i] = imu.accData[i];
    out->gyro_uncal[i] = imu.gyroRaw[i];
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
  port->setPacketTimeout((double)HAL_MOTORS_READ_TIMEOUT_MS); /* see the top of this file */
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

/* A Sync Read of Torque Enable (1 byte) of a pair: the check that a torque sync write
 * arrived. */
bool hal_motors_torque_read(bool knees, uint8_t *on) {
  *on = 0;
  if (!bus_ok) return false;
  const int first = knees ? HAL_KNEE_L : HAL_WHEEL_L;
  uint8_t ids[2] = {IDS[first], IDS[first + 1]};
  if (packet->syncReadTx(port, XM430_ADDR_TORQUE_ENABLE, 1, ids, 2) != COMM_SUCCESS) return false;
  port->setPacketTimeout((double)HAL_MOTORS_READ_TIMEOUT_MS);
  for (int i = first; i < first + 2; ++i) {
    uint8_t data = 0, err = 0;
    if (packet->readRx(port, IDS[i], 1, &data, &err) != COMM_SUCCESS) return false; /* as above */
    if (data != 0) *on = (uint8_t)(*on | (1u << i));
  }
  return true;
}

/* wdg_setup(reload): prescaler 32 on the 32 kHz LSI, 1 ms a tick, 12-bit reload; starts it. */
void hal_watchdog_start(uint32_t timeout_ms) {
  (void)wdg_setup(timeout_ms > 4095u ? 4095u : timeout_ms);
}

void hal_watchdog_refresh(void) { (void)wdg_refresh(); }

bool hal_motors_bus_watchdog(uint8_t units_20ms) {
  if (!bus_ok) return false;
  bool ok = true;
  for (int i = 0; i < 2; ++i) { /* 0 first: clears a tripped one (Bus Watchdog Error) */
    uint8_t err = 0;
    ok = packet->write1ByteTxRx(port, IDS[i], XM430_ADDR_BUS_WATCHDOG, 0, &err) == COMM_SUCCESS &&
         ok;
    err = 0;
    ok = packet->write1ByteTxRx(port, IDS[i], XM430_ADDR_BUS_WATCHDOG, units_20ms, &err) ==
             COMM_SUCCESS &&
         err == 0 && ok;
  }
  return ok;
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

/* What set-up writes into RAM, as the contiguous bytes at addr: the wheels' Velocity I, P
 * gains (76, 78), the knees' Profile Acceleration, Velocity (108, 112). */
static int setup_ram(int i, uint16_t *addr, uint8_t *bytes) {
  if (i < 2) {
    *addr = XM430_ADDR_VELOCITY_I_GAIN;
    bytes[0] = (uint8_t)BALBOT_DXL_VELOCITY_I_GAIN;
    bytes[1] = (uint8_t)(BALBOT_DXL_VELOCITY_I_GAIN >> 8);
    bytes[2] = (uint8_t)BALBOT_DXL_VELOCITY_P_GAIN;
    bytes[3] = (uint8_t)(BALBOT_DXL_VELOCITY_P_GAIN >> 8);
    return 4;
  }
  *addr = XM430_ADDR_PROFILE_ACCELERATION;
  put32(bytes, BALBOT_DXL_KNEE_PROFILE_ACCELERATION);
  put32(bytes + 4, BALBOT_DXL_KNEE_PROFILE_VELOCITY);
  return 8;
}

uint8_t hal_motors_setup(int *motor) {
  *motor = 0;
  if (!bus_ok) return BALBOT_PROTO_SERVO_SETUP_NO_ANSWER;
  for (int i = 0; i < HAL_NUM_MOTORS; ++i) {
    *motor = i;
    const uint8_t id = IDS[i];
    uint16_t model = 0;
    uint8_t err = 0, fw = 0, modes[2] = {0, 0}, lim[12], have[8];
    if (packet->ping(port, id, &model, &err) != COMM_SUCCESS ||
        packet->read1ByteTxRx(port, id, XM430_ADDR_FIRMWARE_VERSION, &fw, &err) != COMM_SUCCESS)
      return BALBOT_PROTO_SERVO_SETUP_NO_ANSWER;
    if (model != XM430_DEFAULT_MODEL_NUMBER) return BALBOT_PROTO_SERVO_SETUP_WRONG_MODEL;
    if (fw < HAL_XM430_MIN_FIRMWARE) return BALBOT_PROTO_SERVO_SETUP_OLD_FIRMWARE;
    const uint8_t mode = i < 2 ? MODE_VELOCITY : MODE_POSITION;
    if (packet->write1ByteTxRx(port, id, ADDR_TORQUE_ENABLE, 0, &err) != COMM_SUCCESS ||
        !set_eeprom1(id, ADDR_OPERATING_MODE, mode) ||
        packet->readTxRx(port, id, XM430_ADDR_DRIVE_MODE, 2, modes, &err) != COMM_SUCCESS)
      return BALBOT_PROTO_SERVO_SETUP_NO_ANSWER;
    if (modes[1] != mode) return BALBOT_PROTO_SERVO_SETUP_WRONG_MODE;
    if (modes[0] != 0u) return BALBOT_PROTO_SERVO_SETUP_WRONG_DRIVE_MODE;
    /* Velocity Limit (44), Max (48) and Min (52) Position Limit */
    if (packet->readTxRx(port, id, XM430_ADDR_VELOCITY_LIMIT, sizeof lim, lim, &err) != COMM_SUCCESS)
      return BALBOT_PROTO_SERVO_SETUP_NO_ANSWER;
    if (get32(lim) < (i < 2 ? BALBOT_WHEEL_GOAL_LIMIT : BALBOT_DXL_KNEE_PROFILE_VELOCITY))
      return BALBOT_PROTO_SERVO_SETUP_VELOCITY_LIMIT_LOW;
    if (i >= 2 && (get32(lim + 8) > BALBOT_KNEE_GOAL_MIN || get32(lim + 4) < BALBOT_KNEE_GOAL_MAX))
      return BALBOT_PROTO_SERVO_SETUP_POSITION_LIMITS;
    uint16_t addr = 0;
    uint8_t want[8];
    const int n = setup_ram(i, &addr, want);
    if (packet->writeTxRx(port, id, addr, (uint16_t)n, want, &err) != COMM_SUCCESS ||
        packet->readTxRx(port, id, addr, (uint16_t)n, have, &err) != COMM_SUCCESS)
      return BALBOT_PROTO_SERVO_SETUP_NO_ANSWER;
    if (memcmp(have, want, (size_t)n) != 0) return BALBOT_PROTO_SERVO_SETUP_NOT_VERIFIED;
  }
  *motor = -1;
  return BALBOT_PROTO_SERVO_SETUP_OK;
}

bool hal_motors_reboot(int motor) {
  if (!bus_ok || motor < 0 || motor >= HAL_NUM_MOTORS) return false;
  uint8_t err = 0;
  return packet->reboot(port, IDS[motor], &err) == COMM_SUCCESS;
}

/* A Sync Read of the set-up RAM items of a pair: a servo that rebooted has the defaults. */
bool hal_motors_setup_read(bool knees, uint8_t *lost) {
  *lost = 0;
  if (!bus_ok) return false;
  const int first = knees ? HAL_KNEE_L : HAL_WHEEL_L;
  uint16_t addr = 0;
  uint8_t want[8];
  const int n = setup_ram(first, &addr, want);
  uint8_t ids[2] = {IDS[first], IDS[first + 1]};
  if (packet->syncReadTx(port, addr, (uint16_t)n, ids, 2) != COMM_SUCCESS) return false;
  port->setPacketTimeout((double)HAL_MOTORS_READ_TIMEOUT_MS);
  for (int i = first; i < first + 2; ++i) {
    uint8_t have[8], err = 0;
    if (packet->readRx(port, IDS[i], (uint16_t)n, have, &err) != COMM_SUCCESS) return false;
    if (memcmp(have, want, (size_t)n) != 0) *lost = (uint8_t)(*lost | (1u << i));
  }
  return true;
}

size_t hal_serial_read(uint8_t *buf, size_t max) {
  size_t n = 0;
  while (n < max && Serial.available() > 0) buf[n++] = (uint8_t)Serial.read();
  return n;
}

size_t hal_serial_write(const uint8_t *buf, size_t len) {
  if (len == 0 || (size_t)(uint32_t)len != len) return 0;
  /* all or nothing: >0 only when the whole buffer was queued (the API takes non-const) */
  const int32_t n = CDC_Itf_Write(const_cast<uint8_t *>(buf), (uint32_t)len);
  return n == (int32_t)len ? len : 0u;
}

float hal_battery_voltage(void) { return getPowerInVoltage(); }

/* The core's EEPROM library: 4 KB of flash emulation (variants/OpenCR/hw/driver/drv_eeprom.c).
 * write(), not update(): update() compares with read(), which for a never-written cell
 * returns an uninitialised stack byte, so it may skip a cell that was never written;
 * param_store.c writes only the bytes that differ when the stored table is valid. */
size_t hal_nv_size(void) { return EEPROM.length(); }

bool hal_nv_read(size_t offset, uint8_t *buf, size_t len) {
  const size_t n = EEPROM.length();
  if (offset > n || len > n - offset) return false;
  for (size_t i = 0; i < len; ++i) buf[i] = EEPROM.read((int)(offset + i));
  return true;
}

bool hal_nv_write(size_t offset, const uint8_t *buf, size_t len) {
  const size_t n = EEPROM.length();
  if (offset > n || len > n - offset) return false;
  for (size_t i = 0; i < len; ++i) EEPROM.write((int)(offset + i), buf[i]);
  return true; /* the core reads the table back to check it */
}

}  // extern "C"
