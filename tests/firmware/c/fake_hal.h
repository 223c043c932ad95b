/* A scriptable HAL for host tests of the balbot core: simulated clock, IMU, servos and a
 * serial link whose TX space the test controls. */
#ifndef BALBOT_FAKE_HAL_H
#define BALBOT_FAKE_HAL_H

#include "hal.h"

typedef struct {
  uint64_t now_us;
  uint64_t imu_cost_us;        /* simulated time one hal_imu_read takes */
  uint64_t failed_read_cost_us;/* ... one hal_motors_read with a silent servo (bus timeout) */
  hal_imu_t imu;
  bool imu_ok;
  hal_motors_t motors;         /* what a read returns (ok_mask decides who answers) */
  uint32_t motor_reads, motor_writes, torque_calls;
  int32_t wheel_goal[2], knee_goal[2];
  bool wheels_on, knees_on;      /* the servos' Torque Enable (what they received) */
  unsigned torque_lost;          /* the next N torque writes "go out" but never arrive */
  int32_t max_abs_wheel_goal_while_off; /* goals written while wheel torque was off */
  uint8_t rx[4096];
  size_t rx_len, rx_pos;
  uint8_t tx[1 << 17];
  size_t tx_len, tx_free;      /* tx_free: bytes the USB buffer accepts right now */
  size_t refused_writes;       /* writes refused whole (buffer full) */
  float battery_v;
  uint32_t iwdg_timeout_ms, iwdg_refreshes; /* hal_watchdog_start / _refresh */
  uint8_t bus_watchdog;        /* the wheels' Bus Watchdog (98) as last written */
  uint32_t bus_watchdog_writes;
  uint32_t torque_reads;       /* hal_motors_torque_read calls */
  unsigned torque_read_fails;  /* the next N of them get no answer (a lost status packet) */
  uint8_t setup_result;        /* what hal_motors_setup returns (0: ok) ... */
  int setup_motor;             /* ... about this servo */
  uint32_t setup_calls, setup_reads, reboots;
  uint8_t setup_lost;          /* servos whose set-up RAM items read back as the defaults */
} fake_hal_t;

extern fake_hal_t fake;
/* The EEPROM survives fake_reset (a reboot); fake_nv_erase() empties it (0xFF). */
typedef struct {
  uint8_t mem[4096];
  size_t size;        /* what hal_nv_size reports (0: no storage) */
  bool fail_writes;   /* hal_nv_write reports failure and stores nothing */
  unsigned writes;
} fake_nv_t;
extern fake_nv_t fake_nv;
void fake_nv_erase(void);
void fake_reset(void);                       /* upright, still, every servo answering */
void fake_rx_push(const uint8_t *b, size_t n);
void fake_set_pitch_deg(float deg);
void fake_set_accel_pitch_deg(float deg);

#endif
