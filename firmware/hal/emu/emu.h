/* The emulated OpenCR: the world around the firmware core (plant, Dynamixel bus, IMU, host
 * USB link, battery, faults) and the simulated clock that hal_time_us() reads.
 *
 * Lockstep, as PX4 SITL: the firmware never sees wall time. emu_run_until() calls
 * balbot_poll() once per poll quantum of simulated time; HAL calls that take time on the
 * real board (Dynamixel transfers) advance the clock inside the call, stepping the plant
 * as it goes. Nothing here reads a wall clock, so a run is a pure function of the config,
 * the seed and the host bytes (and the simulated times they were injected at).
 *
 * Single instance (the core is), no heap. Used by hil/emulator.py through ctypes and by the
 * sanitizer / fuzz drivers in this folder. C11. */
#ifndef BALBOT_EMU_H
#define BALBOT_EMU_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define EMU_NUM_SERVOS 4
#define EMU_CT_SIZE 256 /* one XM430 control table (RAM + EEPROM) per servo */
#define EMU_TRUTH_N 8   /* x, y, yaw, pitch, roll, v, yaw_rate, pitch_rate */

typedef struct {
  uint64_t seed;
  uint32_t plant_dt_us;          /* 1e6 / plant_rate_hz */
  uint32_t poll_us;              /* simulated time between two balbot_poll() calls */
  uint32_t actuation_latency_us; /* sensor sample -> goal applied to the plant */
  uint32_t dxl_baud;
  uint32_t bus_timeout_us;       /* how long a Write with status waits for a silent servo
                                  * (group reads: HAL_MOTORS_READ_TIMEOUT_MS, hal.h) */
  uint8_t dxl_id[EMU_NUM_SERVOS];/* by HAL role: wheel L, wheel R, knee L, knee R */
  uint8_t return_delay;          /* control table address 9, 2 us units */
  int32_t velocity_limit;        /* control table address 44 of the wheels */
  double battery_v;              /* battery open-circuit voltage at start (plant battery_voltage) */
  uint32_t usb_bytes_per_ms;     /* device -> host throughput of the CDC link */
  uint32_t record_every_us;      /* truth record period (multiple of plant_dt_us) */
  /* The floor under a fallen robot (the plant has no body-ground contact): pitch is held
   * at +-ground_pitch_rad, its rate zeroed. Indices into x; -1 disables. */
  int32_t pitch_index, pitch_rate_index;
  double ground_pitch_rad;
  /* The run-time plant parameters (emu_plant.h: emu_plant_np values in the order of
   * emu_plant_param_names), copied by emu_init; NULL: the library's own (emu_plant_p0). */
  const double *plant_p;
  int32_t plant_np;
  /* Nonzero: the robot is held still at x0 (a hand on it: the plant's input d[6]) until
   * both wheels are driven (torque on: armed), as one holds the real robot on a ramp until
   * it balances; unheld, its unpowered wheels would let it roll down and fall during boot. */
  int32_t hold_until_driven;
} emu_config_t;

/* Plant state size the library was built for (the generated plant's nx). */
int emu_nx(void);

/* Reset the world to x0 (nx doubles), servos at their defaults, clock at 0. Returns 0, or
 * < 0 for a config the library cannot run (-5: plant_np is not the library's). */
int emu_init(const emu_config_t *cfg, const double *x0);
/* Power the board on: balbot_init(). Between the two, the servo tables may be loaded. */
void emu_boot(void);
/* Run the firmware and the world until the clock reaches t_us (returns the clock). */
uint64_t emu_run_until(uint64_t t_us);
uint64_t emu_time_us(void);
/* The hand of the tester: put the robot in state x (nx doubles), e.g. stand it back up. */
void emu_set_state(const double *x);

/* Host USB link. Bytes the host wrote arrive now; lost / garbled by the link faults. */
size_t emu_host_rx(const uint8_t *buf, size_t len);
/* Bytes the firmware sent that have crossed the USB link by now. */
size_t emu_host_tx(uint8_t *buf, size_t max);
/* A lockstep host in one call (hil/batch.py): for each exchange i < n, the bytes
 * rx[rx_off[i] .. rx_off[i+1]) arrive now (emu_host_rx), the world runs until t_us[i]
 * (now_us[i]: the clock after it), and the bytes that crossed the link are appended to tx
 * (tx_marks[i]: how many tx holds after exchange i). The same as those calls one by one.
 * Returns the bytes written to tx (at most tx_max: give room for n exchanges of link
 * throughput, or bytes stay on the wire for the next read). */
size_t emu_host_exchanges(size_t n, const uint64_t *t_us, const uint8_t *rx,
                          const uint32_t *rx_off, uint8_t *tx, size_t tx_max, uint32_t *tx_marks,
                          uint64_t *now_us);

/* EEPROM (hal_nv_*): EMU_NV_SIZE bytes like the OpenCR core's flash emulation
 * (variants/OpenCR/hw/driver/drv_eeprom.c, 4 KB). A never-written cell does not read 0xFF:
 * drv_eeprom_read_byte returns its uninitialised stack variable, which EE_ReadVariable
 * leaves alone when the address has no entry, i.e. what the previous read left in that
 * slot (emulated: the last written cell's value a read returned, at first a byte of the
 * seed). Every byte written takes one 4-byte entry of the 32 KB page (8191 entries); a
 * write to a full page first copies every written cell to the other page and erases the
 * full sector (EE_PageTransfer): the CPU stalls EMU_NV_TRANSFER_US. After emu_init, before
 * the firmware boots: load it from ``path`` (every cell of a file counts as written; a
 * shorter file is padded with 0xFF; a missing file is a fresh board) and write every
 * hal_nv_write through to it. NULL or "" keeps it in RAM (a fresh board). Returns 0, or -1
 * when the file cannot be read. */
#define EMU_NV_SIZE 4096
#define EMU_NV_PAGE_ENTRIES 8191u /* (PAGE_SIZE 0x8000 - the page status word) / 4 */
/* page transfer (4096 EE_ReadVariable scans of the full page) + a 32 KB sector erase: about
 * 1 s, issue 22's estimate from drv_eeprom.c and the STM32F7 datasheet's erase time */
#define EMU_NV_TRANSFER_US 1000000u
int emu_nv_file(const char *path);

/* Faults. Times are simulated microseconds; an event in the past applies now. */
/* emu_fault_kind_t (EMU_F_*): codegen/emu_faults.toml, rendered into emu_fault_kinds.h */
#include "emu_fault_kinds.h"
int emu_fault(uint64_t t_us, int kind, double a, double b);

/* Built wrong on purpose (emu_build.c), before or after boot: a: role 0..3 (or the
 * orientation index), b: ticks. IDs, bauds and models are the servo tables' (poke). */
typedef enum {
  EMU_B_SERVO_REVERSED = 1, /* a: role; the servo mounted the other way round */
  EMU_B_SERVO_OFFSET = 2,   /* a: role, b: ticks its table reads more than the plant's */
  EMU_B_BOARD_ORIENT = 3    /* a: codegen/orientation.py index: the board mounted turned */
} emu_build_kind_t;
int emu_build_error(int kind, double a, double b);
/* The tester's hands: plant state x[idx] held at value after every plant step until the
 * clock reaches until_us (a bring-up stand holds the body, a hand turns a wheel). */
int emu_hold(int idx, double value, uint64_t until_us);
void emu_hold_release(void);
/* One run-time plant parameter (emu_plant_param_names order) changed now, e.g. the floor's
 * friction under a robot lifted onto a stand. */
int emu_plant_param_set(int i, double value);
double emu_plant_param_get(int i);
/* The plant state now (nx doubles). */
void emu_state(double *x);

/* A snapshot of the world, recorded every record_every_us of simulated time. */
typedef struct {
  uint64_t t_us;
  double truth[EMU_TRUTH_N];
  double u[4];                 /* goals the plant is using: wheel units L,R, knee ticks L,R */
  double d[6];                 /* step L, step R, push N, wheel torque L, R, battery open-circuit V */
  int32_t present_velocity[EMU_NUM_SERVOS];
  int32_t present_position[EMU_NUM_SERVOS];
  uint8_t torque_enable[EMU_NUM_SERVOS];
  uint8_t hw_error[EMU_NUM_SERVOS];
  double imu[5];               /* what hal_imu_read reports (roll, pitch deg, gyro raw) */
  double battery_v;            /* the supply the board measures (sags under the servos' load) */
} emu_record_t;
/* Oldest first; returns how many were copied (and removed). */
size_t emu_records(emu_record_t *out, size_t max);
/* The world now (same layout, not queued). */
void emu_snapshot(emu_record_t *out);

/* Counters, for tests and the bench. */
typedef struct {
  uint64_t polls, plant_steps, bus_reads, bus_writes, bus_timeouts;
  uint64_t host_rx_bytes, host_rx_dropped, host_rx_overflow, host_rx_garbled;
  uint64_t host_tx_bytes, host_tx_overflow;
  uint64_t last_goal_write_us;  /* clock when the last goal sync write finished */
  uint64_t last_goal_apply_us;  /* clock when the plant started using the last goals */
  uint64_t last_rx_us;          /* clock when the last host byte arrived */
  uint64_t records_dropped;
  /* host byte -> plant: from the arrival of the first host byte since the previous goal
   * write to the plant using the goals written after it (the command latency a setpoint
   * sees: wait for the next control step + actuation latency) */
  uint64_t rx_to_actuation_us, rx_to_actuation_count;
  uint64_t usb_writes_refused;  /* hal_serial_write calls refused (full ring / no host) */
  uint64_t nv_page_transfers;   /* EEPROM page transfers + sector erases (each a CPU stall) */
  uint64_t board_resets;        /* the IWDG reset the board (after EMU_F_HANG) */
  uint64_t bus_watchdog_trips;  /* servos stopped by their Bus Watchdog (address 98) */
  uint64_t hang_us;             /* when the last EMU_F_HANG took the CPU */
  uint64_t torque_reads;        /* Torque Enable read-backs (hal_motors_torque_read) */
  uint64_t bus_packets_lost;    /* Dynamixel packets lost (EMU_F_BUS_DROP) */
  uint64_t bus_status_corrupt;  /* status packets damaged (EMU_F_BUS_CORRUPT) */
  uint64_t servo_reboots;       /* servo RAM areas reset (EMU_F_SERVO_REBOOT, _BROWNOUT) */
} emu_stats_t;
void emu_stats(emu_stats_t *out);
/* The gyro bias random walk's standard Wiener process per axis (x, y, z; sqrt(s)) now: the
 * bias is imu_gyro_bias_walk_dps_rts times it. For tests. */
void emu_gyro_walk(double out[3]);

/* Dynamixel servo-bus bridge (the OpenCR USB-to-Dynamixel mode), by HAL role 0..3: the same
 * control tables the firmware reaches through the HAL. The Protocol 2.0 slave (hil/dxl_bus.py)
 * applies the servo's access rules and mirrors the tables through these raw calls. */
bool emu_servo_present(int role);
bool emu_servo_peek(int role, uint16_t addr, uint16_t len, uint8_t *out);
bool emu_servo_poke(int role, uint16_t addr, uint16_t len, const uint8_t *data);

#ifdef __cplusplus
}
#endif
#endif /* BALBOT_EMU_H */
