/* Faults injected at robot times (emu_fault): pushes, steps, battery, missing or stalled
 * servos, IMU noise / bias / failure, link drops / garbling / silence, a closed host port;
 * each applies at the first plant step at or after its time. */
#include "emu_internal.h"

#include <math.h>
#include <string.h>

/* Index of a run-time plant parameter in emu_plant_param_names ("a,b,c"), or -1 (none of
 * that name, or the library was built with the parameters folded in). */
static int plant_param_index(const char *name) {
  if (!emu_plant_p_used) return -1;
  const size_t n = strlen(name);
  const char *s = emu_plant_param_names;
  for (int i = 0; *s; i++) {
    const char *end = strchr(s, ',');
    const size_t len = end ? (size_t)(end - s) : strlen(s);
    if (len == n && strncmp(s, name, n) == 0) return i < emu_plant_np ? i : -1;
    if (!end) break;
    s = end + 1;
  }
  return -1;
}

static void apply_fault(const emu_event_t *e) {
  emu_world_t *w = &emu_w;
  const int role = (int)e->a;
  switch (e->kind) {
  case EMU_F_PUSH:
    w->push_force = e->a;
    w->push_until_us = e->t_us + (uint64_t)llround(e->b * 1e6);
    break;
  case EMU_F_STEP:
    w->d[role == 1 ? 1 : 0] = e->b != 0.0 ? 1.0 : 0.0;
    break;
  case EMU_F_BATTERY:
    w->battery_v = e->a;
    break;
  case EMU_F_SERVO_MISSING:
    if (role >= 0 && role < EMU_NUM_SERVOS) {
      w->servo[role].present = e->b == 0.0;
      if (!w->servo[role].present) w->servo[role].ct[XM430_ADDR_TORQUE_ENABLE] = 0; /* unpowered */
    }
    break;
  case EMU_F_SERVO_STALL:
    if (role >= 0 && role < EMU_NUM_SERVOS) { /* XM430 overload shutdown */
      w->servo[role].ct[XM430_ADDR_HARDWARE_ERROR_STATUS] |= 0x20;
      w->servo[role].ct[XM430_ADDR_TORQUE_ENABLE] = 0;
    }
    break;
  case EMU_F_IMU_NOISE:
    w->imu_noise_scale = e->a;
    break;
  case EMU_F_IMU_BIAS: {
    /* the sensor itself shifts (the board knocked askew, a gyro offset jump): the raw
     * words move, so cIMU and the attitude block both see it. Added to the run-time plant
     * parameter (deg, deg/s); a library with the parameters folded in has none to move. */
    static const char *const names[5] = {"imu_roll_bias_deg", "imu_pitch_bias_deg",
                                         "imu_gyro_bias_x_dps", "imu_gyro_bias_y_dps",
                                         "imu_gyro_bias_z_dps"};
    const int k = role >= 0 && role < 5 ? plant_param_index(names[role]) : -1;
    if (k >= 0) w->p[k] += e->b;
    break;
  }
  case EMU_F_IMU_FAIL:
    w->imu_fail = e->a != 0.0;
    break;
  case EMU_F_LINK_DROP:
    w->link_drop_p = e->a;
    break;
  case EMU_F_LINK_GARBLE:
    w->link_garble_p = e->a;
    break;
  case EMU_F_LINK_SILENCE:
    w->link_silent = e->a != 0.0;
    break;
  case EMU_F_HOST_CLOSED:
    w->host_closed = e->a != 0.0;
    break;
  case EMU_F_TORQUE_LOST:
    if (role >= 0 && role < EMU_NUM_SERVOS) w->servo[role].torque_lost++;
    break;
  case EMU_F_BUS_DROP:
    w->bus_drop_p = e->a;
    break;
  case EMU_F_BUS_CORRUPT:
    w->bus_corrupt_p = e->a;
    w->bus_truncate = e->b != 0.0;
    break;
  case EMU_F_SERVO_REBOOT:
    emu_servo_reboot(role);
    break;
  case EMU_F_SERVO_BROWNOUT: /* the supply dipped below the servos' minimum: all reset */
    for (int i = 0; i < EMU_NUM_SERVOS; i++) emu_servo_reboot(i);
    break;
  case EMU_F_SERVO_MODEL: /* Model Number (0, read-only EEPROM): another servo on that ID */
    if (role >= 0 && role < EMU_NUM_SERVOS)
      emu_ct_put(w->servo[role].ct, XM430_ADDR_MODEL_NUMBER, (uint32_t)e->b, 2);
    break;
  case EMU_F_SERVO_MODE: /* Operating Mode (11, EEPROM) left at another value */
    if (role >= 0 && role < EMU_NUM_SERVOS) w->servo[role].ct[XM430_ADDR_OPERATING_MODE] = (uint8_t)e->b;
    break;
  case EMU_F_SERVO_VELOCITY_LIMIT: /* Velocity Limit (44, EEPROM) */
    if (role >= 0 && role < EMU_NUM_SERVOS)
      emu_ct_set_s32(&w->servo[role], XM430_ADDR_VELOCITY_LIMIT, (int32_t)e->b);
    break;
  case EMU_F_HANG:
    w->hung = true;
    w->stats.hang_us = e->t_us;
    break;
  case EMU_F_EEPROM_PAGE: /* drv_eeprom.c: the next write to a full page transfers it */
    w->nv_page_used = e->a <= 0.0 ? 0u
                      : e->a >= (double)EMU_NV_PAGE_ENTRIES ? EMU_NV_PAGE_ENTRIES
                                                             : (uint32_t)e->a;
    break;
  case EMU_F_PAYLOAD: {
    /* a point mass on the body's axis, b above the axle: the run-time mass, CoM height and
     * roll/pitch inertias about the new CoM (parallel axes), as hil.plant.payload_overrides */
    const int km = plant_param_index("body_mass"), kl = plant_param_index("com_height");
    const int kx = plant_param_index("body_ixx"), ky = plant_param_index("body_iyy");
    if (km < 0 || kl < 0 || kx < 0 || ky < 0 || !(e->a >= 0.0)) break;
    const double m = w->p[km], L = w->p[kl], mn = m + e->a;
    const double Ln = (m * L + e->a * e->b) / mn;
    const double extra = m * (L - Ln) * (L - Ln) + e->a * (e->b - Ln) * (e->b - Ln);
    w->p[km] = mn;
    w->p[kl] = Ln;
    w->p[kx] += extra;
    w->p[ky] += extra;
    break;
  }
  default:
    break;
  }
}

void emu_apply_due_events(void) {
  emu_world_t *w = &emu_w;
  for (int i = 0; i < w->n_events; i++) {
    emu_event_t *e = &w->events[i];
    if (!e->done && e->t_us <= w->t_x) {
      apply_fault(e);
      e->done = true;
    }
  }
}

int emu_fault(uint64_t t_us, int kind, double a, double b) {
  emu_world_t *w = &emu_w;
  if (!emu_fault_kind_known(kind)) return -1;
  /* reuse a finished slot so a long session can inject any number of faults */
  int slot = -1;
  for (int i = 0; i < w->n_events; i++)
    if (w->events[i].done) {
      slot = i;
      break;
    }
  if (slot < 0) {
    if (w->n_events == EMU_EVENT_CAP) return -2;
    slot = w->n_events++;
  }
  /* a fault "now" takes effect at the next plant step, never in the plant's past */
  const uint64_t t = t_us < w->t_x ? w->t_x : t_us;
  w->events[slot] = (emu_event_t){.t_us = t, .kind = kind, .a = a, .b = b, .done = false};
  return 0;
}
