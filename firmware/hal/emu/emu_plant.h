/* The simulated robot as generated from hil/plant/__init__.py (CasADi -> C, double), behind a
 * fixed interface. hil/build.py renders the glue (emu_plant_glue.c) that implements this over
 * whatever symbol names codegen/c_backend.py produced. Each returns 0 on success. */
#ifndef BALBOT_EMU_PLANT_H
#define BALBOT_EMU_PLANT_H

#include "emu.h" /* EMU_TRUTH_N */

#define EMU_PLANT_NU 4
#define EMU_PLANT_ND 7 /* step L, step R, push, torque enable L, R, battery open-circuit V,
                        * held (emu.h hold_until_driven) */
#define EMU_PLANT_NNOISE 5
/* Run-time plant parameters (hil.plant.RUNTIME): the vector p every plant function takes,
 * emu_plant_np doubles named (comma-separated, in order) by emu_plant_param_names; the
 * robot the library was generated from gives emu_plant_p0. A library generated with the
 * values folded in (emu_plant_p_used == 0) ignores p. */
#define EMU_PLANT_NP_MAX 128
extern const int emu_plant_np, emu_plant_p_used;
extern const double emu_plant_p0[];
extern const char emu_plant_param_names[];

int emu_plant_nx(void);
extern const double emu_plant_x0[];       /* initial_state(robot) */
extern const unsigned emu_plant_dt_us;     /* 1e6 / plant_rate_hz */
extern const unsigned emu_plant_latency_us;/* [sim] actuation_latency */
extern const int emu_plant_pitch_index, emu_plant_pitch_rate_index; /* in x; -1: none */
extern const double emu_plant_ground_pitch_rad; /* where a fallen body meets the floor */
/* One plant step of dt = 1 / plant_rate_hz: x_next = plant_step(x, u, d, p). */
int emu_plant_step(const double *x, const double *u, const double *d, const double *p,
                   double *x_next);
int emu_plant_sensors(const double *x, const double *u, const double *d, const double *noise,
                      const double *p, double imu[5], double wheel_vel[2],
                      double wheel_ticks[2], double knee_ticks[2]);
int emu_plant_truth(const double *x, const double *u, const double *d, const double *p,
                    double truth[EMU_TRUTH_N]);
/* The supply voltage the servos and the board's battery reading see (sagging under load). */
int emu_plant_supply(const double *x, const double *u, const double *d, const double *p,
                     double supply_v[1]);
/* The board IMU: raw accelerometer and gyro words at its mounting point (noise: 6 standard
 * normals, new each sample, then the 3 axes' standard Wiener processes of the gyro bias
 * walk, kept by the world), and one cIMU::update() of OpenCR's IMU library on them (state of
 * emu_plant_ncimu doubles, boot value emu_plant_cimu_boot; calibrating while
 * state[emu_plant_imu_cal_index] > 0), every emu_plant_imu_period_us. */
#define EMU_PLANT_NWHITE_NOISE 6
#define EMU_PLANT_NRAW_NOISE 9
#define EMU_CIMU_MAX 32
extern const int emu_plant_ncimu;
extern const double emu_plant_cimu_boot[];
extern const unsigned emu_plant_imu_period_us, emu_plant_imu_cal_index;
int emu_plant_imu_raw(const double *x, const double *u, const double *d, const double *noise,
                      const double *p, double acc[3], double gyro[3]);
/* raw_words: the registers after the chip's DLPF (accRaw x y z = accData, gyroRaw x y z) */
int emu_plant_cimu_step(const double *s, const double acc[3], const double gyro[3], double dt,
                        const double *p, double *s_next, double rpy[3], double gyro_data[3],
                        double raw_words[6]);
/* The robot carried to a new attitude by hand: the filter holds it (its gyro saw it move). */
int emu_plant_cimu_reseat(const double *s, double pitch, double roll, const double *p,
                          double *s_next);

#endif /* BALBOT_EMU_PLANT_H */
