/* Stand-in firmware core for the emulator's own tests (not the product): a PD balancer that
 * exercises every HAL call, and echoes host bytes back, so the emulation HAL can be tested
 * without the generated firmware. */
#include <math.h>

#include "balbot.h"
#include "hal.h"

static uint64_t next_us;
static balbot_status_t st;

void balbot_init(void) {
  next_us = hal_time_us();
  st = (balbot_status_t){0};
  (void)hal_motors_torque(true, true);
}

void balbot_poll(void) {
  uint8_t buf[64];
  size_t n = hal_serial_read(buf, sizeof buf);
  if (n && hal_serial_tx_free() >= n) (void)hal_serial_write(buf, n);
  const uint64_t now = hal_time_us();
  if (now < next_us) return;
  next_us += 5000;
  st.t_us = now;
  st.steps++;
  hal_imu_t imu;
  hal_motors_t m;
  const bool ok = hal_imu_read(&imu) && hal_motors_read(&m);
  st.battery_v = hal_battery_voltage();
  if (!ok) {
    (void)hal_motors_torque(false, true);
    return;
  }
  const float pitch = imu.rpy_deg[1] * 0.0174533f, rate = imu.gyro_raw[1] / 16.4f * 0.0174533f;
  const float w = 30.0f * pitch + 3.0f * rate; /* rad/s of the wheels, forward */
  const int32_t g = (int32_t)lrintf(w / (0.229f * 6.2832f / 60.0f));
  const int32_t wheel[2] = {g, -g}, knee[2] = {2048, 2048};
  (void)hal_motors_write(wheel, knee);
  st.wheel_goal[0] = wheel[0];
  st.wheel_goal[1] = wheel[1];
}

const balbot_status_t *balbot_status(void) { return &st; }
