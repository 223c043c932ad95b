/* The emulated IMU (the board's IMU behind OpenCR's cIMU library): one update per IMU
 * period, with white noise and the gyro bias walk drawn from their own streams. */
#include "emu_internal.h"

#include <math.h>
#include <string.h>

/* One cIMU::update(): the raw words at the mounting point (new noise each sample, drawn
 * whether or not the firmware reads it: the sequence is fixed by the seed alone), then the
 * IMU library's calibration / averaging / Madgwick. Faults act on what the library reports. */
void emu_imu_update(void) {
  emu_world_t *w = &emu_w;
  double noise[EMU_PLANT_NRAW_NOISE];
  const double dt = (double)(w->t_x - w->last_imu_us) * 1e-6;
  for (int i = 0; i < EMU_PLANT_NWHITE_NOISE; i++)
    noise[i] = w->imu_noise_scale * emu_rng_normal(&w->rng_imu);
  /* the gyro bias walk (its own stream: the white noise sequence does not depend on it),
   * from the end of begin()'s calibration: W += sqrt(dt) N(0, 1) per sample */
  if (w->imu_ready)
    for (int i = 0; i < 3; i++) w->gyro_walk[i] += sqrt(dt) * emu_rng_normal(&w->rng_walk);
  for (int i = 0; i < 3; i++) noise[EMU_PLANT_NWHITE_NOISE + i] = w->gyro_walk[i];
  double acc[3], gyro[3], s_next[EMU_CIMU_MAX], rpy[3], gd[3], words[6];
  emu_plant_imu_raw(w->x, w->u, w->d, noise, w->p, acc, gyro);
  if (w->board_orient != 0) { /* the board mounted turned: the chip's axes are its own */
    double b[3];
    emu_board_from_body(acc, b);
    memcpy(acc, b, sizeof b);
    emu_board_from_body(gyro, b);
    memcpy(gyro, b, sizeof b);
  }
  /* the chip's DLPF, then the library: the registers it reads are the filtered words */
  emu_plant_cimu_step(w->cimu, acc, gyro, dt, w->p, s_next, rpy, gd, words);
  memcpy(w->cimu, s_next, sizeof(double) * (size_t)emu_plant_ncimu);
  w->last_imu_us = w->t_x;
  memcpy(w->acc_raw, words, sizeof acc);
  memcpy(w->gyro_uncal, words + 3, sizeof gyro);
  w->imu_ready = w->cimu[emu_plant_imu_cal_index] <= 0.0;
  w->imu[0] = rpy[0];
  w->imu[1] = rpy[1];
  for (int i = 0; i < 3; i++) w->imu[2 + i] = gd[i];
  w->imu_yaw_deg = rpy[2];
}
