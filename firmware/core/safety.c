/* balbot safety decisions: see safety.h for the policy. */
#include "safety.h"

#include <math.h>
#include <string.h>

#include "balbot_proto.h"

static void set_bit(uint32_t *faults, uint32_t bit, bool on) {
  if (on) *faults |= bit;
  else *faults &= ~bit;
}

void balbot_safety_init(balbot_safety_t *s) { memset(s, 0, sizeof *s); }

bool balbot_safety_latched(const balbot_safety_t *s) {
  return s->tilt_latched || s->motor_latched || s->imu_latched;
}

bool balbot_safety_armed(const balbot_safety_t *s, uint8_t mode) {
  return mode != BALBOT_MODE_IDLE && !balbot_safety_latched(s);
}

balbot_refusal_t balbot_safety_arm(balbot_safety_t *s, const balbot_arm_inputs_t *in,
                                   uint32_t *faults) {
  /* Only near upright, with fresh sensor data, every servo answering and the IMU working;
   * upright by the filter and by the accelerometer alone (a robot tilted at boot looks
   * level to the IMU library's filter for its first second), and only once the attitude
   * estimate has converged (control_step's att_settle). */
  const float r = in->rearm_tilt;
  const bool upright = fabsf(in->pitch) < r && fabsf(in->acc_tilt) < r && fabsf(in->lib_pitch) < r;
  const bool settled = in->att_settle + 0.5f * in->period_s >= in->att_settle_s;
  if (s->imu_bad) return BALBOT_PROTO_MODE_REFUSAL_IMU_FAULT;
  if (*faults & (BALBOT_FAULT_MOTOR_MISSING | BALBOT_FAULT_MOTOR_ERROR))
    return BALBOT_PROTO_MODE_REFUSAL_SERVO_FAULT;
  if (!in->servos_set_up) return BALBOT_PROTO_MODE_REFUSAL_SERVO_SETUP;
  if (!in->have_ticks) return BALBOT_PROTO_MODE_REFUSAL_NO_SENSOR_DATA_YET;
  if (!upright) return BALBOT_PROTO_MODE_REFUSAL_NOT_UPRIGHT;
  if (!settled) return BALBOT_PROTO_MODE_REFUSAL_ATTITUDE_SETTLING; /* transient */
  s->tilt_latched = s->motor_latched = s->imu_latched = false;
  set_bit(faults, BALBOT_FAULT_TILT, false);
  set_bit(faults, BALBOT_FAULT_IMU, false);
  return BALBOT_REFUSAL_NONE;
}

const char *balbot_safety_refusal_text(balbot_refusal_t r) {
  switch (r) {
  case BALBOT_PROTO_MODE_REFUSAL_NO_SUCH_MODE: return BALBOT_PROTO_MODE_REFUSAL_NO_SUCH_MODE_TEXT;
  case BALBOT_PROTO_MODE_REFUSAL_IMU_FAULT: return BALBOT_PROTO_MODE_REFUSAL_IMU_FAULT_TEXT;
  case BALBOT_PROTO_MODE_REFUSAL_SERVO_FAULT: return BALBOT_PROTO_MODE_REFUSAL_SERVO_FAULT_TEXT;
  case BALBOT_PROTO_MODE_REFUSAL_SERVO_SETUP: return BALBOT_PROTO_MODE_REFUSAL_SERVO_SETUP_TEXT;
  case BALBOT_PROTO_MODE_REFUSAL_NO_SENSOR_DATA_YET:
    return BALBOT_PROTO_MODE_REFUSAL_NO_SENSOR_DATA_YET_TEXT;
  case BALBOT_PROTO_MODE_REFUSAL_NOT_UPRIGHT: return BALBOT_PROTO_MODE_REFUSAL_NOT_UPRIGHT_TEXT;
  case BALBOT_PROTO_MODE_REFUSAL_ATTITUDE_SETTLING:
    return BALBOT_PROTO_MODE_REFUSAL_ATTITUDE_SETTLING_TEXT;
  default: return "";
  }
}

void balbot_safety_imu(balbot_safety_t *s, bool imu_ok, uint8_t mode, uint32_t *faults) {
  s->imu_bad = !imu_ok;
  /* Latched like a tilt: once the IMU failed while driving, re-arming needs a mode command
   * (and the upright check), never just the IMU coming back. */
  if (!imu_ok && mode != BALBOT_MODE_IDLE) s->imu_latched = true;
  set_bit(faults, BALBOT_FAULT_IMU, !imu_ok || s->imu_latched);
}

balbot_motors_verdict_t balbot_safety_motors(balbot_safety_t *s, uint8_t answered,
                                             bool hw_error, uint32_t *faults) {
  const bool was_missing = (*faults & BALBOT_FAULT_MOTOR_MISSING) != 0u;
  bool missing = false, wheel_missed = false;
  for (int i = 0; i < 4; i++) {
    if ((answered >> i) & 1u) {
      s->motor_misses[i] = 0;
      continue;
    }
    if (s->motor_misses[i] < 0xFFu) s->motor_misses[i]++;
    if (was_missing || s->motor_misses[i] > BALBOT_SAFETY_MOTOR_MISSES_TOLERATED) missing = true;
    if (i < 2) wheel_missed = true; /* HAL_WHEEL_L, HAL_WHEEL_R */
  }
  if (hw_error && answered != 0x0Fu) missing = true; /* a fault anyway: no miss tolerated */
  if (!missing && !hw_error && wheel_missed) return BALBOT_MOTORS_MISSED;
  set_bit(faults, BALBOT_FAULT_MOTOR_MISSING, missing);
  set_bit(faults, BALBOT_FAULT_MOTOR_ERROR, hw_error);
  return missing || hw_error ? BALBOT_MOTORS_FAILED : BALBOT_MOTORS_OK;
}

void balbot_safety_motors_failed(balbot_safety_t *s) { s->motor_latched = true; }

bool balbot_safety_knees_hold(uint8_t mode, bool motors_ok) {
  return mode != BALBOT_MODE_IDLE && motors_ok;
}

bool balbot_safety_host(uint8_t mode, uint64_t host_age_us, uint64_t timeout_us,
                        uint32_t *faults) {
  const bool moving = mode == BALBOT_MODE_TELEOP || mode == BALBOT_MODE_TRACK ||
                      mode == BALBOT_MODE_ONBOARD;
  if (!moving || host_age_us <= timeout_us) return false;
  set_bit(faults, BALBOT_FAULT_HOST_TIMEOUT, true);
  return true;
}

void balbot_safety_tilt(balbot_safety_t *s, float pitch, float lib_pitch, float cutoff,
                        uint32_t *faults) {
  /* Written so that a NaN pitch counts as tilted (fabsf(NaN) > x is false). Either estimate
   * beyond the cutoff cuts: the fused one follows a sudden tilt through the gyro only, the
   * IMU library's own filter through its accelerometer as well. */
  if (!(fabsf(pitch) <= cutoff) || !(fabsf(lib_pitch) <= cutoff)) s->tilt_latched = true;
  set_bit(faults, BALBOT_FAULT_TILT, s->tilt_latched);
}

bool balbot_safety_may_drive(const balbot_safety_t *s, uint8_t mode) {
  return mode != BALBOT_MODE_IDLE && !balbot_safety_latched(s);
}
