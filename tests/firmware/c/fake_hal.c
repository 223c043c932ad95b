#include "fake_hal.h"

#include <math.h>
#include <string.h>

fake_hal_t fake;
fake_nv_t fake_nv = {{0}, 0, false, 0};

void fake_nv_erase(void) {
  memset(fake_nv.mem, 0xFF, sizeof fake_nv.mem);
  fake_nv.size = sizeof fake_nv.mem;
  fake_nv.fail_writes = false;
  fake_nv.writes = 0;
}

size_t hal_nv_size(void) { return fake_nv.size; }

bool hal_nv_read(size_t offset, uint8_t *buf, size_t len) {
  if (offset > fake_nv.size || len > fake_nv.size - offset) return false;
  memcpy(buf, fake_nv.mem + offset, len);
  return true;
}

bool hal_nv_write(size_t offset, const uint8_t *buf, size_t len) {
  if (fake_nv.fail_writes || offset > fake_nv.size || len > fake_nv.size - offset) return false;
  memcpy(fake_nv.mem + offset, buf, len);
  fake_nv.writes++;
  return true;
}

void fake_reset(void) {
  memset(&fake, 0, sizeof fake);
  fake.now_us = 1000000u;
  fake.imu_ok = true;
  fake.motors.ok_mask = 0x0Fu;
  for (int i = 0; i < 2; ++i) fake.motors.present_position[HAL_KNEE_L + i] = 2048;
  fake.tx_free = 2048;
  fake.battery_v = 12.0f;
  fake_set_pitch_deg(0.0f);
}

void fake_rx_push(const uint8_t *b, size_t n) {
  memcpy(fake.rx + fake.rx_len, b, n);
  fake.rx_len += n;
}

/* A robot at rest pitched `deg`: the IMU library's estimate and the accelerometer agree. */
void fake_set_pitch_deg(float deg) {
  fake.imu.rpy_deg[1] = deg;
  fake_set_accel_pitch_deg(deg);
}

/* accData of a still body pitched `deg` (16384 LSB/g: x = -g sin, z = g cos), whatever
 * cIMU's filter shows (it converges slowly after boot). */
void fake_set_accel_pitch_deg(float deg) {
  const float r = deg * 0.017453292f;
  fake.imu.acc_raw[0] = (int16_t)lroundf(-16384.0f * sinf(r));
  fake.imu.acc_raw[1] = 0;
  fake.imu.acc_raw[2] = (int16_t)lroundf(16384.0f * cosf(r));
}

uint64_t hal_time_us(void) { return fake.now_us; }

bool hal_imu_read(hal_imu_t *out) {
  fake.now_us += fake.imu_cost_us;
  *out = fake.imu;
  return fake.imu_ok;
}

bool hal_motors_read(hal_motors_t *out) {
  fake.motor_reads++;
  *out = fake.motors;
  for (int i = 0; i < HAL_NUM_MOTORS; ++i) /* as hal_opencr: only the servos that answered */
    if (!((fake.motors.ok_mask >> i) & 1u)) {
      out->present_velocity[i] = out->present_position[i] = 0;
      out->hw_error[i] = 0;
    }
  const bool all = (fake.motors.ok_mask & 0x0Fu) == 0x0Fu;
  if (!all) fake.now_us += fake.failed_read_cost_us;
  return all;
}

bool hal_motors_write(const int32_t wheel[2], const int32_t knee[2]) {
  fake.motor_writes++;
  for (int i = 0; i < 2; ++i) {
    fake.wheel_goal[i] = wheel[i];
    fake.knee_goal[i] = knee[i];
    const int32_t a = wheel[i] < 0 ? -wheel[i] : wheel[i];
    if (!fake.wheels_on && a > fake.max_abs_wheel_goal_while_off)
      fake.max_abs_wheel_goal_while_off = a;
  }
  return true;
}

void hal_watchdog_start(uint32_t timeout_ms) { fake.iwdg_timeout_ms = timeout_ms; }
void hal_watchdog_refresh(void) { fake.iwdg_refreshes++; }

bool hal_motors_bus_watchdog(uint8_t units_20ms) {
  fake.bus_watchdog = units_20ms;
  fake.bus_watchdog_writes++;
  return true;
}

uint8_t hal_motors_setup(int *motor) {
  fake.setup_calls++;
  *motor = fake.setup_result ? fake.setup_motor : -1;
  if (fake.setup_result == 0) fake.setup_lost = 0; /* set-up re-wrote them */
  return fake.setup_result;
}

bool hal_motors_reboot(int motor) {
  fake.reboots++;
  fake.motors.hw_error[motor] = 0; /* a Reboot clears the latched Hardware Error Status */
  fake.setup_lost |= (uint8_t)(1u << motor);
  fake.wheels_on = fake.knees_on = false;
  return true;
}

bool hal_motors_setup_read(bool knees, uint8_t *lost) {
  fake.setup_reads++;
  *lost = (uint8_t)(fake.setup_lost & (knees ? 0x0Cu : 0x03u));
  return true;
}

bool hal_motors_torque_read(bool knees, uint8_t *on) {
  fake.torque_reads++;
  if (fake.torque_read_fails > 0) {
    fake.torque_read_fails--;
    *on = 0;
    return false;
  }
  *on = knees ? (fake.knees_on ? 0x0Cu : 0u) : (fake.wheels_on ? 0x03u : 0u);
  return true;
}

bool hal_motors_torque(bool wheels_on, bool knees_on) {
  fake.torque_calls++;
  if (fake.torque_lost > 0) { /* a sync write has no status packet: sent, not received */
    fake.torque_lost--;
    return true;
  }
  fake.wheels_on = wheels_on;
  fake.knees_on = knees_on;
  return true;
}

size_t hal_serial_read(uint8_t *buf, size_t max) {
  size_t n = fake.rx_len - fake.rx_pos;
  if (n > max) n = max;
  memcpy(buf, fake.rx + fake.rx_pos, n);
  fake.rx_pos += n;
  return n;
}

/* All or nothing, as CDC_Itf_Write (hal.h): a refused write sends nothing. */
size_t hal_serial_write(const uint8_t *buf, size_t len) {
  if (len > fake.tx_free || fake.tx_len + len > sizeof fake.tx) {
    fake.refused_writes++;
    return 0;
  }
  memcpy(fake.tx + fake.tx_len, buf, len);
  fake.tx_len += len;
  return len;
}

float hal_battery_voltage(void) { return fake.battery_v; }
