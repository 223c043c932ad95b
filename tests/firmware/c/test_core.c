/* Host tests of the balbot core (safety, modes, loop timing, link) against the fake HAL.
 * `test_core --list` names the tests; `test_core NAME` runs one (exit 0 = pass). Time is
 * the fake's simulated clock only: nothing depends on this machine's speed. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "balbot.h"
#include "balbot_config.h"
#include "balbot_proto.h"
#include "fake_hal.h"
#include "link.h"
#include "param_store.h"

static int failures;
#define CHECK(cond, ...)                                              \
  do {                                                                \
    if (!(cond)) {                                                    \
      failures++;                                                     \
      fprintf(stderr, "%s:%d: CHECK(%s) failed: ", __FILE__, __LINE__, #cond); \
      fprintf(stderr, __VA_ARGS__);                                   \
      fprintf(stderr, "\n");                                          \
    }                                                                 \
  } while (0)

#define PERIOD BALBOT_CONTROL_PERIOD_US
static const balbot_status_t *st;

/* Poll every 1 ms of simulated time for `us`. */
static void run_for(uint64_t us) {
  const uint64_t end = fake.now_us + us;
  while (fake.now_us < end) {
    balbot_poll();
    fake.now_us += 1000u;
  }
}

static void boot(void) {
  fake_reset();
  balbot_init();
  st = balbot_status();
  /* sensed steps, and the attitude estimate steady for att_settle_s (0.25 s), so arming is
   * possible */
  run_for(300000);
}

static void arm(balbot_mode_t mode) {
  CHECK(balbot_set_mode(mode), "arming refused (faults 0x%x)", (unsigned)st->faults);
  run_for(2 * PERIOD);
}

/* ---- tilt cutoff ------------------------------------------------------------------ */

static void tilt_cutoff_turns_wheel_torque_off_within_one_period(void) {
  boot();
  arm(BALBOT_MODE_BALANCE);
  CHECK(fake.wheels_on, "wheels not on after arming");
  fake_set_pitch_deg(40.0f); /* beyond tilt_cutoff_deg = 35 */
  const uint64_t t0 = fake.now_us;
  while (fake.wheels_on && fake.now_us - t0 <= PERIOD + 1000u) {
    balbot_poll();
    fake.now_us += 100u;
  }
  CHECK(!fake.wheels_on, "wheel torque still on one period after the tilt");
  CHECK(st->faults & BALBOT_FAULT_TILT, "no tilt fault");
  run_for(200000);
  CHECK(!fake.wheels_on && fake.max_abs_wheel_goal_while_off == 0,
        "wheels re-enabled or driven while tilted");
  CHECK(fake.knees_on, "knees should keep holding after a tilt cutoff");
}

static void rearm_needs_upright_and_a_mode_command(void) {
  boot();
  arm(BALBOT_MODE_BALANCE);
  fake_set_pitch_deg(-50.0f);
  run_for(3 * PERIOD);
  fake_set_pitch_deg(10.0f); /* below the cutoff, above rearm_tilt_deg = 3 */
  run_for(100000);
  CHECK(!fake.wheels_on, "re-armed by itself at 10 deg");
  CHECK(!balbot_set_mode(BALBOT_MODE_BALANCE), "mode command accepted at 10 deg");
  fake_set_pitch_deg(1.0f);
  run_for(100000);
  CHECK(!fake.wheels_on, "re-armed without a mode command");
  CHECK(st->faults & BALBOT_FAULT_TILT, "tilt fault cleared without a mode command");
  CHECK(balbot_set_mode(BALBOT_MODE_BALANCE), "mode command refused near upright");
  run_for(2 * PERIOD);
  CHECK(fake.wheels_on, "wheels not on after re-arming");
  CHECK(!(st->faults & BALBOT_FAULT_TILT), "tilt fault still set after re-arming");
}

/* ---- host watchdog ---------------------------------------------------------------- */

/* ---- attitude convergence after boot ------------------------------------------------ */

/* OpenCR's IMU library after begin(): Madgwick (beta 0.1) starts level and turns toward the
 * true tilt at 2 beta = 0.2 rad/s = 11.46 deg/s while the gyro reads ~0. A robot tilted 20 deg
 * at boot shows 0..3 deg ("upright") for its first 0.26 s, and reaches 20 deg after 1.75 s. */
static void a_robot_tilted_at_boot_cannot_be_armed_while_the_estimate_converges(void) {
  fake_reset();
  balbot_init();
  st = balbot_status();
  unsigned tries = 0, accepted = 0;
  for (uint64_t t = 0; t < 3000000u; t += 1000u) {
    const float est = fminf(11.46f * (float)t * 1e-6f, 20.0f);
    fake.imu.rpy_deg[1] = est;          /* cIMU's estimate, converging */
    fake_set_accel_pitch_deg(20.0f);    /* the accelerometer sees the true tilt */
    balbot_poll();
    fake.now_us += 1000u;
    if (t % 20000u == 0) {
      ++tries;
      if (balbot_set_mode(BALBOT_MODE_BALANCE)) {
        ++accepted;
        (void)balbot_set_mode(BALBOT_MODE_IDLE);
      }
    }
  }
  CHECK(tries == 150 && accepted == 0, "armed %u of %u times while the estimate converged",
        accepted, tries);
  CHECK(!fake.wheels_on, "wheels on");
}

/* The accelerometer's own tilt is the one arming guard no tunable switches off: with
 * att_settle_s = 0 (its allowed minimum) the settle check passes at once, and with
 * attitude_source 0 the pitch is cIMU's, which reads < 3 deg (rearm_tilt_deg) for the first
 * 3 / 11.46 = 0.26 s after boot of a robot tilted 20 deg. Level, the same robot arms. */
static void the_accelerometer_refuses_a_robot_tilted_at_boot_whatever_the_settle_setting(void) {
  fake_reset();
  balbot_init();
  st = balbot_status();
  CHECK(balbot_param_set(BALBOT_P_ATT_SETTLE_S, 0.0f) &&
            balbot_param_set(BALBOT_P_ATTITUDE_SOURCE, 0.0f), "parameters refused");
  unsigned tries = 0, accepted = 0;
  for (uint64_t t = 0; t < 240000u; t += 1000u) {
    fake.imu.rpy_deg[1] = 11.46f * (float)t * 1e-6f; /* cIMU's estimate, converging */
    fake_set_accel_pitch_deg(20.0f);
    balbot_poll();
    fake.now_us += 1000u;
    if (t >= 20000u && t % 20000u == 0) {
      ++tries;
      if (balbot_set_mode(BALBOT_MODE_BALANCE)) {
        ++accepted;
        (void)balbot_set_mode(BALBOT_MODE_IDLE);
      }
    }
  }
  CHECK(tries == 11 && accepted == 0, "armed %u of %u times, tilted 20 deg", accepted, tries);
  fake.imu.rpy_deg[1] = 0.0f;
  fake_set_accel_pitch_deg(0.0f);
  run_for(20000);
  CHECK(balbot_set_mode(BALBOT_MODE_BALANCE), "refused once level: %s", balbot_mode_refusal());
}

static void a_level_robot_is_armable_once_the_estimate_has_been_steady(void) {
  fake_reset();
  balbot_init();
  st = balbot_status();
  run_for(100000); /* 0.1 s < att_settle_s = 0.25 s */
  CHECK(!balbot_set_mode(BALBOT_MODE_BALANCE), "armed before the estimate could settle");
  run_for(200000);
  CHECK(balbot_set_mode(BALBOT_MODE_BALANCE), "a steady level robot was refused");
}

static void host_silence_stops_and_balances_in_place(void) {
  boot();
  arm(BALBOT_MODE_TELEOP);
  /* within max_speed 0.28 m/s / max_yaw_rate 0.8 rad/s (robot.toml [safety]) */
  CHECK(balbot_set_setpoint(0.2f, 0.5f, 0.0f), "setpoint refused");
  run_for(400000); /* < host_timeout_ms = 500 */
  CHECK(st->mode == BALBOT_MODE_TELEOP && !(st->faults & BALBOT_FAULT_HOST_TIMEOUT),
        "timed out early (mode %u)", st->mode);
  CHECK(st->v_ref > 0.19f, "v_ref %f: setpoint not followed", (double)st->v_ref);
  run_for(150000); /* now past the timeout */
  CHECK(st->mode == BALBOT_MODE_BALANCE, "mode %u after host silence", st->mode);
  CHECK(st->faults & BALBOT_FAULT_HOST_TIMEOUT, "no host_timeout fault");
  run_for(1000000);
  CHECK(fabsf(st->v_ref) < 1e-6f && fabsf(st->w_ref) < 1e-6f, "still moving: v_ref %f w_ref %f",
        (double)st->v_ref, (double)st->w_ref);
  CHECK(fake.wheels_on, "balancing in place needs the wheels");
}

static void heartbeats_keep_the_host_alive(void) {
  boot();
  arm(BALBOT_MODE_TELEOP);
  balbot_set_setpoint(0.2f, 0.0f, 0.0f);
  for (int i = 0; i < 30; ++i) {
    run_for(100000);
    balbot_heartbeat();
  }
  CHECK(st->mode == BALBOT_MODE_TELEOP && !(st->faults & BALBOT_FAULT_HOST_TIMEOUT),
        "timed out despite heartbeats");
}

/* ---- motor faults ----------------------------------------------------------------- */

static void a_silent_servo_stops_safely_without_stalling_the_loop(void) {
  boot();
  arm(BALBOT_MODE_BALANCE);
  /* each read with a silent servo waits the packet timeout: HAL_MOTORS_READ_TIMEOUT_MS
   * (2 ms), counted in millis() ticks: fires within 3 ms (hal_opencr.cpp) */
  fake.failed_read_cost_us = 3000u;
  fake.motors.ok_mask = 0x07u;       /* right knee silent */
  const uint32_t steps0 = st->steps, reads0 = fake.motor_reads;
  run_for(2000000);
  CHECK(st->faults & BALBOT_FAULT_MOTOR_MISSING, "no motor_missing fault");
  CHECK(!fake.wheels_on, "wheels still on with a servo missing");
  const uint32_t reads = fake.motor_reads - reads0, steps = st->steps - steps0;
  CHECK(reads <= 12u, "%u reads in 2 s: every loop pays the bus timeout", reads);
  CHECK(steps >= 350u, "only %u control steps in 2 s", steps);
  CHECK(!balbot_set_mode(BALBOT_MODE_BALANCE), "re-armed with a servo missing");
  fake.motors.ok_mask = 0x0Fu; /* it answers again: noticed at the next (backed-off) read */
  run_for(1100000);
  CHECK(!(st->faults & BALBOT_FAULT_MOTOR_MISSING), "fault not cleared after the servo came back");
  CHECK(!fake.wheels_on, "re-armed without a mode command");
  CHECK(balbot_set_mode(BALBOT_MODE_BALANCE), "re-arm refused after the servo came back");
  run_for(2 * PERIOD);
  CHECK(fake.wheels_on, "wheels not back on");
}

static void one_lost_status_packet_does_not_drop_the_robot(void) {
  boot();
  arm(BALBOT_MODE_BALANCE);
  const uint32_t reads0 = fake.motor_reads;
  fake.motors.ok_mask = 0x07u; /* one group read comes back incomplete... */
  while (fake.motor_reads == reads0) run_for(PERIOD / 5);
  fake.motors.ok_mask = 0x0Fu; /* ...the next one is fine again */
  run_for(4 * PERIOD);
  CHECK(!(st->faults & (BALBOT_FAULT_MOTOR_MISSING | BALBOT_FAULT_MOTOR_ERROR)),
        "one lost packet raised a motor fault (faults 0x%x)", (unsigned)st->faults);
  CHECK(fake.wheels_on, "one lost packet turned the wheels off");
  CHECK(st->mode == BALBOT_MODE_BALANCE, "one lost packet left mode balance");
  /* three in a row are tolerated too (BALBOT_SAFETY_MOTOR_MISSES_TOLERATED), four are a
   * fault */
  const uint32_t reads1 = fake.motor_reads;
  fake.motors.ok_mask = 0x07u;
  while (fake.motor_reads < reads1 + 3u) run_for(PERIOD / 5);
  CHECK(!(st->faults & BALBOT_FAULT_MOTOR_MISSING) && fake.wheels_on,
        "three failed reads in a row dropped the robot (faults 0x%x)", (unsigned)st->faults);
  while (fake.motor_reads < reads1 + 4u) run_for(PERIOD / 5);
  run_for(PERIOD);
  CHECK(st->faults & BALBOT_FAULT_MOTOR_MISSING, "four failed reads in a row: no fault");
  CHECK(!fake.wheels_on, "four failed reads in a row: wheels still on");
}

/* Issue 22: a knee's lost status packet does not skip the step (the wheels answered): it
 * runs on the knee's last position, not on the empty fields of the partial read. */
static void a_knees_lost_status_runs_the_step_on_its_last_position(void) {
  boot();
  arm(BALBOT_MODE_BALANCE);
  run_for(4 * PERIOD);
  const float knee_r = st->knee_r;
  const uint32_t steps0 = st->steps, writes0 = fake.motor_writes, reads0 = fake.motor_reads;
  fake.motors.ok_mask = 0x07u; /* the right knee's status is lost */
  while (fake.motor_reads == reads0) run_for(1000u);
  fake.motors.ok_mask = 0x0Fu;
  CHECK(st->steps == steps0 + 1u && fake.motor_writes == writes0 + 1u, "the step was skipped");
  CHECK(fabsf(st->knee_r - knee_r) < 1e-3f, "knee_r %g -> %g", (double)knee_r,
        (double)st->knee_r);
  CHECK(fake.wheels_on && !(st->faults & BALBOT_FAULT_MOTOR_MISSING), "faults 0x%x",
        (unsigned)st->faults);
}

static void a_servo_hardware_error_stops_safely(void) {
  boot();
  arm(BALBOT_MODE_BALANCE);
  fake.motors.hw_error[HAL_WHEEL_L] = 0x80u; /* status packet: hardware alert */
  run_for(2 * PERIOD);
  CHECK(st->faults & BALBOT_FAULT_MOTOR_ERROR, "no motor_error fault");
  CHECK(!fake.wheels_on, "wheels on with a servo in hardware error");
}

static void an_imu_failure_turns_the_wheels_off(void) {
  boot();
  arm(BALBOT_MODE_BALANCE);
  fake.imu_ok = false;
  run_for(2 * PERIOD);
  CHECK(st->faults & BALBOT_FAULT_IMU, "no imu fault");
  CHECK(!fake.wheels_on, "balancing blind");
}

/* ---- loop timing ------------------------------------------------------------------ */

static void overruns_are_counted_and_flagged(void) {
  boot();
  CHECK(st->overruns == 0, "overruns at boot: %u", st->overruns);
  fake.imu_cost_us = PERIOD + 1000u; /* every step now takes longer than its period */
  run_for(100000);
  const uint32_t n = st->overruns;
  CHECK(n >= 10u, "only %u overruns counted", n);
  CHECK(st->faults & BALBOT_FAULT_OVERRUN, "no overrun fault");
  fake.imu_cost_us = 0;
  run_for(2 * PERIOD); /* the step in progress may still end late */
  const uint32_t n2 = st->overruns;
  run_for(1500000);
  CHECK(!(st->faults & BALBOT_FAULT_OVERRUN), "overrun fault stuck");
  CHECK(st->overruns == n2, "overruns counted while on time (%u -> %u)", n2, st->overruns);
}

static void a_late_start_runs_one_step_not_a_burst(void) {
  boot();
  const uint32_t s0 = st->steps, o0 = st->overruns;
  fake.now_us += 3u * PERIOD; /* the loop was held up for three periods */
  balbot_poll();
  balbot_poll();
  CHECK(st->steps == s0 + 1u, "%u steps ran at once", st->steps - s0);
  CHECK(st->overruns == o0 + 1u, "overruns %u -> %u", o0, st->overruns);
  run_for(PERIOD * 10u);
  CHECK(st->steps >= s0 + 10u && st->steps <= s0 + 12u, "rate not kept after re-phasing");
}

static void the_loop_runs_at_the_control_rate(void) {
  boot();
  const uint32_t s0 = st->steps;
  run_for(1000000);
  CHECK(st->steps - s0 == BALBOT_CONTROL_RATE_HZ, "%u steps in 1 s", st->steps - s0);
}

/* ---- modes, params, battery ------------------------------------------------------- */

/* Issue 22: a hung board stops the wheels by itself. The IWDG is started at boot with a
 * timeout above the EEPROM's ~1 s page-transfer stall and within its 12-bit 1 ms reload
 * (wdg.c), refreshed once per control step; the wheels' Bus Watchdog is written at boot,
 * 100 ms at most (the 150 ms stop budget), and again on arming after a servo fault. */
static void the_watchdogs_are_started_refreshed_and_set_on_arming(void) {
  boot();
  CHECK(fake.iwdg_timeout_ms > 1000u && fake.iwdg_timeout_ms <= 4095u, "IWDG %u ms",
        (unsigned)fake.iwdg_timeout_ms);
  const uint32_t r0 = fake.iwdg_refreshes, s0 = st->steps;
  run_for(20 * PERIOD);
  CHECK(fake.iwdg_refreshes - r0 == st->steps - s0 && st->steps - s0 >= 19u,
        "%u refreshes in %u steps", (unsigned)(fake.iwdg_refreshes - r0),
        (unsigned)(st->steps - s0));
  CHECK(fake.bus_watchdog_writes == 1u && fake.bus_watchdog >= 1u &&
            fake.bus_watchdog * 20u <= 100u,
        "%u writes at boot, %u x 20 ms", (unsigned)fake.bus_watchdog_writes,
        (unsigned)fake.bus_watchdog);
  arm(BALBOT_MODE_BALANCE);
  run_for(20 * PERIOD);
  CHECK(fake.bus_watchdog_writes == 1u, "re-written with the bus busy all along");
  /* a servo fault (it may have been off the bus): re-written on the next arming */
  fake.motors.ok_mask = 0x0Eu;
  run_for(4 * PERIOD);
  fake.motors.ok_mask = 0x0Fu;
  run_for(300000); /* the read back-off ends; sensing again */
  CHECK(balbot_set_mode(BALBOT_MODE_BALANCE), "re-arm refused (faults 0x%x)",
        (unsigned)st->faults);
  run_for(2 * PERIOD);
  CHECK(fake.bus_watchdog_writes == 2u, "%u writes after a servo fault",
        (unsigned)fake.bus_watchdog_writes);
  /* a stall in idle (an EEPROM page transfer: ~1 s without a poll), then arming */
  CHECK(balbot_set_mode(BALBOT_MODE_IDLE), "idle refused");
  run_for(4 * PERIOD);
  fake.now_us += 1000000u;
  run_for(300000);
  CHECK(balbot_set_mode(BALBOT_MODE_BALANCE), "arming refused after the stall");
  run_for(2 * PERIOD);
  CHECK(fake.bus_watchdog_writes == 3u, "%u writes after a 1 s stall",
        (unsigned)fake.bus_watchdog_writes);
}

/* Issue 22: torque is read back from the period after it was switched on, so a lost
 * torque-on costs ~2 periods (read back, re-sent), not a whole verify cycle (8); a
 * read-back that got no answer (a lost status packet) is asked again the next period. */
static void torque_is_read_back_after_arming_and_again_after_no_answer(void) {
  boot();
  fake.torque_lost = 1; /* the arming torque-on never arrives */
  CHECK(balbot_set_mode(BALBOT_MODE_BALANCE), "arming refused (faults 0x%x)",
        (unsigned)st->faults);
  /* the arming step comes within one period, the read-back one period on, the re-send the
   * period after */
  run_for(3 * PERIOD + 1000u);
  CHECK(fake.wheels_on && fake.knees_on, "a lost torque-on not re-sent 3 periods after arming");
  run_for(8 * PERIOD);
  fake.torque_read_fails = 1;
  const uint32_t r0 = fake.torque_reads;
  while (fake.torque_reads == r0) run_for(1000u); /* the read-back without an answer */
  const uint64_t t_fail = fake.now_us;
  while (fake.torque_reads == r0 + 1u) run_for(1000u);
  CHECK(fake.now_us - t_fail <= PERIOD, "asked again %u us after no answer",
        (unsigned)(fake.now_us - t_fail));
}

/* Issue 22: a knee that sagged while limp is not snapped back on arming: the period that
 * switches the knees' torque on sends their present position as the goal (the Profile
 * Velocity set at set-up then limits the way to the law's goal). */
static void arming_starts_the_knee_goal_from_the_present_position(void) {
  boot();
  fake.motors.present_position[HAL_KNEE_L] = 1700; /* sagged, both inside knee_min..max */
  fake.motors.present_position[HAL_KNEE_R] = 2600;
  run_for(2 * PERIOD);
  CHECK(balbot_set_mode(BALBOT_MODE_BALANCE), "arming refused (faults 0x%x)",
        (unsigned)st->faults);
  while (!fake.knees_on) run_for(1000u);
  CHECK(fake.knee_goal[0] == 1700 && fake.knee_goal[1] == 2600, "first knee goals %d %d",
        (int)fake.knee_goal[0], (int)fake.knee_goal[1]);
}

/* Issue 22: a servo that rebooted (its set-up RAM items read back as the defaults) stops
 * the robot with servo_setup and is set up again in idle before arming is allowed. */
static void a_rebooted_servo_stops_the_robot_until_idle_sets_it_up_again(void) {
  boot();
  CHECK(fake.setup_calls == 1u, "%u set-ups at boot", (unsigned)fake.setup_calls);
  arm(BALBOT_MODE_BALANCE);
  fake.setup_lost = 0x01u; /* the left wheel rebooted: torque off, factory gains */
  fake.wheels_on = false;
  run_for(10 * PERIOD);
  CHECK(st->faults & BALBOT_FAULT_SERVO_SETUP, "no servo_setup fault");
  CHECK(!fake.wheels_on && fake.torque_calls > 0u, "wheels on after a reboot");
  CHECK(balbot_servo_setup()->state == BALBOT_PROTO_SERVO_SETUP_REBOOTED &&
            balbot_servo_setup()->id == BALBOT_DXL_ID_WHEEL_L,
        "state %u id %u", (unsigned)balbot_servo_setup()->state,
        (unsigned)balbot_servo_setup()->id);
  CHECK(!balbot_set_mode(BALBOT_MODE_BALANCE), "re-armed on factory gains");
  CHECK(balbot_set_mode(BALBOT_MODE_IDLE), "idle refused");
  run_for(600000);
  CHECK(fake.setup_calls >= 2u && balbot_servo_setup()->state == BALBOT_PROTO_SERVO_SETUP_OK &&
            balbot_servo_setup()->reboots == 1u,
        "%u set-ups, state %u", (unsigned)fake.setup_calls, (unsigned)balbot_servo_setup()->state);
  CHECK(!(st->faults & BALBOT_FAULT_SERVO_SETUP), "servo_setup still set");
  CHECK(balbot_set_mode(BALBOT_MODE_BALANCE), "arming refused after the new set-up");
  /* a set-up that fails (another model on a knee's ID) refuses arming */
  fake_reset();
  fake.setup_result = BALBOT_PROTO_SERVO_SETUP_WRONG_MODEL;
  fake.setup_motor = HAL_KNEE_L;
  balbot_init();
  run_for(300000);
  CHECK(!balbot_set_mode(BALBOT_MODE_BALANCE), "armed with a wrong servo");
  CHECK(balbot_servo_setup()->id == BALBOT_DXL_ID_KNEE_L, "id %u",
        (unsigned)balbot_servo_setup()->id);
}

/* Issue 22: a latched hardware error (overload shutdown) is cleared in idle by a Reboot
 * of that servo, which is then set up again; never while a mode is active. */
static void idle_reboots_a_servo_in_hardware_error_and_sets_it_up_again(void) {
  boot();
  arm(BALBOT_MODE_BALANCE);
  fake.motors.hw_error[HAL_WHEEL_R] = 0x20u; /* Hardware Error Status: overload */
  run_for(1200000);
  CHECK(fake.reboots == 0u, "rebooted while in mode balance");
  CHECK(st->faults & BALBOT_FAULT_MOTOR_ERROR, "no motor_error");
  CHECK(balbot_set_mode(BALBOT_MODE_IDLE), "idle refused");
  run_for(1200000);
  CHECK(fake.reboots == 1u, "%u reboots in idle", (unsigned)fake.reboots);
  CHECK(balbot_servo_setup()->state == BALBOT_PROTO_SERVO_SETUP_OK &&
            balbot_servo_setup()->reboots == 1u && fake.setup_calls == 2u,
        "state %u, %u set-ups", (unsigned)balbot_servo_setup()->state,
        (unsigned)fake.setup_calls);
  CHECK(!(st->faults & (BALBOT_FAULT_MOTOR_ERROR | BALBOT_FAULT_SERVO_SETUP)), "faults 0x%x",
        (unsigned)st->faults);
  CHECK(balbot_set_mode(BALBOT_MODE_BALANCE), "re-arm refused after the reboot");
}

static void idle_keeps_every_servo_limp(void) {
  boot();
  run_for(100000);
  CHECK(!fake.wheels_on && !fake.knees_on, "torque on in idle");
  arm(BALBOT_MODE_BALANCE);
  CHECK(fake.wheels_on && fake.knees_on, "torque not on when balancing");
  CHECK(balbot_set_mode(BALBOT_MODE_IDLE), "idle refused");
  run_for(2 * PERIOD);
  CHECK(!fake.wheels_on && !fake.knees_on, "torque on after idle");
}

static void params_outside_their_bounds_are_refused_unchanged(void) {
  boot();
  float v0 = 0.0f, v = 0.0f;
  CHECK(balbot_param_get(BALBOT_P_K_S1, &v0), "get refused");
  CHECK(!balbot_param_set(BALBOT_P_K_S1, 1e6f), "out of range accepted");
  CHECK(!balbot_param_set(BALBOT_P_K_S1, NAN), "NaN accepted");
  CHECK(!balbot_param_set((uint16_t)BALBOT_PARAM_COUNT, 1.0f), "unknown id accepted");
  balbot_param_get(BALBOT_P_K_S1, &v);
  CHECK(v == v0, "value changed by a refused set");
  CHECK(balbot_param_set(BALBOT_P_K_S1, 0.75f), "in-range set refused");
  balbot_param_get(BALBOT_P_K_S1, &v);
  CHECK(v == 0.75f, "value not set");
  CHECK(balbot_param_set(BALBOT_P_CONTROLLER, 1.0f) && st->controller == BALBOT_CTRL_LQR,
        "controller param does not select the LQR");
}

static void low_battery_is_flagged_with_hysteresis(void) {
  boot();
  fake.battery_v = 10.0f; /* below low_battery_v = 10.5 */
  run_for(5000000);
  CHECK(st->faults & BALBOT_FAULT_LOW_BATTERY, "no low_battery fault");
  fake.battery_v = 10.6f; /* above the limit, inside the hysteresis */
  run_for(5000000);
  CHECK(st->faults & BALBOT_FAULT_LOW_BATTERY, "flag cleared inside the hysteresis");
  fake.battery_v = 11.5f;
  run_for(5000000);
  CHECK(!(st->faults & BALBOT_FAULT_LOW_BATTERY), "flag not cleared");
}

static void teleop_knee_height_moves_both_knees(void) {
  boot();
  arm(BALBOT_MODE_TELEOP);
  run_for(100000);
  const int32_t k0 = fake.knee_goal[0], k1 = fake.knee_goal[1];
  balbot_set_setpoint(0.0f, 0.0f, -0.02f); /* 2 cm lower */
  run_for(100000);
  CHECK(fake.knee_goal[0] != k0 && fake.knee_goal[1] != k1, "knee goals %d %d unchanged",
        (int)fake.knee_goal[0], (int)fake.knee_goal[1]);
  CHECK(fake.knee_goal[0] >= BALBOT_KNEE_GOAL_MIN && fake.knee_goal[0] <= BALBOT_KNEE_GOAL_MAX,
        "knee goal %d outside the knee range", (int)fake.knee_goal[0]);
}

static void a_non_finite_setpoint_is_refused(void) {
  boot();
  arm(BALBOT_MODE_TELEOP);
  CHECK(!balbot_set_setpoint(NAN, 0.0f, 0.0f), "NaN setpoint accepted");
  CHECK(!balbot_set_setpoint(0.0f, INFINITY, 0.0f), "inf setpoint accepted");
}

static void wheel_position_wrap_is_a_small_step(void) {
  fake_reset();
  fake.motors.present_position[HAL_WHEEL_L] = 2147483600; /* multi-turn count near its end */
  fake.motors.present_position[HAL_WHEEL_R] = -2147483600;
  balbot_init();
  st = balbot_status();
  run_for(4 * PERIOD);
  const float x0 = st->x;
  fake.motors.present_position[HAL_WHEEL_L] = -2147483596; /* +100 ticks across the wrap */
  fake.motors.present_position[HAL_WHEEL_R] = 2147483596;  /* -100: mirrored servo */
  run_for(2 * PERIOD);
  CHECK(fabsf(st->x - x0) < 0.05f, "odometry jumped %f m", (double)(st->x - x0));
  CHECK(fabsf(st->x - x0) > 0.005f, "the 100 ticks were lost");
}

/* ---- tracking --------------------------------------------------------------------- */

static void track_propagates_the_latest_due_point(void) {
  boot();
  arm(BALBOT_MODE_TRACK);
  const float q[3] = {0.0f, 0.0f, 0.0f}, mu[2] = {0.2f, 0.0f};
  const uint64_t t1 = fake.now_us + 100000u;
  CHECK(balbot_push_reference(t1, q, mu), "point refused");
  const float q2[3] = {0.04f, 0.0f, 0.0f};
  CHECK(balbot_push_reference(t1 + 200000u, q2, mu), "point refused");
  run_for(50000);
  CHECK(fabsf(st->x_ref) < 1e-6f, "reference moved before its time");
  run_for(150000); /* 100 ms past the first point */
  balbot_heartbeat();
  CHECK(fabsf(st->x_ref - 0.02f) < 2e-3f, "x_ref %f, expected ~0.02", (double)st->x_ref);
  CHECK(!(st->faults & BALBOT_FAULT_TRACK_STARVED), "starved with a point queued");
  run_for(300000); /* past both: propagating the last one, nothing queued */
  balbot_heartbeat();
  run_for(300000); /* x_ref ~0.04 + 0.2 * 0.4 */
  CHECK(st->faults & BALBOT_FAULT_TRACK_STARVED, "not flagged as starved");
  CHECK(st->x_ref > 0.1f, "x_ref %f: last point not propagated", (double)st->x_ref);
}

static void onboard_from_a_stale_point_starts_where_the_robot_is(void) {
  boot();
  arm(BALBOT_MODE_BALANCE);
  const float q[3] = {0.0f, 0.0f, 0.0f}, mu[2] = {0.2f, 0.0f};
  balbot_push_reference(fake.now_us, q, mu);
  for (int i = 0; i < 20; ++i) { /* 2 s later (> host_timeout_ms) */
    run_for(100000);
    balbot_heartbeat();
  }
  CHECK(balbot_set_mode(BALBOT_MODE_ONBOARD), "onboard refused");
  run_for(100000);
  CHECK(fabsf(st->x_ref - st->x - 0.02f) < 0.005f,
        "x_ref %f vs x %f: not started from here", (double)st->x_ref, (double)st->x);
}

static void a_restarted_point_stream_replaces_the_queue(void) {
  boot();
  arm(BALBOT_MODE_TRACK);
  const float mu[2] = {0.0f, 0.0f};
  const uint64_t t = fake.now_us;
  for (int i = 1; i <= 20; ++i) { /* more than the ring holds: the oldest go */
    const float q[3] = {(float)i, 0.0f, 0.0f};
    balbot_push_reference(t + (uint64_t)i * 1000000u, q, mu);
  }
  const float q0[3] = {-5.0f, 0.0f, 0.0f}; /* older than the newest: a new stream */
  balbot_push_reference(t + 10000u, q0, mu);
  run_for(50000);
  CHECK(fabsf(st->x_ref + 5.0f) < 1e-6f, "x_ref %f, expected the new stream's -5",
        (double)st->x_ref);
  CHECK(st->faults & BALBOT_FAULT_TRACK_STARVED, "old points still queued");
}

static void onboard_starts_from_the_last_point_and_keeps_going(void) {
  boot();
  arm(BALBOT_MODE_BALANCE);
  const float q[3] = {1.0f, 2.0f, 0.5f}, mu[2] = {0.1f, 0.2f};
  balbot_push_reference(fake.now_us, q, mu);
  CHECK(balbot_set_mode(BALBOT_MODE_ONBOARD), "onboard refused");
  for (int i = 0; i < 30; ++i) { /* 3 s, the host keeping the link alive */
    run_for(100000);
    balbot_heartbeat();
  }
  CHECK(fabsf(st->theta_ref - (0.5f + 0.2f * 3.0f)) < 0.02f, "theta_ref %f", (double)st->theta_ref);
  const float d = hypotf(st->x_ref - 1.0f, st->y_ref - 2.0f);
  /* chord of the arc: 2 (v/w) sin(w t / 2) = 0.2955 m */
  CHECK(fabsf(d - 0.2955f) < 0.01f, "travelled %f m, expected 0.2955", (double)d);
}

/* ---- the link ---------------------------------------------------------------------- */

static size_t count_frames(uint8_t id, const uint8_t **last) {
  static balbot_parser_t p;
  balbot_parser_init(&p);
  size_t n = 0;
  for (size_t i = 0; i < fake.tx_len; ++i) {
    const balbot_frame_t *f = balbot_parser_feed(&p, fake.tx[i]);
    if (f && f->msg_id == id) { /* the payload lives in the parser: copy it */
      static uint8_t copy[BALBOT_PROTO_MAX_PAYLOAD];
      memcpy(copy, f->payload, f->len);
      n++;
      if (last) *last = copy;
    }
  }
  return n;
}

static void telemetry_goes_out_at_its_rate(void) {
  boot();
  fake.tx_len = 0;
  run_for(1000000);
  const size_t n = count_frames(BALBOT_MSG_TELEMETRY_ID, NULL);
  CHECK(n == 50u, "%zu telemetry frames in 1 s, expected telemetry_rate_hz = 50", n);
}

static void a_full_usb_buffer_never_gets_a_partial_frame(void) {
  boot();
  fake.tx_len = 0;
  fake.tx_free = 40; /* less than one telemetry frame */
  run_for(500000);
  CHECK(fake.tx_len == 0, "wrote %zu bytes into a full buffer", fake.tx_len);
  CHECK(fake.refused_writes >= 20u, "the link did not try (%zu refused writes)",
        fake.refused_writes);
  CHECK(balbot_link_stats()->tx_skipped >= 20u, "skips not counted (%u)",
        (unsigned)balbot_link_stats()->tx_skipped);
  fake.tx_free = 2048;
  run_for(100000);
  CHECK(count_frames(BALBOT_MSG_TELEMETRY_ID, NULL) >= 4u, "telemetry did not resume");
}

static void host_frames_are_dispatched_and_answered(void) {
  boot();
  fake.tx_len = 0;
  uint8_t buf[128];
  const balbot_msg_mode_t mode = {BALBOT_PROTO_MODE_BALANCE, BALBOT_PROTO_CONTROLLER_SMC};
  fake_rx_push(buf, balbot_msg_mode_encode(buf, sizeof buf, 7, &mode));
  const balbot_msg_param_set_t bad = {BALBOT_P_K_S1, 1e6f};
  fake_rx_push(buf, balbot_msg_param_set_encode(buf, sizeof buf, 8, &bad));
  const balbot_msg_hello_t hello = {BALBOT_PROTO_VERSION, BALBOT_PROTO_SPEC_HASH};
  fake_rx_push(buf, balbot_msg_hello_encode(buf, sizeof buf, 9, &hello));
  run_for(3 * PERIOD);
  CHECK(st->mode == BALBOT_MODE_BALANCE, "mode frame not applied");
  const uint8_t *p = NULL;
  CHECK(count_frames(BALBOT_MSG_ACK_ID, &p) == 1u && p && p[0] == BALBOT_MSG_MODE_ID && p[1] == 7,
        "mode not acked");
  CHECK(count_frames(BALBOT_MSG_NACK_ID, &p) == 1u && p &&
            p[2] == BALBOT_PROTO_NACK_CODE_OUT_OF_RANGE,
        "out-of-range param_set not nacked");
  CHECK(count_frames(BALBOT_MSG_HELLO_REPLY_ID, &p) == 1u && p &&
            memcmp(p + 6, BALBOT_ROBOT_DIGEST, 16) == 0,
        "no hello_reply with the robot digest");
}


/* ---- persistent parameters --------------------------------------------------------- */

static float param(uint16_t id) {
  float v = NAN;
  (void)balbot_param_get(id, &v);
  return v;
}

static void a_committed_table_is_loaded_at_the_next_boot(void) {
  fake_nv_erase();
  boot();
  CHECK(balbot_param_store()->state == BALBOT_PROTO_PARAM_STORE_STATE_EMPTY &&
            balbot_param_store()->source == BALBOT_PROTO_PARAM_SOURCE_DEFAULTS,
        "an erased EEPROM: state %d source %d", balbot_param_store()->state,
        balbot_param_store()->source);
  CHECK(balbot_param_set(BALBOT_P_K_ALPHA, 4.0f), "k_alpha 4 refused");
  CHECK(balbot_param_store()->modified, "a set is not marked modified");
  CHECK(balbot_param_store_commit(), "commit failed");
  /* 28 B header + 4 B per parameter + 2 B CRC (param_store.h) */
  CHECK(balbot_param_store()->bytes == 28u + 4u * BALBOT_PARAM_COUNT + 2u, "table %u B",
        (unsigned)balbot_param_store()->bytes);
  boot(); /* reboot: RAM gone, EEPROM kept */
  CHECK(param(BALBOT_P_K_ALPHA) == 4.0f, "k_alpha %g after reboot, committed 4",
        (double)param(BALBOT_P_K_ALPHA));
  CHECK(balbot_param_store()->source == BALBOT_PROTO_PARAM_SOURCE_STORED &&
            balbot_param_store()->state == BALBOT_PROTO_PARAM_STORE_STATE_OK &&
            !balbot_param_store()->modified,
        "source %d state %d", balbot_param_store()->source, balbot_param_store()->state);
}

static void a_corrupted_or_foreign_table_boots_on_the_defaults(void) {
  const float dflt = balbot_param_defs[BALBOT_P_K_ALPHA].value;
  static const struct {
    size_t offset;
    uint8_t state;
    const char *what;
  } cases[] = {
      {28u + 4u * BALBOT_P_K_ALPHA + 1u, BALBOT_PROTO_PARAM_STORE_STATE_BAD_CRC, "a value bit"},
      {28u + 4u * BALBOT_PARAM_COUNT, BALBOT_PROTO_PARAM_STORE_STATE_BAD_CRC, "the CRC"},
      {4u, BALBOT_PROTO_PARAM_STORE_STATE_BAD_LAYOUT, "the layout version"},
      {12u, BALBOT_PROTO_PARAM_STORE_STATE_BAD_LAYOUT, "the robot digest"},
      {1u, BALBOT_PROTO_PARAM_STORE_STATE_BAD_CRC, "the magic"},
  };
  for (size_t c = 0; c < sizeof cases / sizeof cases[0]; ++c) {
    fake_nv_erase();
    boot();
    CHECK(balbot_param_set(BALBOT_P_K_ALPHA, 4.0f) && balbot_param_store_commit(), "commit");
    fake_nv.mem[cases[c].offset] ^= 0x10u;
    boot();
    CHECK(param(BALBOT_P_K_ALPHA) == dflt, "%s flipped: k_alpha %g, default %g", cases[c].what,
          (double)param(BALBOT_P_K_ALPHA), (double)dflt);
    CHECK(balbot_param_store()->source == BALBOT_PROTO_PARAM_SOURCE_DEFAULTS &&
              balbot_param_store()->state == cases[c].state,
          "%s flipped: source %d state %d, want state %d", cases[c].what,
          balbot_param_store()->source, balbot_param_store()->state, cases[c].state);
  }
}

static void a_stored_value_out_of_bounds_is_not_applied(void) {
  fake_nv_erase();
  boot();
  CHECK(balbot_param_set(BALBOT_P_K_ALPHA, 4.0f) && balbot_param_store_commit(), "commit");
  /* a table with a valid CRC holding k_alpha = 1e9 (max 50): rewrite value and CRC */
  const float big = 1e9f;
  memcpy(fake_nv.mem + 28u + 4u * BALBOT_P_K_ALPHA, &big, 4); /* little-endian host */
  const size_t body = 28u + 4u * BALBOT_PARAM_COUNT;
  uint16_t c = 0xFFFFu;
  for (size_t i = 0; i < body; ++i) c = balbot_crc16_update(c, fake_nv.mem[i]);
  fake_nv.mem[body] = (uint8_t)c;
  fake_nv.mem[body + 1] = (uint8_t)(c >> 8);
  boot();
  CHECK(balbot_param_store()->state == BALBOT_PROTO_PARAM_STORE_STATE_BAD_VALUE &&
            param(BALBOT_P_K_ALPHA) == balbot_param_defs[BALBOT_P_K_ALPHA].value,
        "state %d k_alpha %g", balbot_param_store()->state, (double)param(BALBOT_P_K_ALPHA));
}

static void commit_is_refused_while_driving_and_reset_restores_the_defaults(void) {
  fake_nv_erase();
  boot();
  CHECK(balbot_param_set(BALBOT_P_K_ALPHA, 4.0f), "set");
  arm(BALBOT_MODE_BALANCE);
  fake.tx_len = 0;
  uint8_t buf[64];
  const balbot_msg_param_commit_t commit = {0x54494D43u};
  fake_rx_push(buf, balbot_msg_param_commit_encode(buf, sizeof buf, 3, &commit));
  run_for(2 * PERIOD);
  const uint8_t *p = NULL;
  CHECK(count_frames(BALBOT_MSG_NACK_ID, &p) == 1u && p &&
            p[2] == BALBOT_PROTO_NACK_CODE_REFUSED,
        "commit while balancing not refused");
  CHECK(fake_nv.writes == 0, "EEPROM written while driving");
  CHECK(count_frames(BALBOT_MSG_PARAM_STORE_ID, NULL) == 1u, "no param_store after commit");
  CHECK(balbot_set_mode(BALBOT_MODE_IDLE), "idle");
  run_for(2 * PERIOD);
  const balbot_msg_param_commit_t wrong = {0x12345678u};
  fake_rx_push(buf, balbot_msg_param_commit_encode(buf, sizeof buf, 4, &wrong));
  run_for(2 * PERIOD);
  CHECK(fake_nv.writes == 0, "a commit without the confirm word wrote");
  fake.tx_len = 0;
  fake_rx_push(buf, balbot_msg_param_commit_encode(buf, sizeof buf, 5, &commit));
  run_for(2 * PERIOD);
  CHECK(count_frames(BALBOT_MSG_ACK_ID, &p) == 1u && p && p[0] == BALBOT_MSG_PARAM_COMMIT_ID,
        "commit in idle not acked");
  CHECK(fake_nv.writes >= 1u, "nothing written");
  /* reset without commit: live defaults, EEPROM keeps 4 */
  const balbot_msg_param_reset_t reset = {0};
  fake_rx_push(buf, balbot_msg_param_reset_encode(buf, sizeof buf, 6, &reset));
  run_for(2 * PERIOD);
  CHECK(param(BALBOT_P_K_ALPHA) == balbot_param_defs[BALBOT_P_K_ALPHA].value, "reset: %g",
        (double)param(BALBOT_P_K_ALPHA));
  boot();
  CHECK(param(BALBOT_P_K_ALPHA) == 4.0f, "reset without commit changed the EEPROM");
  CHECK(balbot_param_store_reset(true), "reset --commit");
  boot();
  CHECK(param(BALBOT_P_K_ALPHA) == balbot_param_defs[BALBOT_P_K_ALPHA].value,
        "reset --commit: %g after reboot", (double)param(BALBOT_P_K_ALPHA));
  /* a failing EEPROM: commit reports it, nothing claims to be stored */
  fake_nv.fail_writes = true;
  CHECK(!balbot_param_store_commit() &&
            balbot_param_store()->state == BALBOT_PROTO_PARAM_STORE_STATE_WRITE_FAILED,
        "a failed write not reported");
  fake_nv.size = 0; /* and the flags go back for the other tests */
}

/* ---- reviewer's safety findings ---------------------------------------------------- */

static void heartbeat_for(uint64_t us) { /* the host stays alive, nothing else */
  for (uint64_t t = 0; t < us; t += 100000u) {
    run_for(100000u);
    balbot_heartbeat();
  }
}

static void reentering_track_never_chases_an_overdue_point(void) {
  boot();
  arm(BALBOT_MODE_TRACK);
  const float mu[2] = {0.2f, 0.0f};
  for (int i = 1; i <= 10; ++i) { /* streamed ahead, then the host leaves track mode */
    const float q[3] = {0.02f * (float)i, 0.0f, 0.0f};
    balbot_push_reference(fake.now_us + (uint64_t)i * 100000u, q, mu);
  }
  CHECK(balbot_set_mode(BALBOT_MODE_BALANCE), "balance refused");
  heartbeat_for(60000000u); /* a minute balancing: every queued point is long overdue */
  CHECK(balbot_set_mode(BALBOT_MODE_TRACK), "track refused");
  run_for(200000);
  CHECK(fabsf(st->v_ref) < 1e-6f, "v_ref %f: chasing a stale point", (double)st->v_ref);
  CHECK(fabsf(st->x_ref) < 1.0f, "x_ref %f m away", (double)st->x_ref);
  CHECK(abs(fake.wheel_goal[0]) < 50 && abs(fake.wheel_goal[1]) < 50, "wheel goals %d %d",
        (int)fake.wheel_goal[0], (int)fake.wheel_goal[1]);
  CHECK(st->faults & BALBOT_FAULT_TRACK_STARVED, "not flagged as starved");
}

static void a_stale_track_point_is_not_propagated(void) {
  boot();
  arm(BALBOT_MODE_TRACK);
  const float q[3] = {0.0f, 0.0f, 0.0f}, mu[2] = {0.3f, 0.0f};
  balbot_push_reference(fake.now_us + 10000u, q, mu);
  run_for(300000);
  balbot_heartbeat();
  CHECK(st->v_ref > 0.1f,
        "v_ref %f: fresh point not tracked", (double)st->v_ref);
  heartbeat_for(1000000u); /* the host alive, but no new point: the last one goes stale */
  CHECK(fabsf(st->v_ref) < 1e-6f, "v_ref %f: stale point still tracked", (double)st->v_ref);
  CHECK(st->faults & BALBOT_FAULT_TRACK_STARVED, "stale point not flagged as starved");
  CHECK(st->mode == BALBOT_MODE_TRACK && fake.wheels_on, "should balance in place in track");
  balbot_push_reference(fake.now_us + 10000u, q, mu); /* a fresh point: tracking again */
  run_for(300000);
  CHECK(st->v_ref > 0.1f, "v_ref %f: fresh point after a stale one not tracked",
        (double)st->v_ref);
}

static void a_resent_point_does_not_wipe_the_queue(void) {
  boot();
  arm(BALBOT_MODE_TRACK);
  const float mu[2] = {0.0f, 0.0f};
  const uint64_t t = fake.now_us;
  for (int i = 1; i <= 3; ++i) {
    const float q[3] = {0.01f * (float)i, 0.0f, 0.0f};
    balbot_push_reference(t + (uint64_t)i * 20000u, q, mu);
  }
  const float q3[3] = {0.03f, 0.0f, 0.0f}; /* the newest again (a re-send) */
  CHECK(balbot_push_reference(t + 60000u, q3, mu), "re-sent point refused");
  run_for(30000); /* the first point is due */
  CHECK(fabsf(st->x_ref - 0.01f) < 1e-6f, "x_ref %f: queue wiped by a re-send",
        (double)st->x_ref);
  CHECK(!(st->faults & BALBOT_FAULT_TRACK_STARVED), "starved: queue wiped by a re-send");
}

static void track_to_onboard_starts_from_the_due_point_not_the_furthest(void) {
  boot();
  arm(BALBOT_MODE_TRACK);
  const float q0[3] = {0.0f, 0.0f, 0.0f}, mu[2] = {0.2f, 0.0f};
  balbot_push_reference(fake.now_us + 10000u, q0, mu);
  const float qf[3] = {5.0f, 0.0f, 0.0f}; /* streamed far ahead */
  balbot_push_reference(fake.now_us + 25000000u, qf, mu);
  run_for(110000); /* 100 ms past the due point */
  CHECK(balbot_set_mode(BALBOT_MODE_ONBOARD), "onboard refused");
  run_for(100000);
  CHECK(fabsf(st->x_ref - 0.04f) < 0.01f, "x_ref %f, expected ~0.04 (not 5)", (double)st->x_ref);
  heartbeat_for(2000000u); /* across the 1 s re-base */
  CHECK(fabsf(st->x_ref - 0.44f) < 0.03f, "x_ref %f, expected ~0.44", (double)st->x_ref);
}

static void onboard_with_only_a_future_point_starts_from_here(void) {
  boot();
  arm(BALBOT_MODE_BALANCE);
  const float q[3] = {3.0f, 0.0f, 0.0f}, mu[2] = {0.2f, 0.0f};
  balbot_push_reference(fake.now_us + 5000000u, q, mu);
  CHECK(balbot_set_mode(BALBOT_MODE_ONBOARD), "onboard refused");
  heartbeat_for(1500000u); /* across the re-base: now - t_us must not wrap */
  CHECK(fabsf(st->x_ref - st->x - 0.3f) < 0.03f, "x_ref %f vs x %f: jumped ahead",
        (double)st->x_ref, (double)st->x);
}

static void r2_over_r1_beyond_the_stability_limit_is_refused(void) {
  boot();
  float r1 = 0.0f, r2 = 0.0f;
  balbot_param_get(BALBOT_P_R1, &r1);
  balbot_param_get(BALBOT_P_R2, &r2);
  CHECK(r2 < BALBOT_R2_OVER_R1_MAX * r1, "defaults violate the limit");
  CHECK(BALBOT_R2_OVER_R1_MAX > 2.0f && BALBOT_R2_OVER_R1_MAX < 2.55f, "limit %f",
        (double)BALBOT_R2_OVER_R1_MAX);
  const float bad_r2 = 1.01f * BALBOT_R2_OVER_R1_MAX * r1; /* inside [min, max] */
  CHECK(!balbot_param_set(BALBOT_P_R2, bad_r2), "r2 = %f accepted", (double)bad_r2);
  CHECK(balbot_param_refusal(BALBOT_P_R2, bad_r2) != NULL, "no reason");
  const float bad_r1 = 0.99f * r2 / BALBOT_R2_OVER_R1_MAX;
  CHECK(!balbot_param_set(BALBOT_P_R1, bad_r1), "r1 = %f accepted", (double)bad_r1);
  float v1 = 0.0f, v2 = 0.0f;
  balbot_param_get(BALBOT_P_R1, &v1);
  balbot_param_get(BALBOT_P_R2, &v2);
  CHECK(v1 == r1 && v2 == r2, "refused set changed r1/r2: %f %f", (double)v1, (double)v2);
  CHECK(balbot_param_set(BALBOT_P_R2, 0.99f * BALBOT_R2_OVER_R1_MAX * r1), "r2 below refused");
  CHECK(balbot_param_set(BALBOT_P_R1, 2.0f * r1), "raising r1 refused");
  CHECK(balbot_param_set(BALBOT_P_R2, 1.5f * BALBOT_R2_OVER_R1_MAX * r1),
        "r2 within the limit of the new r1 refused");
}

static void the_r2_over_r1_nack_tells_the_host_why(void) {
  boot();
  fake.tx_len = 0;
  uint8_t buf[128];
  const balbot_msg_param_set_t bad = {BALBOT_P_R2, 9.0f}; /* in [0, 10], r2/r1 = 9 */
  fake_rx_push(buf, balbot_msg_param_set_encode(buf, sizeof buf, 5, &bad));
  run_for(2 * PERIOD);
  const uint8_t *p = NULL;
  CHECK(count_frames(BALBOT_MSG_NACK_ID, &p) == 1u && p, "no nack");
  if (p) {
    char reason[33] = {0};
    memcpy(reason, p + 3, 32);
    CHECK(p[2] == BALBOT_PROTO_NACK_CODE_OUT_OF_RANGE, "code %u", p[2]);
    CHECK(strstr(reason, "r2<" BALBOT_R2_OVER_R1_MAX_TEXT "*r1") != NULL, "reason '%s'", reason);
  }
  float v = 0.0f;
  balbot_param_get(BALBOT_P_R2, &v);
  CHECK(v != 9.0f, "r2 changed");
}

static void a_nan_imu_reading_stops_the_wheels(void) {
  boot();
  arm(BALBOT_MODE_BALANCE);
  run_for(100000);
  const float x0 = st->x, y0 = st->y;
  fake.imu.rpy_deg[1] = NAN;
  run_for(2 * PERIOD);
  CHECK(st->faults & BALBOT_FAULT_IMU, "no imu fault for a NaN pitch");
  CHECK(!fake.wheels_on && fake.wheel_goal[0] == 0 && fake.wheel_goal[1] == 0,
        "wheels on / goals %d %d with a NaN pitch", (int)fake.wheel_goal[0],
        (int)fake.wheel_goal[1]);
  fake.imu.rpy_deg[1] = 0.0f;
  fake.imu.rpy_deg[0] = INFINITY;
  run_for(2 * PERIOD);
  CHECK(!fake.wheels_on && (st->faults & BALBOT_FAULT_IMU), "driving with an infinite roll");
  CHECK(isfinite(st->x) && st->x == x0 && st->y == y0, "pose lost");
  fake.imu.rpy_deg[0] = 0.0f;
  run_for(100000);
  CHECK(!fake.wheels_on, "re-armed by itself after the NaN");
}

static void an_imu_dropout_is_latched_until_a_mode_command(void) {
  boot();
  arm(BALBOT_MODE_BALANCE);
  fake.imu_ok = false;
  run_for(100000);
  fake.imu_ok = true;
  fake_set_pitch_deg(10.0f); /* below the cutoff, above rearm_tilt_deg */
  run_for(200000);
  CHECK(!fake.wheels_on, "driving resumed by itself after an IMU dropout");
  CHECK(st->faults & BALBOT_FAULT_IMU, "imu fault not latched");
  CHECK(!balbot_set_mode(BALBOT_MODE_BALANCE), "re-armed at 10 deg");
  fake_set_pitch_deg(1.0f);
  run_for(100000);
  CHECK(!fake.wheels_on, "re-armed without a mode command");
  CHECK(balbot_set_mode(BALBOT_MODE_BALANCE), "re-arm refused upright with the IMU back");
  run_for(2 * PERIOD);
  CHECK(fake.wheels_on && !(st->faults & BALBOT_FAULT_IMU), "not re-armed");
}

static void a_lost_torque_off_is_resent_and_goals_are_zeroed(void) {
  boot();
  arm(BALBOT_MODE_BALANCE);
  CHECK(fake.wheels_on, "wheels not on");
  fake.torque_lost = 1; /* the torque-off packet is lost on the bus */
  CHECK(balbot_set_mode(BALBOT_MODE_IDLE), "idle refused");
  run_for(2 * PERIOD);
  CHECK(fake.wheels_on, "test premise: the lost packet did not arrive");
  CHECK(fake.wheel_goal[0] == 0 && fake.wheel_goal[1] == 0, "wheel goals %d %d not zeroed",
        (int)fake.wheel_goal[0], (int)fake.wheel_goal[1]);
  const uint32_t w0 = fake.motor_writes;
  run_for(150000);
  CHECK(!fake.wheels_on, "torque-off never re-sent");
  CHECK(fake.motor_writes - w0 >= 29u, "%u zero-goal writes in 150 ms",
        fake.motor_writes - w0);
  /* a tilt cutoff and an IMU fault re-send it too */
  const unsigned modes[2] = {0u, 1u};
  for (int k = 0; k < 2; ++k) {
    boot();
    arm(BALBOT_MODE_BALANCE);
    fake.torque_lost = 1;
    if (modes[k] == 0u) fake_set_pitch_deg(50.0f);
    else fake.imu_ok = false;
    run_for(150000);
    CHECK(!fake.wheels_on, "case %d: torque-off not re-sent", k);
    CHECK(fake.wheel_goal[0] == 0 && fake.wheel_goal[1] == 0, "case %d: goals not zero", k);
  }
}

static void a_refused_mode_command_does_not_feed_the_watchdog(void) {
  boot();
  arm(BALBOT_MODE_TELEOP);
  fake_set_pitch_deg(50.0f);
  run_for(3 * PERIOD);
  fake_set_pitch_deg(10.0f);
  for (int i = 0; i < 10; ++i) {
    CHECK(!balbot_set_mode(BALBOT_MODE_TELEOP), "accepted at 10 deg");
    run_for(100000);
  }
  CHECK(st->faults & BALBOT_FAULT_HOST_TIMEOUT, "refused commands fed the watchdog");
}

typedef struct {
  const char *name;
  void (*fn)(void);
} test_t;

#define T(f) {#f, f}
static const test_t TESTS[] = {
    T(tilt_cutoff_turns_wheel_torque_off_within_one_period),
    T(rearm_needs_upright_and_a_mode_command),
    T(a_robot_tilted_at_boot_cannot_be_armed_while_the_estimate_converges),
    T(the_accelerometer_refuses_a_robot_tilted_at_boot_whatever_the_settle_setting),
    T(a_level_robot_is_armable_once_the_estimate_has_been_steady),
    T(host_silence_stops_and_balances_in_place),
    T(heartbeats_keep_the_host_alive),
    T(a_silent_servo_stops_safely_without_stalling_the_loop),
    T(one_lost_status_packet_does_not_drop_the_robot),
    T(a_knees_lost_status_runs_the_step_on_its_last_position),
    T(a_servo_hardware_error_stops_safely),
    T(an_imu_failure_turns_the_wheels_off),
    T(overruns_are_counted_and_flagged),
    T(a_late_start_runs_one_step_not_a_burst),
    T(the_loop_runs_at_the_control_rate),
    T(the_watchdogs_are_started_refreshed_and_set_on_arming),
    T(torque_is_read_back_after_arming_and_again_after_no_answer),
    T(arming_starts_the_knee_goal_from_the_present_position),
    T(a_rebooted_servo_stops_the_robot_until_idle_sets_it_up_again),
    T(idle_reboots_a_servo_in_hardware_error_and_sets_it_up_again),
    T(idle_keeps_every_servo_limp),
    T(params_outside_their_bounds_are_refused_unchanged),
    T(low_battery_is_flagged_with_hysteresis),
    T(teleop_knee_height_moves_both_knees),
    T(a_non_finite_setpoint_is_refused),
    T(wheel_position_wrap_is_a_small_step),
    T(track_propagates_the_latest_due_point),
    T(a_restarted_point_stream_replaces_the_queue),
    T(onboard_from_a_stale_point_starts_where_the_robot_is),
    T(onboard_starts_from_the_last_point_and_keeps_going),
    T(telemetry_goes_out_at_its_rate),
    T(a_full_usb_buffer_never_gets_a_partial_frame),
    T(host_frames_are_dispatched_and_answered),
    T(reentering_track_never_chases_an_overdue_point),
    T(a_stale_track_point_is_not_propagated),
    T(a_resent_point_does_not_wipe_the_queue),
    T(track_to_onboard_starts_from_the_due_point_not_the_furthest),
    T(onboard_with_only_a_future_point_starts_from_here),
    T(r2_over_r1_beyond_the_stability_limit_is_refused),
    T(the_r2_over_r1_nack_tells_the_host_why),
    T(a_nan_imu_reading_stops_the_wheels),
    T(an_imu_dropout_is_latched_until_a_mode_command),
    T(a_lost_torque_off_is_resent_and_goals_are_zeroed),
    T(a_refused_mode_command_does_not_feed_the_watchdog),
    T(a_committed_table_is_loaded_at_the_next_boot),
    T(a_corrupted_or_foreign_table_boots_on_the_defaults),
    T(a_stored_value_out_of_bounds_is_not_applied),
    T(commit_is_refused_while_driving_and_reset_restores_the_defaults),
};

int main(int argc, char **argv) {
  const size_t n = sizeof TESTS / sizeof TESTS[0];
  if (argc == 2 && strcmp(argv[1], "--list") == 0) {
    for (size_t i = 0; i < n; ++i) printf("%s\n", TESTS[i].name);
    return 0;
  }
  for (size_t i = 0; i < n; ++i)
    if (argc == 2 && strcmp(argv[1], TESTS[i].name) == 0) {
      TESTS[i].fn();
      return failures ? 1 : 0;
    }
  fprintf(stderr, "usage: %s --list | TEST\n", argv[0]);
  return 2;
}
