/* balbot hardware-abstraction layer: the only thing the portable core knows of the board.
 * Implemented by firmware/hal/opencr (real OpenCR APIs) and firmware/hal/emu (the emulated
 * OpenCR in hil/). C11 / C++11; no heap. */
#ifndef BALBOT_HAL_H
#define BALBOT_HAL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* The one clock: microseconds since boot. In the emulator it is simulated time only. */
uint64_t hal_time_us(void);

/* IMU exactly as OpenCR's cIMU reports it: rpy[] in degrees (0 roll, 1 pitch, 2 yaw),
 * gyroData[] in raw LSB (16.4 LSB per deg/s; calibrated, averaged, dead-banded), accData[]
 * (x forward, y left, z up; 16384 LSB per g: begin() sets the sensor to +-2 g, whatever the
 * library's aRes says; at rest x = -g sin(pitch), z = g cos(pitch)) and the gyro's raw words
 * gyroRaw[] (before calibration). The core zeroes the struct before each read, so a HAL that
 * does not fill acc_raw leaves zeros. Returns false when the IMU is not ready, including one
 * that stopped delivering new samples (the core also treats non-finite angles as not
 * ready). */
typedef struct {
  float rpy_deg[3];
  int16_t gyro_raw[3];   /* cIMU gyroData */
  int16_t acc_raw[3];    /* cIMU accData */
  int16_t gyro_uncal[3]; /* cIMU gyroRaw */
} hal_imu_t;
bool hal_imu_read(hal_imu_t *out);

/* Motors, by role. Wheels are in velocity mode, knees in position mode (Dynamixel units:
 * velocity 0.229 rev/min per LSB, position 4096 ticks per rev, as on the servo). */
enum { HAL_WHEEL_L = 0, HAL_WHEEL_R = 1, HAL_KNEE_L = 2, HAL_KNEE_R = 3, HAL_NUM_MOTORS = 4 };

typedef struct {
  int32_t present_position[HAL_NUM_MOTORS]; /* ticks (multi-turn for wheels) */
  int32_t present_velocity[HAL_NUM_MOTORS]; /* 0.229 rev/min units */
  uint8_t hw_error[HAL_NUM_MOTORS];         /* Hardware Error Status / packet error byte */
  uint8_t ok_mask;                          /* bit i set: motor i answered this read */
} hal_motors_t;

/* A silent servo ends a group read once this much (in millis() ticks, so up to 1 ms more)
 * has passed since the request: the DynamixelSDK's own packet timeout for a sync read,
 * (11 + length) x IDs byte times + 2 x LATENCY_TIMER (4 ms) + 2 ms, is ~11-12 ms at 1 Mbit/s
 * (protocol2_packet_handler.cpp syncReadTx, port_handler_arduino.cpp), more than two control
 * periods; a healthy read of four servos takes < 1 ms. */
#define HAL_MOTORS_READ_TIMEOUT_MS 2u

/* One group (sync) read of all four servos. Must return within a bounded time even when a
 * servo is silent (a missing servo clears its ok_mask bit, and the servos after it in the
 * read are not waited for: the bits of those are clear too). */
bool hal_motors_read(hal_motors_t *out);
/* One group (sync) write: wheel goal velocities (units), knee goal positions (ticks). */
bool hal_motors_write(const int32_t wheel_goal_velocity[2], const int32_t knee_goal_position[2]);
/* Torque Enable of the wheel pair and of the knee pair. A sync write has no status packet:
 * true means the bytes left, not that every servo heard them (read them back). */
bool hal_motors_torque(bool wheels_on, bool knees_on);
/* One group (sync) read of Torque Enable (64) of a pair, the wheels or (knees) the knees:
 * bit i of *on (HAL_WHEEL_L..HAL_KNEE_R) set when motor i's torque is on. A pair, not all
 * four, so that it fits the slack of a fast loop (2 status packets: ~0.4 ms at 1 Mbit/s).
 * false when a servo did not answer (*on then has the bits of those that did). */
bool hal_motors_torque_read(bool knees, uint8_t *on);

/* Servo set-up (what balbot_opencr_setup did once, now also after a servo lost its RAM
 * settings), torque off: every servo pinged (Model Number 1020, Firmware Version), Operating
 * Mode (written when it differs, EEPROM: torque off), Drive Mode, Velocity Limit (44) and
 * the position limits checked, then the RAM items the robot needs written and read back:
 * the wheels' Velocity I/P gains (76/78), the knees' Profile Acceleration/Velocity
 * (108/112). Returns a BALBOT_PROTO_SERVO_SETUP_* verdict (codegen/protocol.toml), *motor
 * the first servo (HAL_WHEEL_L..HAL_KNEE_R) that is not right. Blocks: ~10 ms of packets. */
uint8_t hal_motors_setup(int *motor);
#define HAL_XM430_MIN_FIRMWARE 38u /* assumed minimum for Bus Watchdog (98): not checked
                                    * against the e-manual here */
/* One group (sync) read of the RAM items hal_motors_setup wrote, of a pair (the wheels'
 * gains or, knees, the knees' profiles): bit i of *lost set when motor i's differ from
 * what set-up wrote (the servo rebooted: a brownout, a Reboot). false: no answer. */
bool hal_motors_setup_read(bool knees, uint8_t *lost);

/* A Reboot instruction (Protocol 2.0, 0x08) to one servo, with its status packet: the
 * only way to clear a latched Hardware Error Status (an overload shutdown) short of a power
 * cycle. Its RAM items come back at their defaults: hal_motors_setup again after it. */
bool hal_motors_reboot(int motor);

/* Host serial link (USB CDC on the OpenCR). Neither call ever blocks.
 * hal_serial_write is all or nothing, like the OpenCR core's CDC_Itf_Write: it returns len
 * when the whole buffer fitted the TX ring, 0 when it did not fit or no host has the port
 * open (nothing of it is sent then). There is no "free space" query: the core's
 * CDC_Itf_TxAvailable is static (not linkable). */
size_t hal_serial_read(uint8_t *buf, size_t max);
size_t hal_serial_write(const uint8_t *buf, size_t len);

/* Battery voltage in volts (OpenCR: the board's supply measurement). */
float hal_battery_voltage(void);

/* Independent watchdog. OpenCR: the STM32 IWDG through the core's wdg driver
 * (variants/OpenCR/hw/driver/wdg.c: 1 ms ticks, at most 4095 ms); once started it cannot be
 * stopped and resets the board when not refreshed within the timeout. */
void hal_watchdog_start(uint32_t timeout_ms);
void hal_watchdog_refresh(void);

/* The wheels' Bus Watchdog (XM430 control table address 98, 20 ms units, 1..127, 0 off;
 * XM430-W350 e-manual): a wheel that hears no packet for that long stops by itself (Goal
 * Velocity 0) and refuses goals until the watchdog is written again. A tripped one (it
 * reads 0xFF) is cleared with 0 first. false: a wheel did not acknowledge. */
bool hal_motors_bus_watchdog(uint8_t units_20ms);

/* Nonvolatile storage, byte addressed, hal_nv_size() bytes (0: none). OpenCR: the core's
 * EEPROM library (flash emulation, 4 KB; a write can block ~1 s for a page transfer and a
 * sector erase, so the core writes only on an explicit host command in mode idle; a
 * never-written cell reads garbage, not 0xFF). Emulator: the same, kept in a file
 * (`balbot emulate --eeprom FILE`). hal_nv_write writes every byte given (it skips none);
 * both return false when out of range or on failure. */
size_t hal_nv_size(void);
bool hal_nv_read(size_t offset, uint8_t *buf, size_t len);
bool hal_nv_write(size_t offset, const uint8_t *buf, size_t len);

#ifdef __cplusplus
}
#endif
#endif /* BALBOT_HAL_H */
