/* Internal state of the emulated OpenCR, shared by the emulator's own C files only
 * (emu_world.c and the files it steps, emu_hal.c). */
#ifndef BALBOT_EMU_INTERNAL_H
#define BALBOT_EMU_INTERNAL_H

#include "balbot_proto.h"
#include "balbot_xm430.h"
#include "emu.h"
#include "emu_plant.h"
#include "hal.h"

#define EMU_NX_MAX 64
#define EMU_PEND_CAP 16
#define EMU_EVENT_CAP 64
#define EMU_REC_CAP 4096
#define EMU_HOLD_CAP 16

/* XM430 control table addresses (XM430_ADDR_*): codegen/xm430.toml, rendered into the
 * generated core as balbot_xm430.h */
_Static_assert(EMU_CT_SIZE >= XM430_TABLE_SIZE, "emu.h: EMU_CT_SIZE < the XM430 table");

typedef struct { uint64_t s[4]; } emu_rng_t;

typedef struct {
  uint8_t ct[EMU_CT_SIZE];
  bool present; /* on the bus and powered (a hardware error, e.g. overload, is latched in
                 * the table's Hardware Error Status until a reboot, as on the servo) */
  uint64_t last_rx_us; /* the last instruction packet it heard (its Bus Watchdog counts) */
  unsigned torque_lost; /* EMU_F_TORQUE_LOST: torque-on packets still to be lost */
} emu_servo_t;

typedef struct {
  uint8_t *buf;
  size_t cap, head, len;
} emu_fifo_t;

/* A goal sync write on its way to the plant (actuation latency). */
typedef struct {
  uint64_t t_apply;
  int32_t wheel[2], knee[2];
  uint8_t reached; /* bit per role: the servo was on the bus when the write went out */
  int8_t to[4];    /* by role: the servo that heard it (emu_servo_for) */
  bool after_rx;   /* the first write after host bytes arrived (rx_us): latency probe */
  uint64_t rx_us;
} emu_pending_t;

typedef struct {
  uint64_t t_us;
  int kind;
  double a, b;
  bool done;
} emu_event_t;

typedef struct {
  emu_config_t cfg;
  uint64_t now_us; /* the firmware clock */
  uint64_t t_x;    /* time of the plant state x (a plant-step boundary, <= now_us) */
  int nx;
  double x[EMU_NX_MAX];
  double p[EMU_PLANT_NP_MAX]; /* the run-time plant parameters (emu_config_t.plant_p) */
  double u[4], d[EMU_PLANT_ND];
  double imu[5], truth[EMU_TRUTH_N];
  uint64_t sample_t_us; /* plant time of the sensor values the servos report */
  uint64_t ctl_sample_us; /* sample time of the last group read (latency reference) */
  emu_servo_t servo[EMU_NUM_SERVOS];
  emu_pending_t pend[EMU_PEND_CAP];
  size_t pend_head, pend_len;
  emu_event_t events[EMU_EVENT_CAP];
  int n_events;
  emu_rng_t rng_imu, rng_link, rng_walk, rng_bus;
  double gyro_walk[3]; /* standard Wiener process per gyro axis since cIMU calibrated (sqrt(s)) */
  double imu_noise_scale;
  bool imu_fail;
  double push_force;
  uint64_t push_until_us;
  double battery_v; /* open-circuit (the battery fault sets it) */
  double supply_v;  /* at the servos and the board, under the present load */
  double cimu[EMU_CIMU_MAX];  /* OpenCR's IMU library (cIMU) state */
  uint64_t next_imu_us, last_imu_us;
  double acc_raw[3], gyro_uncal[3]; /* cIMU accRaw, gyroRaw of the last update */
  bool imu_ready;   /* cIMU calibrated (begin() returned) */
  double imu_yaw_deg; /* cIMU rpy[2] */
  double link_drop_p, link_garble_p;
  bool link_silent;
  double bus_drop_p;    /* EMU_F_BUS_DROP: probability a Dynamixel packet is lost */
  double bus_corrupt_p; /* EMU_F_BUS_CORRUPT: probability a status packet is damaged */
  bool bus_truncate;    /* ... truncated (else: a CRC error) */
  bool host_closed; /* EMU_F_HOST_CLOSED: CDC writes refused */
  bool rx_mark;        /* host bytes arrived since the last goal write, first at rx_mark_us */
  uint64_t rx_mark_us;
  uint8_t rx_buf[2048], tx_buf[BALBOT_PROTO_USB_TX_BUFFER], wire_buf[1 << 16];
  emu_fifo_t rx, tx, wire; /* host->board CDC buffer, board CDC buffer, bytes on the host side */
  emu_record_t rec[EMU_REC_CAP];
  size_t rec_head, rec_len;
  uint64_t next_record_us;
  emu_stats_t stats;
  /* built wrong on purpose (emu_build.c): by servo, its turn's sign and zero offset between
   * the plant and the control table; the board's orientation (codegen/orientation.py) */
  double mount_sign[EMU_NUM_SERVOS], mount_ofs[EMU_NUM_SERVOS];
  int board_orient;
  /* the tester's hands (emu_build.c): plant states held at a value until a time */
  struct { int idx; double value; uint64_t until_us; } hold[EMU_HOLD_CAP];
  int n_hold;
  uint8_t nv[EMU_NV_SIZE]; /* EEPROM emulation (hal_nv_*): the cells' latest values */
  bool nv_written[EMU_NV_SIZE]; /* the cell has an entry in the page (else: a stale read) */
  uint8_t nv_stale;        /* drv_eeprom_read_byte's uninitialised read_value slot */
  uint32_t nv_page_used;   /* entries of the valid page in use */
  bool hung;               /* EMU_F_HANG: the CPU spins in a fault handler, no poll runs */
  bool iwdg_on;            /* the STM32 IWDG (hal_watchdog_start; only a reset stops it) */
  uint64_t iwdg_timeout_us, iwdg_last_us;
  char nv_path[1024];      /* its file (emu_nv_file), "" = RAM only */
} emu_world_t;

extern emu_world_t emu_w;

/* Little-endian control-table fields of 1, 2 or 4 bytes. */
static inline void emu_ct_put(uint8_t *t, uint16_t addr, uint32_t v, int len) {
  for (int i = 0; i < len; i++) t[addr + i] = (uint8_t)(v >> (8 * i));
}

static inline uint32_t emu_ct_get(const uint8_t *t, uint16_t addr, int len) {
  uint32_t v = 0;
  for (int i = 0; i < len; i++) v |= (uint32_t)t[addr + i] << (8 * i);
  return v;
}

/* emu_world.c */
void emu_advance_to(uint64_t t_us);
void emu_board_reset(void); /* the IWDG fired: reboot the OpenCR (setup, balbot_init) */
/* emu_rng.c */
void emu_rng_seed(emu_rng_t *r, uint64_t seed);
uint64_t emu_rng_next(emu_rng_t *r);
double emu_rng_uniform(emu_rng_t *r);
double emu_rng_normal(emu_rng_t *r);
/* emu_servos.c */
void emu_servo_reset(emu_servo_t *s, uint8_t id, bool wheel, const emu_config_t *cfg);
int emu_servo_for(int role); /* the servo answering the firmware's packets for a role, -1 */
bool emu_servo_hears(int role); /* answers the firmware's packets */
void emu_servos_heard(void);    /* every servo that hears gets a packet now (broadcast) */
void emu_servo_bus_watchdog(int role, uint64_t t_us); /* trips it after its timeout */
void emu_servo_reboot(int role); /* RAM area back to its defaults, EEPROM kept */
int32_t emu_ct_get_s32(const emu_servo_t *s, uint16_t addr);
void emu_ct_set_s32(emu_servo_t *s, uint16_t addr, int32_t v);
/* emu_usb.c */
size_t emu_fifo_push(emu_fifo_t *f, const uint8_t *b, size_t n);
size_t emu_fifo_pop(emu_fifo_t *f, uint8_t *b, size_t n);
void emu_usb_step(void);    /* per plant step: the IN endpoint moves bytes to the host */
/* emu_imu.c */
void emu_imu_update(void);  /* one cIMU::update() at the plant state */
/* emu_faults.c */
void emu_apply_due_events(void);
/* emu_build.c */
void emu_apply_holds(void); /* per plant step, after it: what the hands hold */
void emu_board_from_body(const double body[3], double board[3]); /* board_orient */
/* emu_records.c */
void emu_record_step(void); /* per plant step: a truth record when one is due */

#endif /* BALBOT_EMU_INTERNAL_H */
