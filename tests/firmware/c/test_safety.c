/* Unit tests of firmware/core/safety.c alone (no HAL, no clock): arming, latching and the
 * degraded modes. Expected values are worked out by hand from the policy in safety.h.
 * `test_safety --list` names the tests; `test_safety NAME` runs one (exit 0 = pass). */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "balbot_proto.h"
#include "safety.h"

static int failures;
#define CHECK(cond)                                                          \
  do {                                                                       \
    if (!(cond)) {                                                           \
      failures++;                                                            \
      fprintf(stderr, "%s:%d: CHECK(%s) failed\n", __FILE__, __LINE__, #cond); \
    }                                                                        \
  } while (0)

#define DEG 0.017453292f

/* A healthy, level, settled robot: rearm_tilt 10 deg, att_settle_s 0.25 s, T = 5 ms. */
static balbot_arm_inputs_t good(void) {
  balbot_arm_inputs_t in;
  memset(&in, 0, sizeof in);
  in.have_ticks = true;
  in.servos_set_up = true;
  in.rearm_tilt = 10.0f * DEG;
  in.att_settle = 1.0f;
  in.att_settle_s = 0.25f;
  in.period_s = 0.005f;
  return in;
}

static void a_fresh_module_has_no_latch_and_arms_a_healthy_robot(void) {
  balbot_safety_t s;
  balbot_safety_init(&s);
  CHECK(!balbot_safety_latched(&s));
  CHECK(!balbot_safety_armed(&s, BALBOT_MODE_IDLE));     /* idle is never armed */
  CHECK(balbot_safety_armed(&s, BALBOT_MODE_BALANCE));
  uint32_t faults = 0;
  const balbot_arm_inputs_t in = good();
  CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_REFUSAL_NONE);
  CHECK(faults == 0);
}

static void refusals_come_in_the_order_imu_servo_setup_data_upright_settled(void) {
  balbot_safety_t s;
  balbot_safety_init(&s);
  uint32_t faults = BALBOT_FAULT_MOTOR_MISSING;
  balbot_arm_inputs_t in = good();
  in.have_ticks = false;
  in.pitch = 20.0f * DEG;
  in.att_settle = 0.0f;
  s.imu_bad = true;
  CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_PROTO_MODE_REFUSAL_IMU_FAULT);
  s.imu_bad = false;
  CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_PROTO_MODE_REFUSAL_SERVO_FAULT);
  faults = BALBOT_FAULT_MOTOR_ERROR;
  CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_PROTO_MODE_REFUSAL_SERVO_FAULT);
  faults = 0;
  in.servos_set_up = false; /* issue 22: a servo failed its set-up check or rebooted */
  CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_PROTO_MODE_REFUSAL_SERVO_SETUP);
  in.servos_set_up = true;
  CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_PROTO_MODE_REFUSAL_NO_SENSOR_DATA_YET);
  in.have_ticks = true;
  CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_PROTO_MODE_REFUSAL_NOT_UPRIGHT);
  in.pitch = 0.0f;
  CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_PROTO_MODE_REFUSAL_ATTITUDE_SETTLING);
}

static void each_tilt_estimate_alone_refuses_beyond_rearm_tilt(void) {
  balbot_safety_t s;
  balbot_safety_init(&s);
  uint32_t faults = 0;
  for (int k = 0; k < 3; ++k) {
    for (int sign = -1; sign <= 1; sign += 2) {
      balbot_arm_inputs_t in = good();
      float *angle = k == 0 ? &in.pitch : k == 1 ? &in.lib_pitch : &in.acc_tilt;
      *angle = (float)sign * 10.5f * DEG;        /* just beyond 10 deg */
      CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_PROTO_MODE_REFUSAL_NOT_UPRIGHT);
      *angle = (float)sign * 9.5f * DEG;         /* just within */
      CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_REFUSAL_NONE);
    }
  }
  balbot_arm_inputs_t in = good();
  in.acc_tilt = NAN;                             /* an implausible reading is not upright */
  CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_PROTO_MODE_REFUSAL_NOT_UPRIGHT);
}

static void settled_means_within_half_a_period_of_att_settle_s(void) {
  balbot_safety_t s;
  balbot_safety_init(&s);
  uint32_t faults = 0;
  balbot_arm_inputs_t in = good();
  in.att_settle = 0.2465f;          /* + 2.5 ms = 0.249 s < 0.25 s */
  CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_PROTO_MODE_REFUSAL_ATTITUDE_SETTLING);
  in.att_settle = 0.2485f;          /* + 2.5 ms = 0.251 s */
  CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_REFUSAL_NONE);
}

static void arming_clears_the_latches_and_only_the_tilt_and_imu_bits(void) {
  balbot_safety_t s;
  balbot_safety_init(&s);
  s.tilt_latched = s.imu_latched = s.motor_latched = true;
  CHECK(!balbot_safety_armed(&s, BALBOT_MODE_BALANCE));
  CHECK(!balbot_safety_may_drive(&s, BALBOT_MODE_BALANCE));
  uint32_t faults = BALBOT_FAULT_TILT | BALBOT_FAULT_IMU | BALBOT_FAULT_LOW_BATTERY |
                    BALBOT_FAULT_OVERRUN;
  const balbot_arm_inputs_t in = good();
  CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_REFUSAL_NONE);
  CHECK(!balbot_safety_latched(&s));
  CHECK(faults == (BALBOT_FAULT_LOW_BATTERY | BALBOT_FAULT_OVERRUN));
  CHECK(balbot_safety_may_drive(&s, BALBOT_MODE_TRACK));
  CHECK(!balbot_safety_may_drive(&s, BALBOT_MODE_IDLE));
}

static void a_refused_arm_changes_nothing(void) {
  balbot_safety_t s;
  balbot_safety_init(&s);
  s.tilt_latched = true;
  uint32_t faults = BALBOT_FAULT_TILT;
  balbot_arm_inputs_t in = good();
  in.pitch = 30.0f * DEG;
  CHECK(balbot_safety_arm(&s, &in, &faults) == BALBOT_PROTO_MODE_REFUSAL_NOT_UPRIGHT);
  CHECK(s.tilt_latched && faults == BALBOT_FAULT_TILT);
}

static void an_imu_failure_latches_only_while_driving(void) {
  balbot_safety_t s;
  balbot_safety_init(&s);
  uint32_t faults = 0;
  balbot_safety_imu(&s, false, BALBOT_MODE_IDLE, &faults);
  CHECK(faults == BALBOT_FAULT_IMU && !s.imu_latched && s.imu_bad);
  balbot_safety_imu(&s, true, BALBOT_MODE_IDLE, &faults);
  CHECK(faults == 0 && !s.imu_bad);                   /* idle: back by itself */
  balbot_safety_imu(&s, false, BALBOT_MODE_BALANCE, &faults);
  balbot_safety_imu(&s, true, BALBOT_MODE_BALANCE, &faults);
  CHECK(s.imu_latched && faults == BALBOT_FAULT_IMU); /* driving: stays until re-armed */
  CHECK(!balbot_safety_may_drive(&s, BALBOT_MODE_BALANCE));
}

/* Issue 22, 2 % of bus packets lost: a servo may miss three group reads in a row (safety.h:
 * BALBOT_SAFETY_MOTOR_MISSES_TOLERATED), the fourth is a fault. A wheel's miss skips the
 * period; a knee's alone lets the step run on its last position. */
static void three_missed_reads_in_a_row_are_tolerated_the_fourth_is_a_fault(void) {
  balbot_safety_t s;
  balbot_safety_init(&s);
  uint32_t faults = 0;
  const uint8_t all = 0x0F, no_left_wheel = 0x0E, no_right_knee = 0x07;
  for (int k = 0; k < 3; k++) {
    CHECK(balbot_safety_motors(&s, no_left_wheel, false, &faults) == BALBOT_MOTORS_MISSED);
    CHECK(faults == 0);
  }
  CHECK(balbot_safety_motors(&s, no_left_wheel, false, &faults) == BALBOT_MOTORS_FAILED);
  CHECK(faults == BALBOT_FAULT_MOTOR_MISSING);
  /* while motor_missing is set, no further miss is tolerated */
  CHECK(balbot_safety_motors(&s, all, false, &faults) == BALBOT_MOTORS_OK);
  CHECK(faults == 0);
  CHECK(balbot_safety_motors(&s, 0x00, false, &faults) == BALBOT_MOTORS_MISSED);
  CHECK(balbot_safety_motors(&s, all, false, &faults) == BALBOT_MOTORS_OK); /* count reset */
  for (int k = 0; k < 3; k++)
    CHECK(balbot_safety_motors(&s, 0x00, false, &faults) == BALBOT_MOTORS_MISSED);
  CHECK(balbot_safety_motors(&s, all, false, &faults) == BALBOT_MOTORS_OK);
  /* a knee's misses: the step runs (wheels fresh) until the fourth in a row */
  for (int k = 0; k < 3; k++) {
    CHECK(balbot_safety_motors(&s, no_right_knee, false, &faults) == BALBOT_MOTORS_OK);
    CHECK(faults == 0);
  }
  CHECK(balbot_safety_motors(&s, no_right_knee, false, &faults) == BALBOT_MOTORS_FAILED);
  CHECK(faults == BALBOT_FAULT_MOTOR_MISSING);
  faults = BALBOT_FAULT_MOTOR_MISSING;
  balbot_safety_init(&s);
  CHECK(balbot_safety_motors(&s, no_left_wheel, false, &faults) == BALBOT_MOTORS_FAILED);
}

static void a_hardware_error_is_never_tolerated(void) {
  balbot_safety_t s;
  balbot_safety_init(&s);
  uint32_t faults = 0;
  CHECK(balbot_safety_motors(&s, 0x0F, true, &faults) == BALBOT_MOTORS_FAILED);
  CHECK(faults == BALBOT_FAULT_MOTOR_ERROR);
  CHECK(balbot_safety_motors(&s, 0x00, true, &faults) == BALBOT_MOTORS_FAILED);
  CHECK(faults == (BALBOT_FAULT_MOTOR_ERROR | BALBOT_FAULT_MOTOR_MISSING));
  balbot_safety_motors_failed(&s);
  CHECK(s.motor_latched && !balbot_safety_may_drive(&s, BALBOT_MODE_BALANCE));
}

static void blind_knees_hold_only_in_an_active_mode_with_healthy_servos(void) {
  CHECK(balbot_safety_knees_hold(BALBOT_MODE_BALANCE, true));
  CHECK(!balbot_safety_knees_hold(BALBOT_MODE_BALANCE, false));
  CHECK(!balbot_safety_knees_hold(BALBOT_MODE_IDLE, true));
}

static void a_silent_host_drops_every_driving_mode_to_balance(void) {
  const uint64_t timeout = 500000u;
  const uint8_t driving[3] = {BALBOT_MODE_TELEOP, BALBOT_MODE_TRACK, BALBOT_MODE_ONBOARD};
  for (int i = 0; i < 3; ++i) {
    uint32_t faults = 0;
    CHECK(!balbot_safety_host(driving[i], timeout, timeout, &faults) && faults == 0);
    CHECK(balbot_safety_host(driving[i], timeout + 1u, timeout, &faults));
    CHECK(faults == BALBOT_FAULT_HOST_TIMEOUT);
  }
  uint32_t faults = 0;   /* balance and idle are where a lost host leaves the robot */
  CHECK(!balbot_safety_host(BALBOT_MODE_BALANCE, 10u * timeout, timeout, &faults));
  CHECK(!balbot_safety_host(BALBOT_MODE_IDLE, 10u * timeout, timeout, &faults));
  CHECK(faults == 0);
}

static void either_pitch_beyond_the_cutoff_latches_a_nan_too(void) {
  const float cut = 35.0f * DEG;
  balbot_safety_t s;
  balbot_safety_init(&s);
  uint32_t faults = 0;
  balbot_safety_tilt(&s, cut, -cut, cut, &faults);   /* at the cutoff: still within */
  CHECK(!s.tilt_latched && faults == 0);
  balbot_safety_tilt(&s, 0.0f, -36.0f * DEG, cut, &faults);
  CHECK(s.tilt_latched && faults == BALBOT_FAULT_TILT);
  balbot_safety_tilt(&s, 0.0f, 0.0f, cut, &faults);  /* upright again: still latched */
  CHECK(s.tilt_latched && faults == BALBOT_FAULT_TILT);
  balbot_safety_init(&s);
  faults = 0;
  balbot_safety_tilt(&s, NAN, 0.0f, cut, &faults);
  CHECK(s.tilt_latched && faults == BALBOT_FAULT_TILT);
}

static void refusal_texts_are_what_the_host_reads(void) {
  /* the texts hosts have matched since issue 8 (host/link.py, docs/design.md) */
  CHECK(strcmp(balbot_safety_refusal_text(BALBOT_PROTO_MODE_REFUSAL_ATTITUDE_SETTLING),
               "attitude settling") == 0);
  CHECK(strcmp(balbot_safety_refusal_text(BALBOT_PROTO_MODE_REFUSAL_NO_SENSOR_DATA_YET),
               "no sensor data yet") == 0);
  CHECK(strcmp(balbot_safety_refusal_text(BALBOT_PROTO_MODE_REFUSAL_NOT_UPRIGHT),
               "not upright") == 0);
  CHECK(strcmp(balbot_safety_refusal_text(BALBOT_PROTO_MODE_REFUSAL_IMU_FAULT), "IMU fault") == 0);
  CHECK(strcmp(balbot_safety_refusal_text(BALBOT_PROTO_MODE_REFUSAL_SERVO_FAULT),
               "servo fault") == 0);
  CHECK(strcmp(balbot_safety_refusal_text(BALBOT_PROTO_MODE_REFUSAL_NO_SUCH_MODE),
               "no such mode") == 0);
  for (unsigned r = 1; r <= BALBOT_PROTO_MODE_REFUSAL_COUNT; ++r)   /* nack.reason: char[32] */
    CHECK(strlen(balbot_safety_refusal_text((balbot_refusal_t)r)) < 32u);
}

typedef struct {
  const char *name;
  void (*fn)(void);
} test_t;
#define T(f) {#f, f}
static const test_t tests[] = {
    T(a_fresh_module_has_no_latch_and_arms_a_healthy_robot),
    T(refusals_come_in_the_order_imu_servo_setup_data_upright_settled),
    T(each_tilt_estimate_alone_refuses_beyond_rearm_tilt),
    T(settled_means_within_half_a_period_of_att_settle_s),
    T(arming_clears_the_latches_and_only_the_tilt_and_imu_bits),
    T(a_refused_arm_changes_nothing),
    T(an_imu_failure_latches_only_while_driving),
    T(three_missed_reads_in_a_row_are_tolerated_the_fourth_is_a_fault),
    T(a_hardware_error_is_never_tolerated),
    T(blind_knees_hold_only_in_an_active_mode_with_healthy_servos),
    T(a_silent_host_drops_every_driving_mode_to_balance),
    T(either_pitch_beyond_the_cutoff_latches_a_nan_too),
    T(refusal_texts_are_what_the_host_reads),
};

int main(int argc, char **argv) {
  const size_t n = sizeof tests / sizeof tests[0];
  if (argc == 2 && strcmp(argv[1], "--list") == 0) {
    for (size_t i = 0; i < n; ++i) printf("%s\n", tests[i].name);
    return 0;
  }
  for (size_t i = 0; i < n; ++i)
    if (argc < 2 || strcmp(argv[1], tests[i].name) == 0) tests[i].fn();
  return failures ? 1 : 0;
}
