/* The emulated OpenCR's world: its state (emu_w), the clock, the plant stepping and the
 * lifecycle (init, boot, run). The parts each step drives have files of their own, sharing
 * emu_internal.h: emu_servos.c (control tables), emu_imu.c, emu_usb.c (the host link),
 * emu_faults.c, emu_records.c, emu_rng.c. See emu.h for the model; emu_hal.c is the
 * firmware's view of it. */
#include "emu_internal.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "balbot.h"

emu_world_t emu_w;

/* ---- plant */
static double clampd(double v, double lo, double hi) { return v < lo ? lo : v > hi ? hi : v; }

static int32_t round_s32(double v) {
  return (int32_t)clampd(floor(v + 0.5), (double)INT32_MIN, (double)INT32_MAX);
}

/* Sample the servos' sensors and the supply at the current plant state (the IMU has its own
 * clock: emu_imu_update). */
static void sample_sensors(void) {
  emu_world_t *w = &emu_w;
  const double no_noise[EMU_PLANT_NNOISE] = {0};
  double imu[5], wv[2], wt[2], kt[2];
  w->d[5] = w->battery_v;
  emu_plant_sensors(w->x, w->u, w->d, no_noise, w->p, imu, wv, wt, kt);
  emu_plant_supply(w->x, w->u, w->d, w->p, &w->supply_v);
  emu_plant_truth(w->x, w->u, w->d, w->p, w->truth);
  const double vals[EMU_NUM_SERVOS][2] = {{wv[0], wt[0]}, {wv[1], wt[1]}, {0, kt[0]}, {0, kt[1]}};
  for (int i = 0; i < EMU_NUM_SERVOS; i++) {
    emu_servo_t *s = &w->servo[i];
    /* a servo mounted the other way round / a horn a spline off (emu_build.c; 1 and 0
     * built right) */
    const double sg = w->mount_sign[i], ofs = w->mount_ofs[i];
    emu_ct_set_s32(s, XM430_ADDR_PRESENT_VELOCITY, round_s32(sg * vals[i][0]));
    emu_ct_set_s32(s, XM430_ADDR_PRESENT_POSITION, round_s32(sg * vals[i][1] + ofs));
    emu_ct_put(s->ct, XM430_ADDR_PRESENT_INPUT_VOLTAGE, (uint32_t)lround(w->supply_v * 10.0), 2);
    emu_ct_put(s->ct, XM430_ADDR_REALTIME_TICK, (uint32_t)((w->t_x / 1000u) % 32768u), 2);
  }
  w->sample_t_us = w->t_x;
}

/* The wheel servo drives only when its torque is on and it is powered and healthy. */
static double wheel_drive(const emu_servo_t *s) {
  return (s->present && !s->ct[XM430_ADDR_HARDWARE_ERROR_STATUS] && s->ct[XM430_ADDR_TORQUE_ENABLE]) ? 1.0 : 0.0;
}

/* A fallen robot lies on the floor instead of swinging round its axle (inelastic stop). */
static void lie_on_the_floor(void) {
  emu_world_t *w = &emu_w;
  const int ip = w->cfg.pitch_index, ir = w->cfg.pitch_rate_index;
  if (ip < 0 || ir < 0 || w->cfg.ground_pitch_rad <= 0.0) return;
  const double lim = w->cfg.ground_pitch_rad;
  if (w->x[ip] > lim || w->x[ip] < -lim) {
    w->x[ip] = w->x[ip] > 0 ? lim : -lim;
    w->x[ir] = 0.0;
  }
}

static void plant_step(void) {
  emu_world_t *w = &emu_w;
  /* goals whose actuation time has come (queued by hal_motors_write) */
  while (w->pend_len > 0 && w->pend[w->pend_head].t_apply <= w->t_x) {
    const emu_pending_t *p = &w->pend[w->pend_head];
    for (int i = 0; i < 2; i++) { /* the servo that heard it (by ID); one whose Bus Watchdog
                                   * tripped refuses goals */
      if ((p->reached & (1u << i)) && w->servo[p->to[i]].ct[XM430_ADDR_BUS_WATCHDOG] != 0xFFu)
        emu_ct_set_s32(&w->servo[p->to[i]], XM430_ADDR_GOAL_VELOCITY, p->wheel[i]);
      if ((p->reached & (1u << (2 + i))) &&
          w->servo[p->to[2 + i]].ct[XM430_ADDR_BUS_WATCHDOG] != 0xFFu)
        emu_ct_set_s32(&w->servo[p->to[2 + i]], XM430_ADDR_GOAL_POSITION, p->knee[i]);
    }
    w->stats.last_goal_apply_us = w->t_x;
    if (p->after_rx) {
      w->stats.rx_to_actuation_us = w->t_x - p->rx_us;
      w->stats.rx_to_actuation_count++;
    }
    w->pend_head = (w->pend_head + 1) % EMU_PEND_CAP;
    w->pend_len--;
  }
  emu_apply_due_events();
  for (int i = 0; i < EMU_NUM_SERVOS; i++) emu_servo_bus_watchdog(i, w->t_x);
  for (int i = 0; i < 2; i++) {
    w->u[i] = w->mount_sign[i] * (double)emu_ct_get_s32(&w->servo[i], XM430_ADDR_GOAL_VELOCITY);
    w->u[2 + i] = (double)emu_ct_get_s32(&w->servo[2 + i], XM430_ADDR_GOAL_POSITION) -
                  w->mount_ofs[2 + i];
  }
  w->d[2] = (w->t_x < w->push_until_us) ? w->push_force : 0.0;
  w->d[3] = wheel_drive(&w->servo[HAL_WHEEL_L]);
  w->d[4] = wheel_drive(&w->servo[HAL_WHEEL_R]);
  w->d[5] = w->battery_v;
  if (w->d[6] > 0.5 && w->d[3] > 0.5 && w->d[4] > 0.5) w->d[6] = 0.0; /* armed: let go */
  double xn[EMU_NX_MAX];
  emu_plant_step(w->x, w->u, w->d, w->p, xn);
  memcpy(w->x, xn, sizeof(double) * (size_t)w->nx);
  emu_apply_holds();
  lie_on_the_floor();
  w->t_x += w->cfg.plant_dt_us;
  w->stats.plant_steps++;
  sample_sensors();
  if (w->t_x >= w->next_imu_us) { /* micros() - tTime >= update_us, polled every plant step */
    emu_imu_update();
    w->next_imu_us += emu_plant_imu_period_us;
  }
  emu_usb_step();
  emu_record_step();
}

void emu_advance_to(uint64_t t_us) {
  emu_world_t *w = &emu_w;
  while (w->t_x + w->cfg.plant_dt_us <= t_us) plant_step();
  if (t_us > w->now_us) w->now_us = t_us;
}

/* ---- lifecycle */
int emu_nx(void) { return emu_plant_nx(); }

int emu_init(const emu_config_t *cfg, const double *x0) {
  emu_world_t *w = &emu_w;
  memset(w, 0, sizeof *w);
  w->nx = emu_plant_nx();
  if (w->nx <= 0 || w->nx > EMU_NX_MAX) return -1;
  if (cfg->plant_dt_us == 0 || cfg->poll_us == 0 || cfg->dxl_baud == 0) return -2;
  if (cfg->record_every_us == 0 || cfg->record_every_us % cfg->plant_dt_us) return -3;
  if (cfg->pitch_index >= w->nx || cfg->pitch_rate_index >= w->nx) return -4;
  if (emu_plant_np < 0 || emu_plant_np > EMU_PLANT_NP_MAX) return -1;
  if (cfg->plant_p != NULL && cfg->plant_np != emu_plant_np) return -5;
  w->cfg = *cfg;
  w->cfg.plant_p = NULL; /* copied below: the caller's array need not outlive this call */
  memcpy(w->p, cfg->plant_p != NULL ? cfg->plant_p : emu_plant_p0,
         sizeof(double) * (size_t)emu_plant_np);
  memcpy(w->x, x0, sizeof(double) * (size_t)w->nx);
  emu_rng_seed(&w->rng_imu, cfg->seed);
  emu_rng_seed(&w->rng_link, cfg->seed ^ 0x6C696E6B6C696E6Bull);
  emu_rng_seed(&w->rng_walk, cfg->seed ^ 0x77616C6B77616C6Bull); /* "walkwalk" */
  emu_rng_seed(&w->rng_bus, cfg->seed ^ 0x6275736275736275ull);  /* "busbusbu" */
  w->imu_noise_scale = 1.0;
  w->battery_v = cfg->battery_v;
  w->rx = (emu_fifo_t){.buf = w->rx_buf, .cap = sizeof w->rx_buf};
  w->tx = (emu_fifo_t){.buf = w->tx_buf, .cap = sizeof w->tx_buf};
  w->wire = (emu_fifo_t){.buf = w->wire_buf, .cap = sizeof w->wire_buf};
  for (int i = 0; i < EMU_NUM_SERVOS; i++) {
    emu_servo_reset(&w->servo[i], cfg->dxl_id[i], i < 2, cfg);
    w->mount_sign[i] = 1.0;
  }
  w->next_record_us = cfg->record_every_us;
  memset(w->nv, 0xFF, sizeof w->nv); /* a fresh board: no cell written */
  memset(w->nv_written, 0, sizeof w->nv_written);
  w->nv_stale = (uint8_t)((cfg->seed * 0x9E3779B97F4A7C15ull) >> 56); /* whatever was there */
  w->nv_page_used = 0;
  memcpy(w->cimu, emu_plant_cimu_boot, sizeof(double) * (size_t)emu_plant_ncimu);
  w->next_imu_us = emu_plant_imu_period_us;
  w->d[5] = w->battery_v;
  w->d[6] = cfg->hold_until_driven ? 1.0 : 0.0;
  sample_sensors();
  return 0;
}

int emu_nv_file(const char *path) {
  emu_world_t *w = &emu_w;
  memset(w->nv, 0xFF, sizeof w->nv);
  memset(w->nv_written, 0, sizeof w->nv_written);
  w->nv_page_used = 0;
  w->nv_path[0] = '\0';
  if (path == NULL || path[0] == '\0') return 0;
  if (strlen(path) >= sizeof w->nv_path) return -1;
  FILE *f = fopen(path, "rb");
  if (f != NULL) {
    (void)fread(w->nv, 1, sizeof w->nv, f);
    const int bad = ferror(f);
    fclose(f);
    if (bad) return -1;
    /* a stored image: every cell has its entry (the page is compacted, as after a
     * transfer) */
    memset(w->nv_written, 1, sizeof w->nv_written);
    w->nv_page_used = EMU_NV_SIZE;
  }
  strcpy(w->nv_path, path);
  return 0;
}

/* Power on: setup() first runs cIMU::begin(), which blocks until the gyro calibration is
 * done (at most 5 s), then balbot_init. The robot sits through it with torque off. */
void emu_boot(void) {
  emu_world_t *w = &emu_w;
  const uint64_t give_up = w->t_x + 5000000u;
  while (!w->imu_ready && w->t_x < give_up) emu_advance_to(w->t_x + w->cfg.plant_dt_us);
  if (w->now_us < w->t_x) w->now_us = w->t_x;
  balbot_init();
}

/* The IWDG fired: the OpenCR resets. setup() runs again: the DynamixelSDK's port handler
 * switches the bus power off and on (the servos power-cycle: RAM items back to their
 * defaults, torque off; the EEPROM area kept, here re-made from the configuration), the USB
 * CDC re-enumerates (both rings empty), cIMU calibrates again, then balbot_init. */
void emu_board_reset(void) {
  emu_world_t *w = &emu_w;
  w->hung = false;
  w->iwdg_on = false;
  w->stats.board_resets++;
  for (int i = 0; i < EMU_NUM_SERVOS; i++) {
    const bool present = w->servo[i].present;
    emu_servo_reset(&w->servo[i], w->cfg.dxl_id[i], i < 2, &w->cfg);
    w->servo[i].present = present;
  }
  w->pend_len = 0;
  w->rx.len = w->rx.head = 0;
  w->tx.len = w->tx.head = 0;
  w->imu_ready = false;
  memcpy(w->cimu, emu_plant_cimu_boot, sizeof(double) * (size_t)emu_plant_ncimu);
  emu_boot();
}

uint64_t emu_run_until(uint64_t t_us) {
  emu_world_t *w = &emu_w;
  const uint64_t q = w->cfg.poll_us;
  while (w->now_us < t_us) {
    if (w->iwdg_on && w->now_us - w->iwdg_last_us >= w->iwdg_timeout_us) {
      emu_board_reset();
      continue;
    }
    if (!w->hung) { /* a hung CPU runs no loop (HardFault_Handler spins: stm32f7xx_it.c) */
      balbot_poll();
      w->stats.polls++;
    }
    /* a poll costs no simulated time unless the HAL spent some on the bus; either way the
     * next poll is at the next quantum boundary, so the schedule is independent of how the
     * caller chunks its run_until calls */
    emu_advance_to((w->now_us / q + 1) * q);
  }
  return w->now_us;
}

uint64_t emu_time_us(void) { return emu_w.now_us; }

void emu_set_state(const double *x) {
  emu_world_t *w = &emu_w;
  memcpy(w->x, x, sizeof(double) * (size_t)w->nx);
  sample_sensors();
  /* a placed robot was carried there: its IMU followed (truth: pitch 3, roll 4), in the
   * board's own axes when it is mounted turned (emu_build.c) */
  double pitch = w->truth[3], roll = w->truth[4];
  if (w->board_orient != 0) {
    const double up[3] = {-sin(pitch), sin(roll) * cos(pitch), cos(roll) * cos(pitch)};
    double ub[3];
    emu_board_from_body(up, ub);
    roll = atan2(ub[1], ub[2]);
    pitch = atan2(-ub[0], sqrt(ub[1] * ub[1] + ub[2] * ub[2]));
  }
  double s_next[EMU_CIMU_MAX];
  emu_plant_cimu_reseat(w->cimu, pitch, roll, w->p, s_next);
  memcpy(w->cimu, s_next, sizeof(double) * (size_t)emu_plant_ncimu);
}
