/* balbot portable core: fixed-rate loop, modes and safety around the generated control step.
 *
 * balbot_control_step (generated from codegen/controllers.py, the same graph the offline
 * simulation runs) is the paper's Fig. 2 for one period T: measure -> odometry (eq. 16-22)
 * -> reference (eq. 36) + motion command (eq. 37-42) when tracking, else the setpoint ->
 * balance SMC (eq. 28-33) + yaw SMC (eq. 23-27), the LQR baseline or SMC + FBFN
 * (param `controller`)
 * -> torque-to-speed (eq. 10-15) -> knee levelling. This file only feeds it (sensors,
 * state, reference, command, live params), applies safety and writes the servos.
 * Single instance, no heap; the one clock is hal_time_us(). */
#include "balbot.h"

#include <math.h>
#include <string.h>

#include "balbot_blocks.h"
#include "balbot_config.h"
#include "balbot_proto.h"
#include "balbot_telemetry.h"
#include "hal.h"
#include "link.h"
#include "param_store.h"
#include "safety.h"

#define DEG2RAD 0.017453292519943295f
#define TRACK_RING ((unsigned)BALBOT_TRACK_QUEUE_POINTS) /* future points kept (host streams ahead) */
#define MOTOR_BACKOFF_MIN 8u     /* steps without a read after a failed group read... */
#define MOTOR_BACKOFF_MAX ((unsigned)BALBOT_CONTROL_RATE_HZ) /* ...doubling up to 1 s */
#define OVERRUN_FLAG_US 1000000u /* the overrun bit stays set 1 s after the last overrun */
#define REBASE_US 1000000u       /* onboard: restart propagation from q_r every second */
#define TORQUE_REFRESH_US 100000u /* torque-off re-sent this often while the wheels are off */
#define TORQUE_VERIFY_STEPS 4u   /* armed: one pair's Torque Enable read back every 4 periods:
                                  * each pair every 8 (40 ms at 200 Hz) */
#define BATTERY_TAU_S 1.0f       /* low-pass of the battery reading */
#define BATTERY_HYST_V 0.2f      /* the low-battery flag clears this much above the limit */
#define ALL_MOTORS ((uint8_t)((1u << HAL_NUM_MOTORS) - 1u))
/* A hung board must stop the wheels by itself: the wheels' Bus Watchdog (100 ms of bus
 * silence: the loop writes goals every period, so only a hang is that silent) and the
 * independent watchdog, refreshed after each control step. Its timeout must exceed the
 * longest healthy stall: an EEPROM page transfer + sector erase (~1 s, hal.h). */
#define BUS_WATCHDOG_UNITS 5u    /* x 20 ms */
#define BUS_QUIET_US 80000u      /* a bus this quiet may have tripped a wheel's watchdog */
#define IWDG_TIMEOUT_MS 2000u
#define SETUP_RETRY_US 500000u   /* idle with a servo not set up: set-up tried again this often */
#define SETUP_CHECK_STEPS 8u     /* idle: one pair's set-up RAM items read back this often */
#define REBOOT_RETRY_US 1000000u /* idle: a servo's latched hardware error, Reboot this often */

typedef struct {
  uint64_t t_us; /* robot time the point refers to */
  float q[5];    /* x_r, y_r, theta_r, v_r, w_r */
} ref_point_t;

static struct {
  balbot_status_t st;
  float param[BALBOT_PARAM_COUNT];
  float state[BALBOT_STATE_N]; /* control_step's state, zeros at boot */
  float telem[BALBOT_TELEMETRY_N];
  uint64_t next_us;            /* scheduled start of the next control step */
  bool started, was_driving, have_ticks;
  int32_t ticks_prev[2];
  /* host commands */
  float sp_v, sp_w, sp_height;
  ref_point_t ring[TRACK_RING];
  unsigned ring_head, ring_count;
  ref_point_t point;           /* reference being propagated (track: latest due one) */
  bool have_point;
  ref_point_t last_pushed;     /* the newest point received: onboard mode starts from it */
  bool have_pushed;
  /* safety: arming, latches, degraded modes (safety.c) */
  balbot_safety_t safe;
  float acc_tilt;              /* pitch the accelerometer alone reads (rad; 0 without one) */
  float lib_pitch;             /* pitch of the IMU library's own filter (cIMU rpy, rad) */
  balbot_refusal_t refusal;    /* why the last balbot_set_mode returned false */
  unsigned motor_skip, motor_backoff;
  hal_motors_t motors;         /* last good group read */
  uint64_t overrun_until_us;
  float battery_filt;
  bool torque_known, wheels_cmd_on, knees_cmd_on;
  unsigned torque_check;       /* armed steps since the last Torque Enable read-back */
  bool bus_dog_stale;          /* the wheels' Bus Watchdog may not hold BUS_WATCHDOG_UNITS */
  uint64_t goals_sent_us;      /* the last goal write (the bus's heartbeat) */
  bool torque_check_knees;     /* the pair the next read-back is of */
  uint64_t torque_sent_us;     /* when the last torque write went out */
  balbot_servo_setup_t setup;  /* hal_motors_setup's verdict, or rebooted */
  uint64_t setup_retry_us;     /* idle: the next set-up attempt */
  unsigned setup_check;        /* idle steps since the last set-up read-back */
  bool setup_check_knees;      /* the pair it is of */
  uint64_t reboot_retry_us;    /* idle: the next automatic Reboot of a servo in error */
} g;

static const uint8_t DXL_ID[HAL_NUM_MOTORS] = {BALBOT_DXL_ID_WHEEL_L, BALBOT_DXL_ID_WHEEL_R,
                                               BALBOT_DXL_ID_KNEE_L, BALBOT_DXL_ID_KNEE_R};

static float clampf(float x, float lo, float hi) { return x < lo ? lo : (x > hi ? hi : x); }
static float P(unsigned id) { return g.param[id]; }
static void set_fault(uint32_t bit, bool on) {
  if (on) g.st.faults |= bit;
  else g.st.faults &= ~bit;
}

/* ---- how the robot was built ([build]) ------------------------------------------- */
/* The generated blocks carry robot.toml's mounting signs and knee zero; the live values
 * differ on a robot built otherwise, and the core converts at the servo boundary. */
static float wheel_flip(int i) { /* +1: as the blocks assume, -1: mounted the other way */
  const float live = P(i == 0 ? BALBOT_P_WHEEL_DIR_LEFT : BALBOT_P_WHEEL_DIR_RIGHT);
  return live * (float)(i == 0 ? BALBOT_WHEEL_DIR_BAKED_L : BALBOT_WHEEL_DIR_BAKED_R);
}
static int32_t knee_ofs(int i) {
  return (int32_t)P(i == 0 ? BALBOT_P_KNEE_ZERO_OFS_LEFT : BALBOT_P_KNEE_ZERO_OFS_RIGHT);
}
static int16_t neg16(int16_t v) { return v == INT16_MIN ? INT16_MAX : (int16_t)-v; }
static void orient3(const balbot_orientation_t *o, int16_t v[3]) {
  const int16_t b[3] = {v[0], v[1], v[2]};
  for (int i = 0; i < 3; ++i) v[i] = o->sign[i] > 0 ? b[o->axis[i]] : neg16(b[o->axis[i]]);
}

/* The board's readings in body axes (imu_orientation; 0: as mounted, nothing done). The
 * words are a signed permutation; the IMU library's roll and pitch are its own board's, so
 * they go through the gravity direction they imply (at rest the accelerometer reads
 * (-sin p, sin r cos p, cos r cos p) g, controllers.py attitude) and back. */
static void imu_to_body(hal_imu_t *imu) {
  const unsigned k = (unsigned)P(BALBOT_P_IMU_ORIENTATION);
  if (k == 0u || k >= BALBOT_ORIENTATION_COUNT) return;
  const balbot_orientation_t *o = &balbot_orientations[k];
  orient3(o, imu->acc_raw);
  orient3(o, imu->gyro_raw);
  orient3(o, imu->gyro_uncal);
  const float r = imu->rpy_deg[0] * DEG2RAD, p = imu->rpy_deg[1] * DEG2RAD;
  const float ub[3] = {-sinf(p), sinf(r) * cosf(p), cosf(r) * cosf(p)};
  float u[3];
  for (int i = 0; i < 3; ++i) u[i] = (float)o->sign[i] * ub[o->axis[i]];
  imu->rpy_deg[0] = atan2f(u[1], u[2]) / DEG2RAD;
  imu->rpy_deg[1] = atan2f(-u[0], sqrtf(u[1] * u[1] + u[2] * u[2])) / DEG2RAD;
}

/* ---- servo set-up ------------------------------------------------------------------ */

const balbot_servo_setup_t *balbot_servo_setup(void) { return &g.setup; }

/* The set-up (hal_motors_setup: checks, RAM items written and read back). Torque is off
 * (boot, idle). A rebooted servo counts as recovered once it passes again. */
static void servo_setup_run(void) {
  int motor = -1;
  const uint8_t was = g.setup.state;
  const uint8_t r = hal_motors_setup(&motor);
  g.setup.state = r;
  g.setup.id = r == BALBOT_PROTO_SERVO_SETUP_OK || motor < 0 || motor >= HAL_NUM_MOTORS
                   ? 0u : DXL_ID[motor];
  if (r == BALBOT_PROTO_SERVO_SETUP_OK && was == BALBOT_PROTO_SERVO_SETUP_REBOOTED)
    g.setup.reboots++;
  set_fault(BALBOT_FAULT_SERVO_SETUP, r != BALBOT_PROTO_SERVO_SETUP_OK);
}

/* A servo's RAM settings are back at their defaults (it rebooted: a brownout, a Reboot):
 * its gains or profiles are the factory ones, its Bus Watchdog off. Stop (the motor latch:
 * wheels off until re-armed) and refuse arming until idle has run the set-up again. */
static void servo_rebooted(uint8_t lost) {
  int i = 0;
  while (i < HAL_NUM_MOTORS - 1 && !((lost >> i) & 1u)) i++;
  g.setup.state = BALBOT_PROTO_SERVO_SETUP_REBOOTED;
  g.setup.id = DXL_ID[i];
  set_fault(BALBOT_FAULT_SERVO_SETUP, true);
  balbot_safety_motors_failed(&g.safe);
  g.bus_dog_stale = true;
  g.torque_known = false;
}

/* Idle (the robot stopped) with a servo not set up: try the set-up again, outside any
 * control step; the steps it covered are skipped, not counted as overruns. */
static void servo_setup_retry(void) {
  const uint64_t now = hal_time_us();
  if (g.st.mode != BALBOT_MODE_IDLE || g.setup.state == BALBOT_PROTO_SERVO_SETUP_OK ||
      now < g.setup_retry_us)
    return;
  servo_setup_run();
  const uint64_t end = hal_time_us();
  g.setup_retry_us = end + SETUP_RETRY_US;
  while (g.next_us <= end) g.next_us += BALBOT_CONTROL_PERIOD_US;
}

/* Not driving: one pair's set-up RAM items read back every SETUP_CHECK_STEPS periods, so a
 * servo that rebooted while limp (its torque reads off either way) is found before arming. */
static void servo_setup_check(void) {
  if (g.setup.state != BALBOT_PROTO_SERVO_SETUP_OK || g.motors.ok_mask != ALL_MOTORS ||
      ++g.setup_check < SETUP_CHECK_STEPS)
    return;
  uint8_t lost = 0;
  if (!hal_motors_setup_read(g.setup_check_knees, &lost)) return; /* again next period */
  g.setup_check = 0;
  g.setup_check_knees = !g.setup_check_knees;
  if (lost) servo_rebooted(lost);
}

/* Idle with a servo reporting a hardware error (an overload shutdown latches it and keeps
 * its torque off until a Reboot): send it a Reboot, then set it up again (its RAM items
 * are back at their defaults). Only in idle: the robot is stopped and limp. */
static void servo_error_reboot(uint64_t now) {
  if (g.st.mode != BALBOT_MODE_IDLE || now < g.reboot_retry_us) return;
  for (int i = 0; i < HAL_NUM_MOTORS; ++i) {
    if (!((g.motors.ok_mask >> i) & 1u) || g.motors.hw_error[i] == 0u) continue;
    g.reboot_retry_us = now + REBOOT_RETRY_US;
    if (!hal_motors_reboot(i)) return;
    g.motors.hw_error[i] = 0;
    g.setup.state = BALBOT_PROTO_SERVO_SETUP_REBOOTED;
    g.setup.id = DXL_ID[i];
    set_fault(BALBOT_FAULT_SERVO_SETUP, true);
    g.setup_retry_us = 0; /* set up again at the next poll */
    g.bus_dog_stale = true;
    return;
  }
}

void balbot_init(void) {
  memset(&g, 0, sizeof g);
  for (unsigned i = 0; i < BALBOT_PARAM_COUNT; ++i) g.param[i] = balbot_param_defs[i].value;
  g.st.mode = BALBOT_MODE_IDLE;
  balbot_safety_init(&g.safe);
  g.st.controller = (uint8_t)P(BALBOT_P_CONTROLLER);
  g.battery_filt = -1.0f;
  g.motor_backoff = MOTOR_BACKOFF_MIN;
  g.st.knee_goal[0] = g.st.knee_goal[1] = BALBOT_KNEE_ZERO_TICKS;
  g.st.last_host_us = hal_time_us();
  balbot_param_store_load(); /* a valid stored table replaces the defaults */
  g.st.controller = (uint8_t)P(BALBOT_P_CONTROLLER); /* (knee goals: moved with the offsets) */
  balbot_link_init();
  /* the step grid starts here; its first step comes after the servo set-up and the Bus
   * Watchdog write below (~10 ms of packets), on the grid, so neither shifts it nor
   * counts as an overrun */
  const uint64_t t0 = hal_time_us();
  g.started = true;
  servo_setup_run();
  /* at boot, outside any control step (four writes with status take ~1 ms: more than a
   * fast loop's slack); re-written on arming only when it may have tripped */
  g.bus_dog_stale = !hal_motors_bus_watchdog(BUS_WATCHDOG_UNITS);
  g.goals_sent_us = hal_time_us();
  g.next_us = t0 + BALBOT_CONTROL_PERIOD_US * (1u + (g.goals_sent_us - t0) / BALBOT_CONTROL_PERIOD_US);
  hal_watchdog_start(IWDG_TIMEOUT_MS);
}

/* ---- commands ---------------------------------------------------------------------- */

static uint64_t stale_us(void) {
  return (uint64_t)((uint32_t)P(BALBOT_P_HOST_TIMEOUT_MS) * 1000u);
}

/* The latest reference point whose time has come (t_us <= now), if any: the one track mode
 * propagates, or the newest due point still queued (queued points are in time order). */
static bool latest_due_point(uint64_t now, ref_point_t *out) {
  bool found = false;
  if (g.st.mode == BALBOT_MODE_TRACK && g.have_point) {
    *out = g.point;
    found = true;
  }
  for (unsigned i = 0; i < g.ring_count; ++i) {
    const ref_point_t *p = &g.ring[(g.ring_head + i) % TRACK_RING];
    if (p->t_us > now) break;
    *out = *p;
    found = true;
  }
  return found;
}

const char *balbot_mode_refusal(void) { return balbot_safety_refusal_text(g.refusal); }

bool balbot_set_mode(balbot_mode_t mode) {
  g.refusal = BALBOT_PROTO_MODE_REFUSAL_NO_SUCH_MODE;
  if ((unsigned)mode > (unsigned)BALBOT_MODE_ONBOARD) return false;
  const uint64_t now = hal_time_us();
  if (mode != BALBOT_MODE_IDLE && !balbot_safety_armed(&g.safe, g.st.mode)) {
    /* Arming (from idle, after a tilt cutoff, a motor or an IMU fault): safety.c decides.
     * A refused command does not feed the watchdog. */
    const balbot_arm_inputs_t in = {
        .have_ticks = g.have_ticks,
        .servos_set_up = g.setup.state == BALBOT_PROTO_SERVO_SETUP_OK,
        .pitch = g.st.pitch, .lib_pitch = g.lib_pitch,
        .acc_tilt = g.acc_tilt, .rearm_tilt = P(BALBOT_P_REARM_TILT_DEG) * DEG2RAD,
        .att_settle = g.state[BALBOT_STATE_ATT_SETTLE], .att_settle_s = P(BALBOT_P_ATT_SETTLE_S),
        .period_s = BALBOT_CONTROL_T};
    const balbot_refusal_t why = balbot_safety_arm(&g.safe, &in, &g.st.faults);
    if (why != BALBOT_REFUSAL_NONE) {
      g.refusal = why;
      return false;
    }
  }
  g.st.last_host_us = now;
  set_fault(BALBOT_FAULT_HOST_TIMEOUT, false);
  if (mode == BALBOT_MODE_ONBOARD) {
    /* Constant v_r, w_r of the latest due point, propagated on board from it (never from a
     * point still in the future: that would jump the reference ahead). A point older than
     * host_timeout_ms would put the reference far ahead (the robot would race to it), and
     * with no due point there is nothing to start from: then start from where the robot
     * is, with that point's (or the newest one's) v_r, w_r. */
    ref_point_t due;
    if (latest_due_point(now, &due) && now - due.t_us <= stale_us()) {
      g.point = due;
    } else {
      memset(&g.point, 0, sizeof g.point);
      g.point.q[0] = g.st.x;
      g.point.q[1] = g.st.y;
      g.point.q[2] = g.st.theta;
      if (latest_due_point(now, &due)) memcpy(g.point.q + 3, due.q + 3, 2 * sizeof(float));
      else if (g.have_pushed) memcpy(g.point.q + 3, g.last_pushed.q + 3, 2 * sizeof(float));
      g.point.t_us = now;
    }
    g.have_point = true;
  } else if (mode == BALBOT_MODE_TRACK && g.st.mode != BALBOT_MODE_TRACK) {
    /* Wait for the first due point; points queued before and now overdue are dropped (one
     * of them would be propagated by its whole age: a reference metres away). */
    g.have_point = false;
    while (g.ring_count > 0 && g.ring[g.ring_head].t_us <= now) {
      g.ring_head = (g.ring_head + 1u) % TRACK_RING;
      g.ring_count--;
    }
  }
  if (mode == BALBOT_MODE_TELEOP && g.st.mode != BALBOT_MODE_TELEOP)
    g.sp_v = g.sp_w = 0.0f; /* never resume an old setpoint */
  g.st.mode = (uint8_t)mode;
  return true;
}

bool balbot_set_controller(balbot_controller_t c) {
  if (c != BALBOT_CTRL_SMC && c != BALBOT_CTRL_LQR && c != BALBOT_CTRL_FBFN) return false;
  if ((uint8_t)c != g.st.controller) g.was_driving = false; /* restart integrators */
  g.param[BALBOT_P_CONTROLLER] = (float)c;
  g.st.controller = (uint8_t)c;
  return true;
}

void balbot_heartbeat(void) {
  g.st.last_host_us = hal_time_us();
  set_fault(BALBOT_FAULT_HOST_TIMEOUT, false);
}

bool balbot_set_setpoint(float v, float w, float height) {
  if (!isfinite(v) || !isfinite(w) || !isfinite(height)) return false;
  balbot_heartbeat();
  g.sp_v = v; /* control_step clamps to max_speed / max_yaw_rate and rate-limits */
  g.sp_w = w;
  g.sp_height = height; /* knee_level clamps to the knee range */
  return true;
}

bool balbot_push_reference(uint64_t t_us, const float qr[3], const float mur[2]) {
  for (int i = 0; i < 3; ++i)
    if (!isfinite(qr[i])) return false;
  if (!isfinite(mur[0]) || !isfinite(mur[1])) return false;
  balbot_heartbeat();
  if (g.ring_count > 0) {
    /* Points come in time order; an older one means the host restarted its stream. */
    ref_point_t *newest = &g.ring[(g.ring_head + g.ring_count - 1u) % TRACK_RING];
    if (t_us == newest->t_us) { /* the same point again (a re-send): update it in place */
      memcpy(newest->q, qr, 3 * sizeof(float));
      memcpy(newest->q + 3, mur, 2 * sizeof(float));
      g.last_pushed = *newest;
      return true;
    }
    if (t_us < newest->t_us) g.ring_count = 0;
  }
  if (g.ring_count == TRACK_RING) { /* full: the oldest queued point goes */
    g.ring_head = (g.ring_head + 1u) % TRACK_RING;
    g.ring_count--;
  }
  ref_point_t *p = &g.ring[(g.ring_head + g.ring_count) % TRACK_RING];
  p->t_us = t_us;
  memcpy(p->q, qr, 3 * sizeof(float));
  memcpy(p->q + 3, mur, 2 * sizeof(float));
  g.ring_count++;
  g.last_pushed = *p;
  g.have_pushed = true;
  return true;
}

size_t balbot_param_count(void) { return BALBOT_PARAM_COUNT; }

bool balbot_param_get(uint16_t id, float *value) {
  if (id >= BALBOT_PARAM_COUNT) return false;
  *value = g.param[id];
  return true;
}

const char *balbot_param_refusal(uint16_t id, float value) {
  if (id >= BALBOT_PARAM_COUNT) return "no such id";
  const balbot_param_def_t *d = &balbot_param_defs[id];
  if (!(value >= d->min && value <= d->max)) return "outside [min, max]"; /* NaN too */
  if (id == BALBOT_P_CONTROLLER && value != 0.0f && value != 1.0f && value != 2.0f)
    return "controller: 0, 1 or 2";
  const bool build = id == BALBOT_P_WHEEL_DIR_LEFT || id == BALBOT_P_WHEEL_DIR_RIGHT ||
                     id == BALBOT_P_KNEE_ZERO_OFS_LEFT || id == BALBOT_P_KNEE_ZERO_OFS_RIGHT ||
                     id == BALBOT_P_IMU_ORIENTATION;
  if (build && value != floorf(value)) return "a whole number";
  if ((id == BALBOT_P_WHEEL_DIR_LEFT || id == BALBOT_P_WHEEL_DIR_RIGHT) && value == 0.0f)
    return "wheel_dir: +1 or -1";
  /* changing how the robot is built while it drives would flip a wheel or the IMU */
  if (build && g.st.mode != BALBOT_MODE_IDLE) return "mode idle only";
  /* eq. 31-33: c_theta's denominator r1*B4 + r2*B2 crosses zero at r2/r1 = -B4/B2 and the
   * sliding dynamics are unstable above it; BALBOT_R2_OVER_R1_MAX keeps a margin. */
  const float r1 = id == BALBOT_P_R1 ? value : g.param[BALBOT_P_R1];
  const float r2 = id == BALBOT_P_R2 ? value : g.param[BALBOT_P_R2];
  if ((id == BALBOT_P_R1 || id == BALBOT_P_R2) && !(r2 < BALBOT_R2_OVER_R1_MAX * r1))
    return "unstable: need r2<" BALBOT_R2_OVER_R1_MAX_TEXT "*r1";
  return NULL;
}

bool balbot_param_set(uint16_t id, float value) {
  if (balbot_param_refusal(id, value) != NULL) return false;
  balbot_param_store_touch();
  if (id == BALBOT_P_CONTROLLER)
    return balbot_set_controller((balbot_controller_t)(int)value);
  if (id == BALBOT_P_KNEE_ZERO_OFS_LEFT || id == BALBOT_P_KNEE_ZERO_OFS_RIGHT) {
    /* the goal held in idle keeps its knee angle: the servo's zero moved, not the knee
     * (else the first armed step would swing the knee by the whole offset) */
    const int i = id == BALBOT_P_KNEE_ZERO_OFS_LEFT ? 0 : 1;
    g.st.knee_goal[i] += (int32_t)value - knee_ofs(i);
  }
  g.param[id] = value;
  return true;
}

const balbot_status_t *balbot_status(void) { return &g.st; }

/* ---- sensing ----------------------------------------------------------------------- */

typedef enum { MOTORS_OK, MOTORS_MISSED, MOTORS_FAILED } motors_read_t;

static motors_read_t read_motors(void) {
  /* A silent servo makes every group read wait for the bus timeout (several control
   * periods: ~11 ms or ~35 ms at 1 Mbit/s depending on the DynamixelSDK port handler's
   * LATENCY_TIMER, see hal_opencr.cpp): after a failure read only every motor_backoff steps (doubling, capped), so
   * the loop keeps its rate and keeps the wheels stopped meanwhile. */
  if (g.motor_skip > 0) {
    g.motor_skip--;
    return MOTORS_FAILED;
  }
  hal_motors_t m;
  memset(&m, 0, sizeof m);
  const uint8_t answered = hal_motors_read(&m) ? ALL_MOTORS : (uint8_t)(m.ok_mask & ALL_MOTORS);
  bool hw_err = false;
  for (int i = 0; i < HAL_NUM_MOTORS; ++i)
    if ((answered >> i) & 1u) hw_err = hw_err || m.hw_error[i] != 0;
  const balbot_motors_verdict_t v = balbot_safety_motors(&g.safe, answered, hw_err, &g.st.faults);
  if (v == BALBOT_MOTORS_MISSED) return MOTORS_MISSED;
  if (v == BALBOT_MOTORS_FAILED && answered != ALL_MOTORS) {
    g.motor_skip = g.motor_backoff;
    g.motor_backoff = g.motor_backoff >= MOTOR_BACKOFF_MAX / 2u ? MOTOR_BACKOFF_MAX
                                                                 : g.motor_backoff * 2u;
    return MOTORS_FAILED;
  }
  g.motor_backoff = MOTOR_BACKOFF_MIN;
  for (int i = 0; i < HAL_NUM_MOTORS; ++i) { /* a knee's tolerated miss: its last values */
    if (!((answered >> i) & 1u)) continue;
    g.motors.present_velocity[i] = m.present_velocity[i];
    g.motors.present_position[i] = m.present_position[i];
    g.motors.hw_error[i] = m.hw_error[i];
  }
  g.motors.ok_mask = answered;
  return v == BALBOT_MOTORS_OK ? MOTORS_OK : MOTORS_FAILED;
}

static void update_battery(void) {
  const float v = hal_battery_voltage();
  if (g.battery_filt < 0.0f) g.battery_filt = v;
  g.battery_filt += (v - g.battery_filt) * (BALBOT_CONTROL_T / (BATTERY_TAU_S + BALBOT_CONTROL_T));
  g.st.battery_v = g.battery_filt;
  const float lo = P(BALBOT_P_LOW_BATTERY_V);
  if (g.battery_filt < lo) set_fault(BALBOT_FAULT_LOW_BATTERY, true);
  else if (g.battery_filt > lo + BATTERY_HYST_V) set_fault(BALBOT_FAULT_LOW_BATTERY, false);
}

/* true when this call switched the knees' torque on */
static bool apply_torque(uint64_t now, bool wheels, bool knees) {
  /* A sync write gets no status packet, so "sent" is not "received": while the wheels are
   * meant to be off, torque-off is re-sent every TORQUE_REFRESH_US in case a packet was
   * lost. Remembered only once the write went out: a failed write is retried next period. */
  const bool refresh = !wheels && now - g.torque_sent_us >= TORQUE_REFRESH_US;
  if (g.torque_known && wheels == g.wheels_cmd_on && knees == g.knees_cmd_on && !refresh)
    return false;
  const bool wheels_up = wheels && !(g.torque_known && g.wheels_cmd_on);
  const bool knees_up = knees && !(g.torque_known && g.knees_cmd_on);
  /* arming the wheels: rewrite their Bus Watchdog first when it may have tripped (the bus
   * was quiet, e.g. an EEPROM stall in idle; a servo fault: it may have been off the bus)
   * or the last write failed: a tripped one refuses goals until written again */
  if (wheels_up && (g.bus_dog_stale || now - g.goals_sent_us > BUS_QUIET_US))
    g.bus_dog_stale = !hal_motors_bus_watchdog(BUS_WATCHDOG_UNITS);
  if (hal_motors_torque(wheels, knees)) {
    /* torque switched on: read it back from the next period on (the wheels first), not
     * a whole verify cycle later, so a lost torque-on leaves a wheel limp ~2 periods */
    if (wheels_up || knees_up) { /* (not in this step: torque + read-back overrun 500 Hz) */
      g.torque_check = TORQUE_VERIFY_STEPS - 2u;
      g.torque_check_knees = !wheels_up;
    }
    g.torque_known = true;
    g.wheels_cmd_on = wheels;
    g.knees_cmd_on = knees;
    g.torque_sent_us = now;
    return knees_up;
  }
  return false;
}

/* A goal write went out now: the bus's heartbeat for the wheels' Bus Watchdog. A gap longer
 * than BUS_QUIET_US before it (an EEPROM stall, say) may have tripped it. */
static void goals_sent(uint64_t now) {
  if (now - g.goals_sent_us > BUS_QUIET_US) g.bus_dog_stale = true;
  g.goals_sent_us = now;
}

/* ---- references -------------------------------------------------------------------- */

/* Track mode: the latest queued point whose time has come becomes the one propagated. */
static void track_take_due(uint64_t now) {
  while (g.ring_count > 0 && g.ring[g.ring_head].t_us <= now) {
    g.point = g.ring[g.ring_head];
    g.have_point = true;
    g.ring_head = (g.ring_head + 1u) % TRACK_RING;
    g.ring_count--;
  }
}

/* ref (x_r, y_r, theta_r, v_r, w_r, dt) and whether to track; false: balance in place. */
static bool fill_reference(uint64_t now, float ref[BALBOT_REF_N]) {
  memset(ref, 0, BALBOT_REF_N * sizeof(float));
  bool tracking = (g.st.mode == BALBOT_MODE_TRACK || g.st.mode == BALBOT_MODE_ONBOARD) &&
                  g.have_point;
  if (g.st.mode == BALBOT_MODE_TRACK) {
    track_take_due(now);
    tracking = g.have_point;
    /* A point propagated for longer than host_timeout_ms is stale (eq. 36 would carry it
     * by its whole age): balance in place until a fresh one is due. */
    if (tracking && now > g.point.t_us && now - g.point.t_us > stale_us()) tracking = false;
    set_fault(BALBOT_FAULT_TRACK_STARVED, g.ring_count == 0 || (g.have_point && !tracking));
  } else {
    set_fault(BALBOT_FAULT_TRACK_STARVED, false);
  }
  if (!tracking) return false;
  ref[BALBOT_REF_X_R] = g.point.q[0];
  ref[BALBOT_REF_Y_R] = g.point.q[1];
  ref[BALBOT_REF_THETA_R] = g.point.q[2];
  ref[BALBOT_REF_V_R] = g.point.q[3];
  ref[BALBOT_REF_W_R] = g.point.q[4];
  /* eq. 36 is propagated exactly along the arc from the point's own time. */
  /* (32-bit microseconds: 71 min; onboard mode re-bases every second.) */
  const uint64_t age = now > g.point.t_us ? now - g.point.t_us : 0u;
  ref[BALBOT_REF_DT] = (float)(uint32_t)(age > 0xFFFFFFFFu ? 0xFFFFFFFFu : age) * 1e-6f;
  return true;
}

/* ---- the control step -------------------------------------------------------------- */

/* Wheels off: torque off (re-sent periodically) and zero goal velocities every period, so a
 * lost torque-off packet never leaves a wheel running on its last goal. */
static void wheels_off(uint64_t now, bool knees_hold) {
  (void)apply_torque(now, false, knees_hold);
  const int32_t stop[2] = {0, 0};
  (void)hal_motors_write(stop, g.st.knee_goal);
  goals_sent(now);
  g.st.wheels_on = false;
  g.st.wheel_goal[0] = g.st.wheel_goal[1] = 0;
  g.was_driving = false;
}

static bool imu_finite(const hal_imu_t *imu) {
  /* gyro_raw is int16 (always finite); a NaN angle would pass the clamps as a full-speed
   * command (fmin(fmax(NaN, lo), hi) = lo) and slip through the tilt cutoff. */
  return isfinite(imu->rpy_deg[0]) && isfinite(imu->rpy_deg[1]) && isfinite(imu->rpy_deg[2]);
}

static void control_step(uint64_t now) {
  balbot_status_t *st = &g.st;
  st->t_us = now;
  st->steps++;

  /* -- sense ---------------------------------------------------------------------- */
  hal_imu_t imu;
  memset(&imu, 0, sizeof imu);
  const bool imu_ok = hal_imu_read(&imu) && imu_finite(&imu);
  if (imu_ok) imu_to_body(&imu);
  /* gravity in board axes (x forward, z up): a still body pitched by th reads
   * (-g sin th, 0, g cos th). cIMU's Madgwick starts level after begin() and turns toward
   * the true tilt at ~11.5 deg/s, so right after boot only the accelerometer tells. */
  g.acc_tilt = atan2f(-(float)imu.acc_raw[0], (float)imu.acc_raw[2]);
  g.lib_pitch = imu.rpy_deg[1] * DEG2RAD;
  balbot_safety_imu(&g.safe, imu_ok, st->mode, &st->faults); /* latched while driving */
  const motors_read_t motors = read_motors();
  if (motors == MOTORS_MISSED && imu_ok) {
    /* A tolerated miss: no fresh encoders, so no control step; the servos keep the last
     * goals for one period and the next good read's tick difference covers both. */
    update_battery();
    return;
  }
  const bool motors_ok = motors == MOTORS_OK;
  if (!motors_ok) {
    balbot_safety_motors_failed(&g.safe); /* safe stop until re-armed */
    g.bus_dog_stale = true;
  }
  update_battery();
  if (!imu_ok || !motors_ok) {
    /* Blind: no balance possible. Wheels off now; knees keep holding unless a servo is
     * the problem. */
    wheels_off(now, balbot_safety_knees_hold(st->mode, motors_ok));
    servo_error_reboot(now);
    g.have_ticks = false;
    return;
  }

  float sens[BALBOT_SENSORS_N];
  sens[BALBOT_SENSOR_ROLL_DEG] = imu.rpy_deg[0];
  sens[BALBOT_SENSOR_PITCH_DEG] = imu.rpy_deg[1];
  sens[BALBOT_SENSOR_GYRO_X_RAW] = (float)imu.gyro_raw[0];
  sens[BALBOT_SENSOR_GYRO_Y_RAW] = (float)imu.gyro_raw[1];
  sens[BALBOT_SENSOR_GYRO_Z_RAW] = (float)imu.gyro_raw[2];
  sens[BALBOT_SENSOR_WHEEL_VEL_L] = wheel_flip(0) * (float)g.motors.present_velocity[HAL_WHEEL_L];
  sens[BALBOT_SENSOR_WHEEL_VEL_R] = wheel_flip(1) * (float)g.motors.present_velocity[HAL_WHEEL_R];
  for (int i = 0; i < 2; ++i) {
    /* Tick differences in integers (a float holds only 24 bits of a multi-turn count);
     * unsigned arithmetic makes the +-2^31 wrap harmless. */
    const int32_t p = g.motors.present_position[HAL_WHEEL_L + i];
    const int32_t d = (int32_t)((uint32_t)p - (uint32_t)g.ticks_prev[i]);
    sens[BALBOT_SENSOR_WHEEL_DTICKS_L + i] = g.have_ticks ? wheel_flip(i) * (float)d : 0.0f;
    g.ticks_prev[i] = p;
  }
  g.have_ticks = true;
  sens[BALBOT_SENSOR_KNEE_TICKS_L] = (float)(g.motors.present_position[HAL_KNEE_L] - knee_ofs(0));
  sens[BALBOT_SENSOR_KNEE_TICKS_R] = (float)(g.motors.present_position[HAL_KNEE_R] - knee_ofs(1));
  /* Filtered supply: control_step scales the speed limits so balance keeps wheel speed. */
  sens[BALBOT_SENSOR_BATTERY_V] = g.battery_filt;
  sens[BALBOT_SENSOR_ACC_X_RAW] = (float)imu.acc_raw[0];
  sens[BALBOT_SENSOR_ACC_Y_RAW] = (float)imu.acc_raw[1];
  sens[BALBOT_SENSOR_ACC_Z_RAW] = (float)imu.acc_raw[2];

  /* -- mode -> reference and command ---------------------------------------------- */
  const uint64_t timeout_us = (uint64_t)((uint32_t)P(BALBOT_P_HOST_TIMEOUT_MS) * 1000u);
  const uint64_t host_age = now > st->last_host_us ? now - st->last_host_us : 0u;
  if (balbot_safety_host(st->mode, host_age, timeout_us, &st->faults)) {
    /* Host lost: stop and balance in place; moving again needs a mode command. */
    st->mode = BALBOT_MODE_BALANCE;
  }
  float ref[BALBOT_REF_N], cmd[BALBOT_CMD_N];
  const bool tracking = fill_reference(now, ref);
  cmd[BALBOT_CMD_TRACK] = tracking ? 1.0f : 0.0f;
  cmd[BALBOT_CMD_V_SP] = st->mode == BALBOT_MODE_TELEOP ? g.sp_v : 0.0f;
  cmd[BALBOT_CMD_W_SP] = st->mode == BALBOT_MODE_TELEOP ? g.sp_w : 0.0f;
  cmd[BALBOT_CMD_KNEE_HEIGHT] = g.sp_height;
  /* reset: first step of a drive (boot, arming, after a stop) restarts the integrators. */
  cmd[BALBOT_CMD_RESET] = g.was_driving ? 0.0f : 1.0f;

  /* -- Fig. 2, generated ---------------------------------------------------------- */
  float goal[BALBOT_GOAL_N];
  balbot_control_step(sens, g.state, ref, cmd, g.param, goal, g.state, g.telem);
  balbot_telemetry_to_status(st, g.telem);
  if (st->mode == BALBOT_MODE_ONBOARD && g.have_point && now > g.point.t_us &&
      now - g.point.t_us > REBASE_US) {
    /* Keep dt small so float time keeps its resolution over long runs. */
    g.point.q[0] = st->x_ref;
    g.point.q[1] = st->y_ref;
    g.point.q[2] = st->theta_ref;
    g.point.t_us = now;
  }
  for (int i = 0; i < BALBOT_STATE_N; ++i)
    if (!isfinite(g.state[i])) { /* never carry a NaN into the next period */
      /* Keep the odometry pose when it is still finite (the wheels did not jump). */
      float pose[3] = {g.state[BALBOT_STATE_X], g.state[BALBOT_STATE_Y],
                       g.state[BALBOT_STATE_THETA]};
      if (!isfinite(pose[0]) || !isfinite(pose[1]) || !isfinite(pose[2])) {
        pose[0] = st->x;
        pose[1] = st->y;
        pose[2] = st->theta;
      }
      if (!isfinite(pose[0]) || !isfinite(pose[1]) || !isfinite(pose[2]))
        memset(pose, 0, sizeof pose);
      memset(g.state, 0, sizeof g.state);
      g.state[BALBOT_STATE_X] = pose[0];
      g.state[BALBOT_STATE_Y] = pose[1];
      g.state[BALBOT_STATE_THETA] = pose[2];
      g.was_driving = false;
      break;
    }

  /* -- safety --------------------------------------------------------------------- */
  balbot_safety_tilt(&g.safe, st->pitch, g.lib_pitch, P(BALBOT_P_TILT_CUTOFF_DEG) * DEG2RAD,
                     &st->faults);
  if (!balbot_safety_may_drive(&g.safe, st->mode)) {
    wheels_off(now, st->mode != BALBOT_MODE_IDLE);
    servo_setup_check();
    return;
  }

  /* -- write: clamp again in integers, so a bad gain or a NaN never reaches a servo --- */
  int32_t wheel[2], knee[2];
  for (int i = 0; i < 2; ++i) {
    const float w = clampf(goal[BALBOT_GOAL_WHEEL_GOAL_L + i], -(float)BALBOT_WHEEL_GOAL_LIMIT,
                           (float)BALBOT_WHEEL_GOAL_LIMIT);
    const float k = clampf(goal[BALBOT_GOAL_KNEE_GOAL_L + i], (float)BALBOT_KNEE_GOAL_MIN,
                           (float)BALBOT_KNEE_GOAL_MAX);
    wheel[i] = isfinite(w) ? (int32_t)(wheel_flip(i) * w) : 0;
    knee[i] = isfinite(k) ? (int32_t)k + knee_ofs(i) : st->knee_goal[i];
  }
  if (apply_torque(now, true, true)) {
    /* the knees' torque goes on now: their first goal is where they are (a knee that sagged
     * while limp is not snapped back; the Profile Velocity limits the way to the law's) */
    for (int i = 0; i < 2; ++i) {
      const int32_t p = g.motors.present_position[HAL_KNEE_L + i];
      knee[i] = p < BALBOT_KNEE_GOAL_MIN ? BALBOT_KNEE_GOAL_MIN
                : p > BALBOT_KNEE_GOAL_MAX ? BALBOT_KNEE_GOAL_MAX : p;
    }
  }
  (void)hal_motors_write(wheel, knee);
  goals_sent(now);
  /* Torque-on went out as a sync write (no status packet): read it back every few periods
   * and send it again when a servo did not take it (a lost packet, a servo that rebooted). */
  /* not in a step whose group read already waited for a packet timeout (a knee's lost
   * status): a second timeout would run it past its period; next period instead */
  if (++g.torque_check >= TORQUE_VERIFY_STEPS && g.motors.ok_mask == ALL_MOTORS) {
    const uint8_t pair = g.torque_check_knees ? 0x0Cu : 0x03u;
    uint8_t on = 0;
    uint8_t lost = 0;
    if (hal_motors_torque_read(g.torque_check_knees, &on) &&
        ((on & pair) == pair || hal_motors_setup_read(g.torque_check_knees, &lost))) {
      /* off where it should be on: a lost torque-on (send it again), or a servo that
       * rebooted (its set-up RAM items are the defaults: stop) */
      if (lost) servo_rebooted(lost);
      else if ((on & pair) != pair) g.torque_known = false;
      g.torque_check = 0;
      g.torque_check_knees = !g.torque_check_knees;
    } else {
      g.torque_check = TORQUE_VERIFY_STEPS - 1u; /* no answer (a lost packet): again next period */
    }
  }
  memcpy(st->wheel_goal, wheel, sizeof wheel);
  memcpy(st->knee_goal, knee, sizeof knee);
  st->wheels_on = g.wheels_cmd_on;
  g.was_driving = true;
}

void balbot_poll(void) {
  balbot_link_poll();
  servo_setup_retry();
  const uint64_t now = hal_time_us();
  if (!g.started) {
    g.started = true;
    g.next_us = now;
  }
  if (now < g.next_us) return;
  uint64_t start = g.next_us;
  if (now - start >= BALBOT_CONTROL_PERIOD_US) {
    /* A whole period missed: count it and re-phase rather than run a burst of
     * catch-up steps on stale sensors. */
    g.st.overruns++;
    g.overrun_until_us = now + OVERRUN_FLAG_US;
    start = now;
  }
  g.next_us = start + BALBOT_CONTROL_PERIOD_US;
  set_fault(BALBOT_FAULT_OVERRUN, now < g.overrun_until_us);
  control_step(now);
  hal_watchdog_refresh(); /* a loop that runs its steps is a healthy one */
  const uint64_t end = hal_time_us();
  if (end > g.next_us) { /* this step itself ran past its period */
    g.st.overruns++;
    g.overrun_until_us = end + OVERRUN_FLAG_US;
    set_fault(BALBOT_FAULT_OVERRUN, true);
  }
  g.st.loop_time_us = (uint32_t)(end - now);
  if (g.st.loop_time_us > g.st.step_us_max) g.st.step_us_max = g.st.loop_time_us;
  balbot_link_step(&g.st);
}
