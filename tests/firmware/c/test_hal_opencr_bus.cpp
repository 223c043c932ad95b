/* Host test of the OpenCR layer (firmware/hal/opencr/hal_opencr.cpp) against the behavioural
 * model of the core, IMU and DynamixelSDK (opencr_model.cpp): motor mapping by role and ID,
 * goals passed with their sign, the IMU read, the Dynamixel power-up timing, read-before-
 * write of EEPROM items with torque off, the wheels' velocity gains, the all-or-nothing USB
 * write. Built with a robot whose velocity gains differ from the servo defaults
 * (tests/firmware/test_hal_opencr.py). Exit 0 = pass. */
#include <stdio.h>
#include <string.h>

#include "balbot_config.h"
#include "balbot_proto.h"
#include "hal.h"
#include "hal_opencr.h"
#include "opencr_model.h"

static int failures;
#define CHECK(cond, ...)                                  \
  do {                                                    \
    if (!(cond)) {                                        \
      failures++;                                         \
      fprintf(stderr, "%s:%d: ", __FILE__, __LINE__);     \
      fprintf(stderr, __VA_ARGS__);                       \
      fprintf(stderr, "\n");                              \
    }                                                     \
  } while (0)

/* robot.toml [motor]: wheels 1 left, 2 right; knees 3 left, 4 right */
static const uint8_t IDS[4] = {BALBOT_DXL_ID_WHEEL_L, BALBOT_DXL_ID_WHEEL_R,
                               BALBOT_DXL_ID_KNEE_L, BALBOT_DXL_ID_KNEE_R};

static int32_t s32(uint32_t v) { return (int32_t)v; }

int main() {
  CHECK(IDS[0] == 1 && IDS[1] == 2 && IDS[2] == 3 && IDS[3] == 4, "robot.toml IDs changed");
  model_reset(IDS);
  /* knee 3 already configured (EEPROM items as wanted): setup must not rewrite them */
  model_find(3)->ct[9] = BALBOT_DXL_RETURN_DELAY;
  model_find(3)->ct[11] = 3;
  model.rpy[0] = 1.5f;
  model.rpy[1] = -2.25f;
  model.rpy[2] = 30.0f;
  model.gyro[0] = 10;
  model.gyro[1] = -20;
  model.gyro[2] = 30;
  model.acc[0] = 120;    /* a tilt seen by the accelerometer: x, y, z LSB */
  model.acc[1] = -340;
  model.acc[2] = 16000;

  balbot_opencr_setup();

  /* power-up: one port handler; nothing on the bus before openPort powered it and the 1.1 s
   * + 0.1 s settle of openPort/setBaudRate passed */
  CHECK(model.port_handlers == 1, "%d port handlers", model.port_handlers);
  CHECK(model.power_on, "bus not powered after setup");
  for (int i = 0; i < 4; ++i) {
    const model_servo *s = model_find(IDS[i]);
    CHECK(s->first_packet_ms >= model.power_on_ms + 1200u,
          "ID %d addressed at %u ms, bus powered at %u ms (needs 1100 + 100 ms)", IDS[i],
          (unsigned)s->first_packet_ms, (unsigned)model.power_on_ms);
    /* EEPROM: torque went off first (no refused write), values as wanted */
    CHECK(s->eeprom_refused == 0, "ID %d: %d EEPROM writes refused (torque on)", IDS[i],
          s->eeprom_refused);
    CHECK(s->ct[64] == 0, "ID %d torque still on after setup", IDS[i]);
    CHECK(s->ct[9] == BALBOT_DXL_RETURN_DELAY, "ID %d Return Delay %d", IDS[i], s->ct[9]);
    CHECK(s->ct[11] == (i < 2 ? 1 : 3), "ID %d Operating Mode %d (wheels 1 velocity, knees 3 "
          "position)", IDS[i], s->ct[11]);
  }
  /* read before write: wheels and knee 4 had factory values (RD 250, mode 3): wheels need
   * both items written, knee 4 only Return Delay; knee 3 was already right: none */
  CHECK(model_find(1)->eeprom_writes == 2 && model_find(2)->eeprom_writes == 2,
        "wheel EEPROM writes %d %d, expected 2 each", model_find(1)->eeprom_writes,
        model_find(2)->eeprom_writes);
  CHECK(model_find(4)->eeprom_writes == 1, "knee 4 EEPROM writes %d, expected 1",
        model_find(4)->eeprom_writes);
  CHECK(model_find(3)->eeprom_writes == 0, "knee 3 EEPROM rewritten %d times (unchanged)",
        model_find(3)->eeprom_writes);
  /* a second boot with everything in place writes no EEPROM item at all */
  for (int i = 0; i < 4; ++i) model.servo[i].eeprom_writes = 0;
  balbot_opencr_setup();
  for (int i = 0; i < 4; ++i)
    CHECK(model.servo[i].eeprom_writes == 0, "ID %d: EEPROM rewritten on a second boot",
          model.servo[i].id);

  /* issue 22: the checks and the RAM items are hal_motors_setup's (balbot_init runs it) */
  int bad = 9;
  const uint8_t verdict = hal_motors_setup(&bad);
  CHECK(verdict == BALBOT_PROTO_SERVO_SETUP_OK && bad == -1, "set-up verdict %u servo %d",
        (unsigned)verdict, bad);
  for (int i = 2; i < 4; ++i)
    CHECK(model_get(model_find(IDS[i]), 112, 4) == BALBOT_DXL_KNEE_PROFILE_VELOCITY &&
              model_get(model_find(IDS[i]), 108, 4) == BALBOT_DXL_KNEE_PROFILE_ACCELERATION,
          "knee %d profiles %u %u", IDS[i], (unsigned)model_get(model_find(IDS[i]), 112, 4),
          (unsigned)model_get(model_find(IDS[i]), 108, 4));
  /* another model on a knee's ID is named */
  model_set(model_find(IDS[3]), 0, 2, 1030);
  CHECK(hal_motors_setup(&bad) == BALBOT_PROTO_SERVO_SETUP_WRONG_MODEL && bad == 3,
        "wrong model not found (servo %d)", bad);
  model_set(model_find(IDS[3]), 0, 2, 1020);
  /* the set-up items read back: a servo after a Reboot has its defaults */
  uint8_t lost = 0xFF;
  CHECK(hal_motors_setup_read(false, &lost) && lost == 0, "wheels' gains lost 0x%x", lost);
  CHECK(hal_motors_reboot(0), "reboot failed");
  CHECK(hal_motors_setup_read(false, &lost) && lost == 0x01u, "reboot not seen: 0x%x", lost);
  CHECK(hal_motors_setup(&bad) == BALBOT_PROTO_SERVO_SETUP_OK, "set-up after the reboot");

  /* velocity gains (RAM): robot.toml values on the wheels, knees untouched (defaults) */
  CHECK(BALBOT_DXL_VELOCITY_P_GAIN != 100 && BALBOT_DXL_VELOCITY_I_GAIN != 1920,
        "build this test with non-default gains");
  for (int i = 0; i < 2; ++i) {
    CHECK(model_get(model_find(IDS[i]), 78, 2) == BALBOT_DXL_VELOCITY_P_GAIN,
          "wheel %d Velocity P Gain %u", IDS[i], (unsigned)model_get(model_find(IDS[i]), 78, 2));
    CHECK(model_get(model_find(IDS[i]), 76, 2) == BALBOT_DXL_VELOCITY_I_GAIN,
          "wheel %d Velocity I Gain %u", IDS[i], (unsigned)model_get(model_find(IDS[i]), 76, 2));
  }
  CHECK(model_get(model_find(3), 78, 2) == 100 && model_get(model_find(4), 76, 2) == 1920,
        "knee velocity gains changed");

  /* goals by role, with their sign: Goal Velocity 104, Goal Position 116 (4 B each) */
  const int32_t wheel[2] = {111, -222};
  const int32_t knee[2] = {2100, 1900};
  CHECK(hal_motors_write(wheel, knee), "hal_motors_write failed");
  CHECK(s32(model_get(model_find(1), 104, 4)) == 111, "left wheel (ID 1) goal %d, want 111",
        s32(model_get(model_find(1), 104, 4)));
  CHECK(s32(model_get(model_find(2), 104, 4)) == -222, "right wheel (ID 2) goal %d, want -222",
        s32(model_get(model_find(2), 104, 4)));
  CHECK(s32(model_get(model_find(3), 116, 4)) == 2100, "left knee (ID 3) goal %d, want 2100",
        s32(model_get(model_find(3), 116, 4)));
  CHECK(s32(model_get(model_find(4), 116, 4)) == 1900, "right knee (ID 4) goal %d, want 1900",
        s32(model_get(model_find(4), 116, 4)));
  CHECK(model_get(model_find(3), 104, 4) == 0 && model_get(model_find(1), 116, 4) == 0,
        "a goal went to the wrong item");

  /* torque by pair */
  CHECK(hal_motors_torque(true, false), "torque call failed");
  CHECK(model_find(1)->ct[64] == 1 && model_find(2)->ct[64] == 1 && model_find(3)->ct[64] == 0
        && model_find(4)->ct[64] == 0, "torque: wheels on, knees off expected");

  /* present values by role: Present Velocity 128, Present Position 132 */
  for (int i = 0; i < 4; ++i) {
    model_set(model_find(IDS[i]), 128, 4, (uint32_t)(-(10 + i)));
    model_set(model_find(IDS[i]), 132, 4, (uint32_t)(1000 * (i + 1)));
  }
  hal_motors_t m;
  CHECK(hal_motors_read(&m), "hal_motors_read failed");
  for (int i = 0; i < 4; ++i) {
    CHECK(m.present_velocity[i] == -(10 + i), "role %d velocity %d", i,
          (int)m.present_velocity[i]);
    CHECK(m.present_position[i] == 1000 * (i + 1), "role %d position %d", i,
          (int)m.present_position[i]);
  }
  CHECK(m.ok_mask == 0xF, "ok_mask %x", m.ok_mask);

  /* IMU: rpy[0] roll, rpy[1] pitch in degrees; gyroData raw */
  model.now_us += 5000u;
  balbot_opencr_update();
  hal_imu_t imu;
  CHECK(hal_imu_read(&imu), "IMU not ready");
  CHECK(imu.rpy_deg[0] == 1.5f && imu.rpy_deg[1] == -2.25f && imu.rpy_deg[2] == 30.0f,
        "rpy %g %g %g", (double)imu.rpy_deg[0], (double)imu.rpy_deg[1], (double)imu.rpy_deg[2]);
  CHECK(imu.gyro_raw[0] == 10 && imu.gyro_raw[1] == -20 && imu.gyro_raw[2] == 30,
        "gyro %d %d %d", imu.gyro_raw[0], imu.gyro_raw[1], imu.gyro_raw[2]);
  CHECK(imu.acc_raw[0] == 120 && imu.acc_raw[1] == -340 && imu.acc_raw[2] == 16000,
        "acc %d %d %d", imu.acc_raw[0], imu.acc_raw[1], imu.acc_raw[2]);

  /* USB: all or nothing; no host -> 0; never the blocking Serial.write */
  uint8_t frame[200];
  memset(frame, 0x55, sizeof frame);
  model.host = false;
  const uint64_t t0 = model.now_us;
  CHECK(hal_serial_write(frame, sizeof frame) == 0, "wrote with no host");
  model.host = true;
  model.usb_used = 2048 - 150; /* 150 free slots: the core takes at most 149 */
  CHECK(hal_serial_write(frame, sizeof frame) == 0, "200 B accepted into 150 free slots");
  CHECK(hal_serial_write(frame, 150) == 0, "150 B accepted: the core refuses len >= free");
  CHECK(model.usb_used == 2048 - 150, "a refused write queued %u bytes",
        (unsigned)(model.usb_used - (2048 - 150)));
  CHECK(hal_serial_write(frame, 149) == 149, "149 B refused with 150 free");
  CHECK(model.now_us == t0, "a write waited %u us", (unsigned)(model.now_us - t0));

  /* nonvolatile storage on the EEPROM library: bounded, and every byte written (issue 22:
   * EEPROM.update compares with a read that, for a never-written cell, is garbage) */
  CHECK(hal_nv_size() == 4096u, "nv size %u", (unsigned)hal_nv_size());
  const uint8_t table[4] = {1, 2, 3, 0xFF};
  memset(model.eeprom, 0xFF, sizeof model.eeprom);
  model.eeprom_byte_writes = 0;
  CHECK(hal_nv_write(100, table, 4), "nv write");
  CHECK(model.eeprom_byte_writes == 4u, "%u EEPROM bytes written, 4 given",
        model.eeprom_byte_writes);
  uint8_t back[4] = {0, 0, 0, 0};
  CHECK(hal_nv_read(100, back, 4) && memcmp(back, table, 4) == 0, "nv read back");
  CHECK(!hal_nv_write(4094, table, 4) && !hal_nv_read(4097, back, 1), "out of range accepted");

  /* issue 22: micros() is 32 bits (cores/arduino/wiring.c) and wraps every 2^32 us = 71.6 min;
   * hal_time_us extends it: 2 ms before the wrap, then 5 ms later (micros() reads 2999) */
  model.now_us = 0xFFFFFFFFull - 2000u;
  const uint64_t before_wrap = hal_time_us();
  model.now_us += 5000u;
  const uint64_t after_wrap = hal_time_us();
  CHECK(after_wrap - before_wrap == 5000u && after_wrap > 0xFFFFFFFFull,
        "across the micros() wrap: %llu -> %llu", (unsigned long long)before_wrap,
        (unsigned long long)after_wrap);
  return failures ? 1 : 0;
}
