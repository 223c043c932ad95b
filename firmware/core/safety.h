/* balbot safety: the arming, latching and degraded-mode decisions of the core in one place,
 * free of the HAL and the clock (balbot.c feeds it what it sensed; tests/firmware/c/
 * test_safety.c drives it alone).
 *
 * Inputs: sensor health (the IMU read), servo health (the group read: answered, hardware
 * error), tilt estimates (fused pitch, cIMU's pitch, the accelerometer's tilt), attitude
 * settling (control_step's att_settle), host age. Outputs: the arm decision (a refusal of
 * codegen/protocol.toml's mode_refusal enum, or none), the latches, and the fault bits
 * (BALBOT_FAULT_*) it owns, written into the status word: tilt, imu, motor_missing,
 * motor_error, host_timeout.
 *
 * Policy: a tilt, an IMU failure while driving, or a servo fault latches; a latch keeps
 * the wheels off (zero goal, torque off) until a mode command re-arms, and re-arming
 * needs everything healthy, both pitch estimates and the accelerometer within
 * rearm_tilt_deg, and the attitude estimate settled. A servo missing up to
 * BALBOT_SAFETY_MOTOR_MISSES_TOLERATED group reads in a row is tolerated (a wheel: the
 * period is skipped, the servos keep their last goals; a knee: its last position is
 * used); a hardware error never is. Blind (IMU or servos failed): the wheels stop; the knees hold unless a servo
 * is the problem. A silent host in a driving mode drops to balance in place. */
#ifndef BALBOT_SAFETY_H
#define BALBOT_SAFETY_H

#include <stdbool.h>
#include <stdint.h>

#include "balbot.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Lost or corrupt packets must not drop a balancing robot: a servo may miss this many
 * group reads in a row (a wheel's miss skips the period, the servos keep their last goals;
 * a knee's runs the step on its last position); one more in a row is a fault. At 2 % of
 * packets lost a wheel's read fails ~6 % of periods: four in a row ~1e-5 (one per ~7
 * minutes at 200 Hz); a silent wheel is off after 4 periods (20 ms at 200 Hz). */
#define BALBOT_SAFETY_MOTOR_MISSES_TOLERATED 3u

/* Refusals: codegen/protocol.toml enum mode_refusal (BALBOT_PROTO_MODE_REFUSAL_*). */
typedef uint8_t balbot_refusal_t;
#define BALBOT_REFUSAL_NONE 0u

typedef struct {
  bool tilt_latched, motor_latched, imu_latched;
  bool imu_bad;          /* the last IMU read failed or was not finite */
  uint8_t motor_misses[4]; /* per servo (HAL_WHEEL_L..HAL_KNEE_R): group reads missed in
                            * a row */
} balbot_safety_t;

/* What arming looks at (angles in rad). */
typedef struct {
  bool have_ticks;                   /* the last step sensed everything */
  bool servos_set_up;                /* the servo set-up's verdict is ok (hal_motors_setup) */
  float pitch, lib_pitch, acc_tilt;  /* fused, cIMU's filter, the accelerometer alone */
  float rearm_tilt;                  /* param rearm_tilt_deg, in rad */
  float att_settle, att_settle_s;    /* control_step's settle time, param att_settle_s */
  float period_s;                    /* the control period */
} balbot_arm_inputs_t;

typedef enum {
  BALBOT_MOTORS_OK,     /* the wheels answered, a knee at most missed a tolerated read; no
                         * hardware error */
  BALBOT_MOTORS_MISSED, /* a wheel's tolerated miss: skip this period */
  BALBOT_MOTORS_FAILED  /* a fault (bits set): stop */
} balbot_motors_verdict_t;

void balbot_safety_init(balbot_safety_t *s);
bool balbot_safety_latched(const balbot_safety_t *s);
/* A mode other than idle with no latch: the robot is armed (no check needed). */
bool balbot_safety_armed(const balbot_safety_t *s, uint8_t mode);
/* Arming from idle or a latch: BALBOT_REFUSAL_NONE and the latches (and the tilt and IMU
 * bits) cleared, or why not (nothing changed). */
balbot_refusal_t balbot_safety_arm(balbot_safety_t *s, const balbot_arm_inputs_t *in,
                                   uint32_t *faults);
/* The text a nack carries for a refusal (protocol.toml's `text`). */
const char *balbot_safety_refusal_text(balbot_refusal_t r);
/* This step's IMU read: latched when it failed while driving (mode not idle). */
void balbot_safety_imu(balbot_safety_t *s, bool imu_ok, uint8_t mode, uint32_t *faults);
/* This step's group read: bit i of `answered` set when servo i (HAL_WHEEL_L..HAL_KNEE_R)
 * answered; `faults` holds motor_missing from earlier steps (then no miss is tolerated). */
balbot_motors_verdict_t balbot_safety_motors(balbot_safety_t *s, uint8_t answered,
                                             bool hw_error, uint32_t *faults);
/* After a step that could not balance because of the servos: latch. */
void balbot_safety_motors_failed(balbot_safety_t *s);
/* Blind: do the knees keep holding? Only in an active mode and with the servos healthy. */
bool balbot_safety_knees_hold(uint8_t mode, bool motors_ok);
/* A driving mode whose host has been silent for longer than timeout_us: true = drop to
 * balance (host_timeout set). */
bool balbot_safety_host(uint8_t mode, uint64_t host_age_us, uint64_t timeout_us,
                        uint32_t *faults);
/* Either pitch estimate beyond the cutoff (rad; a NaN counts as tilted): latch. */
void balbot_safety_tilt(balbot_safety_t *s, float pitch, float lib_pitch, float cutoff,
                        uint32_t *faults);
/* May the wheels be driven this step? */
bool balbot_safety_may_drive(const balbot_safety_t *s, uint8_t mode);

#ifdef __cplusplus
}
#endif
#endif /* BALBOT_SAFETY_H */
