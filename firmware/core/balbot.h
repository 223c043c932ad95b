/* balbot portable core: public API. The board layer (OpenCR sketch, or the emulator) calls
 * balbot_init() once and balbot_poll() as often as it can; everything else is for the
 * emulator, the host-side C tests and telemetry. C11 / C++11; no heap; single instance.
 *
 * The core only sees firmware/core/hal.h. All times come from hal_time_us(). */
#ifndef BALBOT_BALBOT_H
#define BALBOT_BALBOT_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Operating modes (the protocol's mode command carries these numbers). */
typedef enum {
  BALBOT_MODE_IDLE = 0,    /* torque off on every servo */
  BALBOT_MODE_BALANCE = 1, /* balance in place: v_ref = w_ref = 0 */
  BALBOT_MODE_TELEOP = 2,  /* host streams v, w, knee height setpoints */
  BALBOT_MODE_TRACK = 3,   /* host streams timed reference points; eq. 36-42 on board */
  BALBOT_MODE_ONBOARD = 4  /* constant v_r, w_r of the last point, propagated on board */
} balbot_mode_t;

/* Fault flags (bit mask): the bits of codegen/protocol.toml's `fault` enum (telemetry.faults);
 * link.c fails to compile if the generated codec disagrees. */
enum {
  BALBOT_FAULT_TILT = 0x0001u,          /* |pitch| > tilt_cutoff_deg: wheels off until re-armed */
  BALBOT_FAULT_HOST_TIMEOUT = 0x0002u,  /* no setpoint/heartbeat for host_timeout_ms */
  BALBOT_FAULT_MOTOR_MISSING = 0x0004u, /* a servo did not answer the group read */
  BALBOT_FAULT_MOTOR_ERROR = 0x0008u,   /* a servo reported a hardware error */
  BALBOT_FAULT_IMU = 0x0010u,           /* IMU not ready or not finite; latched while driving */
  BALBOT_FAULT_LOW_BATTERY = 0x0020u,   /* battery below low_battery_v */
  BALBOT_FAULT_OVERRUN = 0x0040u,       /* a control step overran (set for 1 s; see overruns) */
  BALBOT_FAULT_TRACK_STARVED = 0x0080u, /* track mode: no future reference point queued */
  BALBOT_FAULT_SERVO_SETUP = 0x0100u     /* a servo failed its set-up check or rebooted */
};

/* Controller selection: SMC of the paper, the LQR baseline, or SMC + FBFN compensation. */
typedef enum { BALBOT_CTRL_SMC = 0, BALBOT_CTRL_LQR = 1, BALBOT_CTRL_FBFN = 2 } balbot_controller_t;

/* balbot_status_t, the snapshot of the core for telemetry and tests: generated
 * (codegen/templates/firmware/balbot_status.h.j2) with one float member per control_step
 * telemetry output, named as codegen/controllers.py TELEMETRY (st->pitch, st->x, ...). */
#include "balbot_status.h"

/* Board entry points. */
void balbot_init(void);
void balbot_poll(void);

/* Direct commands (also what the protocol handlers call). Return false when refused. */
bool balbot_set_mode(balbot_mode_t mode);          /* false: refused (e.g. tilted) */
/* Why the last balbot_set_mode was refused: "not upright", "attitude settling" (the
 * estimate has not converged since boot or re-arm: ask again), "no sensor data yet",
 * "servo fault", "IMU fault", "no such mode". */
const char *balbot_mode_refusal(void);
bool balbot_set_controller(balbot_controller_t c); /* = param `controller` */
bool balbot_set_setpoint(float v, float w, float height); /* teleop; feeds the watchdog */
void balbot_heartbeat(void);                              /* feeds the watchdog */
/* Track mode: a reference point q_r=(x,y,theta), mu_r=(v_r,w_r), due at robot time t_us. */
bool balbot_push_reference(uint64_t t_us, const float qr[3], const float mur[2]);

/* Live parameters: id = index in robot.tunables() (firmware/core generated table). */
size_t balbot_param_count(void);
bool balbot_param_get(uint16_t id, float *value);
bool balbot_param_set(uint16_t id, float value); /* false: refused, value unchanged */
/* Why balbot_param_set(id, value) would be refused (unknown id, outside [min, max], or a
 * balance SMC weight pair r1, r2 with r2 >= BALBOT_R2_OVER_R1_MAX * r1); NULL: accepted. */
const char *balbot_param_refusal(uint16_t id, float value);

const balbot_status_t *balbot_status(void);

/* The servo set-up's state (hello_reply.servo_setup, servo_setup_id, servo_reboots). */
typedef struct {
  uint8_t state;    /* BALBOT_PROTO_SERVO_SETUP_* */
  uint8_t id;       /* Dynamixel ID of the servo it is about, 0: none */
  uint16_t reboots; /* servo reboots detected and recovered since boot */
} balbot_servo_setup_t;
const balbot_servo_setup_t *balbot_servo_setup(void);

#ifdef __cplusplus
}
#endif
#endif /* BALBOT_BALBOT_H */
