/* What the world shows of itself: truth records (one every record_every_us of plant time,
 * in a ring the caller drains with emu_records, keeping the newest), snapshots, counters. */
#include "emu_internal.h"

#include <string.h>

/* One plant step: a record when one is due (plant_step calls it last). */
void emu_record_step(void) {
  emu_world_t *w = &emu_w;
  if (w->t_x >= w->next_record_us) {
    w->next_record_us += w->cfg.record_every_us;
    if (w->rec_len == EMU_REC_CAP) { /* nobody is draining: keep the newest */
      w->rec_head = (w->rec_head + 1) % EMU_REC_CAP;
      w->rec_len--;
      w->stats.records_dropped++;
    }
    emu_snapshot(&w->rec[(w->rec_head + w->rec_len) % EMU_REC_CAP]);
    w->rec_len++;
  }
}

void emu_snapshot(emu_record_t *r) {
  const emu_world_t *w = &emu_w;
  memset(r, 0, sizeof *r);
  r->t_us = w->t_x;
  memcpy(r->truth, w->truth, sizeof r->truth);
  memcpy(r->u, w->u, sizeof r->u);
  memcpy(r->d, w->d, sizeof r->d);
  for (int i = 0; i < EMU_NUM_SERVOS; i++) {
    const emu_servo_t *s = &w->servo[i];
    r->present_velocity[i] = emu_ct_get_s32(s, XM430_ADDR_PRESENT_VELOCITY);
    r->present_position[i] = emu_ct_get_s32(s, XM430_ADDR_PRESENT_POSITION);
    r->torque_enable[i] = s->ct[XM430_ADDR_TORQUE_ENABLE];
    r->hw_error[i] = s->ct[XM430_ADDR_HARDWARE_ERROR_STATUS];
  }
  memcpy(r->imu, w->imu, sizeof r->imu);
  r->battery_v = w->supply_v;
}

size_t emu_records(emu_record_t *out, size_t max) {
  emu_world_t *w = &emu_w;
  size_t k = 0;
  for (; k < max && w->rec_len > 0; k++) {
    out[k] = w->rec[w->rec_head];
    w->rec_head = (w->rec_head + 1) % EMU_REC_CAP;
    w->rec_len--;
  }
  return k;
}

void emu_stats(emu_stats_t *out) { *out = emu_w.stats; }

void emu_gyro_walk(double out[3]) { memcpy(out, emu_w.gyro_walk, sizeof emu_w.gyro_walk); }
