/* The whole core on the Cortex-M7 under QEMU: a stub HAL returns a robot standing still
 * (balance mode, wheels on, telemetry at its rate) and main() counts the instructions of
 * each balbot_poll() that runs a control step. I/O costs of the real HAL are not included. */
#include <string.h>

#include "balbot.h"
#include "balbot_config.h"
#include "hal.h"
#include "pil_rt.h"

static uint64_t now_us = 1000000u;
static uint32_t step;

uint64_t hal_time_us(void) { return now_us; }
bool hal_imu_read(hal_imu_t *out) {
  out->rpy_deg[0] = 0.3f;
  out->rpy_deg[1] = 1.0f + 0.001f * (float)(step % 100u); /* vary the inputs a little */
  out->rpy_deg[2] = 0.0f;
  out->gyro_raw[0] = 3;
  out->gyro_raw[1] = (int16_t)(step % 50u) - 25;
  out->gyro_raw[2] = -2;
  out->acc_raw[0] = -286; /* accData of a still body at 1 deg: 16384 (-sin, 0, cos) */
  out->acc_raw[1] = 0;
  out->acc_raw[2] = 16381;
  return true;
}
bool hal_motors_read(hal_motors_t *out) {
  memset(out, 0, sizeof *out);
  out->present_position[HAL_WHEEL_L] = (int32_t)(step * 3u);
  out->present_position[HAL_WHEEL_R] = -(int32_t)(step * 3u);
  out->present_velocity[HAL_WHEEL_L] = 10;
  out->present_velocity[HAL_WHEEL_R] = -10;
  out->present_position[HAL_KNEE_L] = 2048;
  out->present_position[HAL_KNEE_R] = 2048;
  out->ok_mask = 0x0Fu;
  return true;
}
bool hal_motors_write(const int32_t w[2], const int32_t k[2]) { return w && k; }
bool hal_motors_torque(bool wheels_on, bool knees_on) { return wheels_on || !knees_on || true; }
size_t hal_serial_read(uint8_t *buf, size_t max) { return buf && max ? 0u : 0u; }
size_t hal_serial_write(const uint8_t *buf, size_t len) { return buf ? len : 0u; }
float hal_battery_voltage(void) { return 12.0f; }
void hal_watchdog_start(uint32_t timeout_ms) { (void)timeout_ms; }
void hal_watchdog_refresh(void) {}
bool hal_motors_bus_watchdog(uint8_t units) { return units > 0u; }
uint8_t hal_motors_setup(int *motor) {
  *motor = -1;
  return 0u; /* ok */
}
bool hal_motors_reboot(int motor) { return motor >= 0; }
bool hal_motors_setup_read(bool knees, uint8_t *lost) {
  (void)knees;
  *lost = 0u;
  return true;
}
bool hal_motors_torque_read(bool knees, uint8_t *on) {
  *on = knees ? 0x0Cu : 0x03u;
  return true;
}
size_t hal_nv_size(void) { return 0u; } /* no storage: boot keeps the defaults */
bool hal_nv_read(size_t o, uint8_t *b, size_t n) { return o && b && n && false; }
bool hal_nv_write(size_t o, const uint8_t *b, size_t n) { return o && b && n && false; }

#define STEPS 400u

int main(void) {
  const uint32_t t0 = pil_ticks();
  pil_spin(200000u); /* calibration: 400000 instructions */
  pil_puts("C ");
  pil_put_hex(pil_elapsed(t0, pil_ticks()), '\n');
  balbot_init();
  /* 0.4 s of steps: arming waits att_settle_s (0.25 s) of a steady attitude estimate */
  for (int i = 0; i < 80; ++i) {
    balbot_poll();
    now_us += BALBOT_CONTROL_PERIOD_US;
  }
  if (!balbot_set_mode(BALBOT_MODE_BALANCE)) {
    pil_puts("arming refused\n");
    return 1;
  }
  const balbot_status_t *st = balbot_status();
  for (step = 0; step < STEPS; ++step) {
    const uint32_t before = st->steps;
    const uint32_t a = pil_ticks();
    balbot_poll();
    const uint32_t b = pil_ticks();
    if (st->steps != before + 1u) {
      pil_puts("no control step\n");
      return 1;
    }
    pil_puts("T core_step ");
    pil_put_hex(pil_elapsed(a, b), '\n');
    now_us += BALBOT_CONTROL_PERIOD_US;
    balbot_heartbeat();
  }
  pil_puts(st->wheels_on ? "W on\n" : "W off\n");
  return 0;
}
