/* firmware/core/hal.h for the emulated OpenCR. Every call costs the simulated time its real
 * counterpart costs on the board: Dynamixel transfers take their Protocol 2.0 packet length
 * at the configured baud plus each servo's Return Delay Time, a silent servo costs the bus
 * timeout; the IMU and USB calls are treated as instantaneous (microseconds on the board). */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "balbot_config.h"
#include "emu_internal.h"

uint64_t hal_time_us(void) { return emu_w.now_us; }

bool hal_imu_read(hal_imu_t *out) {
  const emu_world_t *w = &emu_w;
  if (w->imu_fail || !w->imu_ready) return false;
  /* cIMU's rpy[] and gyroData[] (emu_world.c: imu_update), plus its accRaw[], gyroRaw[] */
  out->rpy_deg[0] = (float)w->imu[0];
  out->rpy_deg[1] = (float)w->imu[1];
  out->rpy_deg[2] = (float)w->imu_yaw_deg;
  for (int i = 0; i < 3; i++) {
    const double g = floor(w->imu[2 + i] + 0.5);
    out->gyro_raw[i] = (int16_t)(g > 32767.0 ? 32767.0 : g < -32768.0 ? -32768.0 : g);
    out->acc_raw[i] = (int16_t)w->acc_raw[i];
    out->gyro_uncal[i] = (int16_t)w->gyro_uncal[i];
  }
  return true;
}

/* Simulated time of n bytes on the bus (8N1: 10 bits a byte), rounded up to 1 us. */
static uint64_t bus_us(uint32_t bytes) {
  return ((uint64_t)bytes * 10u * 1000000u + emu_w.cfg.dxl_baud - 1u) / emu_w.cfg.dxl_baud;
}

/* Protocol 2.0 sizes: header 4 + ID 1 + length 2 + instruction 1 + CRC 2 = 10 bytes framing. */
enum { DXL_FRAME = 10, DXL_STATUS_DATA = 8 /* present velocity + present position */ };

/* A silent servo in a group read (hal_opencr.cpp): the packet timeout, set right after the
 * request (packet_start_time_ = millis()), fires at the first millis() tick more than
 * HAL_MOTORS_READ_TIMEOUT_MS after it (isPacketTimeout: elapsed > timeout); the board's
 * layer then stops, as the servos after it answer in ID order behind the silent one. */
static void silent_servo(uint64_t request_us) {
  emu_world_t *w = &emu_w;
  const uint64_t fire_us = (request_us / 1000u + HAL_MOTORS_READ_TIMEOUT_MS + 1u) * 1000u;
  if (fire_us > w->now_us) emu_advance_to(fire_us);
  w->stats.bus_timeouts++;
}

/* EMU_F_BUS_DROP: this packet is lost on the TTL bus (noise, a loose connector): no
 * receiver sees a valid one. Drawn from the bus's own seeded stream, only while p > 0 (a
 * run without the fault draws nothing). */
static bool packet_lost(void) {
  emu_world_t *w = &emu_w;
  if (!(w->bus_drop_p > 0.0) || emu_rng_uniform(&w->rng_bus) >= w->bus_drop_p) return false;
  w->stats.bus_packets_lost++;
  return true;
}

/* An instruction packet of n bytes on the bus; true when the servos heard it. */
static bool instruction(uint32_t bytes) {
  emu_advance_to(emu_w.now_us + bus_us(bytes));
  if (packet_lost()) return false;
  emu_servos_heard();
  return true;
}

/* The servo that answers role i's packets: the one with that role's ID at the bus baud
 * (emu_servo_for; another than servo i on a robot built with IDs swapped). When none does,
 * role i's own: nothing is then read from it, as the packet goes unanswered. */
static emu_servo_t *role_servo(int i) {
  const int j = emu_servo_for(i);
  return &emu_w.servo[j < 0 ? i : j];
}

/* Servo i's status packet (data_len bytes of data) in a group read requested at request_us,
 * as the DynamixelSDK's readRx -> rxPacket sees it (protocol2_packet_handler.cpp): none (a
 * silent servo, a lost request or a lost status) -> COMM_RX_TIMEOUT at the packet timeout;
 * a truncated one -> it waits for the rest until the timeout, COMM_RX_CORRUPT; a whole one
 * whose CRC fails -> COMM_RX_CORRUPT at once. false: the group read ends here, as
 * hal_opencr.cpp's does on any result but COMM_SUCCESS. */
static bool status_packet(int i, bool request_heard, uint64_t request_us, uint32_t data_len) {
  emu_world_t *w = &emu_w;
  if (!request_heard || !emu_servo_hears(i) || packet_lost()) {
    silent_servo(request_us);
    return false;
  }
  const uint64_t delay = 2u * role_servo(i)->ct[XM430_ADDR_RETURN_DELAY_TIME];
  const uint32_t bytes = DXL_FRAME + 1 + data_len;
  if (w->bus_corrupt_p > 0.0 && emu_rng_uniform(&w->rng_bus) < w->bus_corrupt_p) {
    w->stats.bus_status_corrupt++;
    if (w->bus_truncate) { /* half of it arrives, the rest never does */
      emu_advance_to(w->now_us + delay + bus_us(bytes / 2u));
      silent_servo(request_us);
    } else {
      emu_advance_to(w->now_us + delay + bus_us(bytes));
    }
    return false;
  }
  emu_advance_to(w->now_us + delay + bus_us(bytes));
  return true;
}

bool hal_motors_read(hal_motors_t *out) {
  emu_world_t *w = &emu_w;
  memset(out, 0, sizeof *out);
  /* Sync Read of 8 bytes from Present Velocity (128..135) of the four IDs */
  w->stats.bus_reads++;
  const bool heard = instruction(DXL_FRAME + 4 + HAL_NUM_MOTORS);
  const uint64_t request_us = w->now_us;
  for (int i = 0; i < HAL_NUM_MOTORS; i++) {
    /* the servo latches its registers on reception, answers after its Return Delay Time */
    const emu_servo_t *s = role_servo(i);
    const int32_t vel = emu_ct_get_s32(s, XM430_ADDR_PRESENT_VELOCITY);
    const int32_t pos = emu_ct_get_s32(s, XM430_ADDR_PRESENT_POSITION);
    const uint8_t err = s->ct[XM430_ADDR_HARDWARE_ERROR_STATUS];
    if (!status_packet(i, heard, request_us, DXL_STATUS_DATA)) break;
    out->present_velocity[i] = vel;
    out->present_position[i] = pos;
    out->hw_error[i] = err;
    out->ok_mask |= (uint8_t)(1u << i);
  }
  /* the sample the next goals are computed from (actuation latency is counted from here) */
  w->ctl_sample_us = w->sample_t_us;
  return out->ok_mask == (1u << HAL_NUM_MOTORS) - 1u;
}

/* Sync Write of `len` bytes to n servos: framing + address 2 + length 2 + n * (ID + data).
 * No status packet: true when the servos heard it (the firmware cannot tell). */
static bool sync_write(uint32_t n, uint32_t len) {
  emu_w.stats.bus_writes++;
  return instruction(DXL_FRAME + 4 + n * (1 + len));
}

void hal_watchdog_start(uint32_t timeout_ms) {
  emu_world_t *w = &emu_w;
  w->iwdg_on = true; /* wdg_setup: 1 kHz ticks, a 12-bit reload */
  w->iwdg_timeout_us = (uint64_t)(timeout_ms > 4095u ? 4095u : timeout_ms) * 1000u;
  w->iwdg_last_us = w->now_us;
}

void hal_watchdog_refresh(void) { emu_w.iwdg_last_us = emu_w.now_us; }

/* Two Write instructions per wheel (0, then the value), each with a status packet. */
bool hal_motors_bus_watchdog(uint8_t units_20ms) {
  emu_world_t *w = &emu_w;
  bool ok = true;
  for (int i = 0; i < 2; i++) {
    for (int k = 0; k < 2; k++) {
      emu_advance_to(w->now_us + bus_us(DXL_FRAME + 2 + 1));
      w->stats.bus_writes++;
      if (!emu_servo_hears(i) || packet_lost()) { /* no status: the SDK's timeout */
        emu_advance_to(w->now_us + w->cfg.bus_timeout_us);
        ok = false;
        break;
      }
      emu_servo_t *s = role_servo(i);
      s->last_rx_us = w->now_us;
      s->ct[XM430_ADDR_BUS_WATCHDOG] = k == 0 ? 0u : units_20ms;
      emu_advance_to(w->now_us + 2u * s->ct[XM430_ADDR_RETURN_DELAY_TIME] + bus_us(DXL_FRAME + 1));
      if (packet_lost()) { /* written, but its status never came: the caller cannot know */
        emu_advance_to(w->now_us + w->cfg.bus_timeout_us);
        ok = false;
        break;
      }
    }
  }
  return ok;
}

bool hal_motors_write(const int32_t wheel_goal_velocity[2], const int32_t knee_goal_position[2]) {
  emu_world_t *w = &emu_w;
  const bool wheels_heard = sync_write(2, 4); /* goal velocity of the wheels */
  const bool knees_heard = sync_write(2, 4);  /* goal position of the knees */
  emu_pending_t p = {0};
  for (int i = 0; i < 2; i++) { /* a servo that did not hear keeps its previous goal */
    p.wheel[i] = wheel_goal_velocity[i];
    p.knee[i] = knee_goal_position[i];
    for (int r = i; r < HAL_NUM_MOTORS; r += 2) {
      const int j = emu_servo_for(r); /* by ID: the servo built where role r is expected */
      p.to[r] = (int8_t)j;
      if (j >= 0 && (r < 2 ? wheels_heard : knees_heard)) p.reached |= (uint8_t)(1u << r);
    }
  }
  /* the plant sees the goals actuation_latency after the sample they came from, and never
   * before the write has crossed the bus */
  p.after_rx = w->rx_mark;
  p.rx_us = w->rx_mark_us;
  w->rx_mark = false;
  const uint64_t due = w->ctl_sample_us + w->cfg.actuation_latency_us;
  p.t_apply = due > w->now_us ? due : w->now_us;
  w->stats.last_goal_write_us = w->now_us;
  if (w->pend_len == EMU_PEND_CAP) { /* cannot happen at one write per period; keep newest */
    w->pend_head = (w->pend_head + 1) % EMU_PEND_CAP;
    w->pend_len--;
  }
  w->pend[(w->pend_head + w->pend_len) % EMU_PEND_CAP] = p;
  w->pend_len++;
  return true;
}

/* A Sync Write has no status packet (Protocol 2.0): the SDK's syncWriteTxOnly succeeds once
 * the bytes left, whoever heard them; so does this. */
bool hal_motors_torque(bool wheels_on, bool knees_on) {
  emu_world_t *w = &emu_w;
  if (!sync_write(HAL_NUM_MOTORS, 1)) return true; /* Torque Enable (64) of all four: lost */
  for (int i = 0; i < HAL_NUM_MOTORS; i++) {
    const bool on = i < 2 ? wheels_on : knees_on;
    const int j = emu_servo_for(i);
    if (j < 0) continue;
    emu_servo_t *s = &w->servo[j];
    if (on && s->torque_lost > 0) { /* this torque-on never reached it */
      s->torque_lost--;
      continue;
    }
    /* a servo in overload shutdown refuses torque until rebooted; turning it off is immediate
     * (safety path: no actuation latency) */
    if (on && s->ct[XM430_ADDR_HARDWARE_ERROR_STATUS]) continue;
    s->ct[XM430_ADDR_TORQUE_ENABLE] = on ? 1u : 0u;
  }
  return true;
}

/* Sync Read of Torque Enable (1 byte) of a pair; a silent servo ends it after the timeout.
 * (Both pairs hear the request: it is a broadcast.) */
bool hal_motors_torque_read(bool knees, uint8_t *on) {
  emu_world_t *w = &emu_w;
  *on = 0;
  w->stats.torque_reads++;
  const bool heard = instruction(DXL_FRAME + 4 + 2);
  const uint64_t request_us = w->now_us;
  for (int i = knees ? 2 : 0; i < (knees ? 4 : 2); i++) {
    const bool te = role_servo(i)->ct[XM430_ADDR_TORQUE_ENABLE] != 0u;
    if (!status_packet(i, heard, request_us, 1)) return false;
    if (te) *on |= (uint8_t)(1u << i);
  }
  return true;
}

size_t hal_serial_read(uint8_t *buf, size_t max) { return emu_fifo_pop(&emu_w.rx, buf, max); }

/* As the OpenCR core's CDC_Itf_Write: all or nothing; refused when it does not fit the TX
 * ring (the core refuses length >= free slots: one slot stays empty) or no host has the
 * port open (EMU_F_HOST_CLOSED). */
size_t hal_serial_write(const uint8_t *buf, size_t len) {
  emu_world_t *w = &emu_w;
  if (w->host_closed || len >= w->tx.cap - w->tx.len) {
    w->stats.usb_writes_refused++;
    return 0;
  }
  return emu_fifo_push(&w->tx, buf, len);
}

float hal_battery_voltage(void) { return (float)emu_w.supply_v; } /* the sagging supply */

size_t hal_nv_size(void) { return sizeof emu_w.nv; }

bool hal_nv_read(size_t offset, uint8_t *buf, size_t len) {
  emu_world_t *w = &emu_w;
  if (offset > sizeof w->nv || len > sizeof w->nv - offset) return false;
  for (size_t i = 0; i < len; i++) { /* EEPROM.read per byte (drv_eeprom_read_byte) */
    if (w->nv_written[offset + i]) w->nv_stale = w->nv[offset + i];
    buf[i] = w->nv_stale; /* a never-written cell: the slot's previous value */
  }
  return true;
}

/* One EEPROM.write (EE_WriteVariable): an entry in the valid page, or a page transfer and a
 * sector erase first when it is full (the CPU blocks meanwhile). */
static void nv_write_byte(size_t addr, uint8_t v) {
  emu_world_t *w = &emu_w;
  if (w->nv_page_used >= EMU_NV_PAGE_ENTRIES) {
    uint32_t live = 0;
    for (size_t i = 0; i < EMU_NV_SIZE; i++) live += w->nv_written[i] && i != addr;
    w->nv_page_used = live;
    w->stats.nv_page_transfers++;
    emu_advance_to(w->now_us + EMU_NV_TRANSFER_US);
  }
  w->nv[addr] = v;
  w->nv_written[addr] = true;
  w->nv_page_used++;
}

/* Written through to the --eeprom file (whole image: the file is the EEPROM). */
bool hal_nv_write(size_t offset, const uint8_t *buf, size_t len) {
  emu_world_t *w = &emu_w;
  if (offset > sizeof w->nv || len > sizeof w->nv - offset) return false;
  for (size_t i = 0; i < len; i++) nv_write_byte(offset + i, buf[i]);
  if (w->nv_path[0] == '\0') return true;
  FILE *f = fopen(w->nv_path, "wb");
  if (f == NULL) return false;
  const bool ok = fwrite(w->nv, 1, sizeof w->nv, f) == sizeof w->nv;
  return fclose(f) == 0 && ok;
}

/* ---- servo set-up (hal.h hal_motors_setup): the sequence hal_opencr.cpp runs, each
 * instruction with its status packet (Ping, Read, Write: Protocol 2.0), against the
 * emulated control tables, at the bus's timing. A silent servo or a lost packet costs the
 * SDK's timeout (cfg.bus_timeout_us). */

/* An instruction to servo i with `params` parameter bytes; true when it heard it. */
static bool setup_tx(int i, uint32_t params) {
  emu_world_t *w = &emu_w;
  emu_advance_to(w->now_us + bus_us(DXL_FRAME + params));
  w->stats.bus_writes++;
  if (!emu_servo_hears(i) || packet_lost()) {
    emu_advance_to(w->now_us + w->cfg.bus_timeout_us);
    return false;
  }
  role_servo(i)->last_rx_us = w->now_us;
  return true;
}

/* Its status packet with `data` bytes after its Return Delay Time; false: lost (timeout). */
static bool setup_rx(int i, uint32_t data) {
  emu_world_t *w = &emu_w;
  emu_advance_to(w->now_us + 2u * role_servo(i)->ct[XM430_ADDR_RETURN_DELAY_TIME] +
                 bus_us(DXL_FRAME + 1 + data));
  if (!packet_lost()) return true;
  emu_advance_to(w->now_us + w->cfg.bus_timeout_us);
  return false;
}

/* Read (addr 2 + length 2 parameters) of n bytes. */
static bool setup_read(int i, uint32_t n) { return setup_tx(i, 4) && setup_rx(i, n); }

/* Write of n bytes at addr (EEPROM items only with torque off: the e-manual's rule). */
static bool setup_write(int i, uint16_t addr, uint32_t v, int n) {
  emu_servo_t *s = role_servo(i);
  if (!setup_tx(i, 2u + (uint32_t)n)) return false;
  if (addr >= XM430_EEPROM_END || s->ct[XM430_ADDR_TORQUE_ENABLE] == 0u)
    emu_ct_put(s->ct, addr, v, n);
  return setup_rx(i, 0);
}

/* What set-up writes into RAM: the wheels' Velocity I, P gains (76, 78), the knees'
 * Profile Acceleration, Velocity (108, 112), as the contiguous bytes one write sends. */
static void setup_ram(int i, uint16_t *addr, uint8_t *bytes, int *n) {
  if (i < 2) {
    *addr = XM430_ADDR_VELOCITY_I_GAIN;
    emu_ct_put(bytes, 0, BALBOT_DXL_VELOCITY_I_GAIN, 2);
    emu_ct_put(bytes, 2, BALBOT_DXL_VELOCITY_P_GAIN, 2);
    *n = 4;
  } else {
    *addr = XM430_ADDR_PROFILE_ACCELERATION;
    emu_ct_put(bytes, 0, BALBOT_DXL_KNEE_PROFILE_ACCELERATION, 4);
    emu_ct_put(bytes, 4, BALBOT_DXL_KNEE_PROFILE_VELOCITY, 4);
    *n = 8;
  }
}

uint8_t hal_motors_setup(int *motor) {
  for (int i = 0; i < HAL_NUM_MOTORS; i++) {
    *motor = i;
    const uint8_t *t = role_servo(i)->ct;
    if (!setup_tx(i, 0) || !setup_rx(i, 3)) return BALBOT_PROTO_SERVO_SETUP_NO_ANSWER; /* Ping */
    if (emu_ct_get(t, XM430_ADDR_MODEL_NUMBER, 2) != XM430_DEFAULT_MODEL_NUMBER)
      return BALBOT_PROTO_SERVO_SETUP_WRONG_MODEL;
    if (t[XM430_ADDR_FIRMWARE_VERSION] < HAL_XM430_MIN_FIRMWARE)
      return BALBOT_PROTO_SERVO_SETUP_OLD_FIRMWARE;
    if (!setup_write(i, XM430_ADDR_TORQUE_ENABLE, 0, 1) || !setup_read(i, 2)) /* 10..11 */
      return BALBOT_PROTO_SERVO_SETUP_NO_ANSWER;
    const uint8_t mode = i < 2 ? XM430_OPERATING_MODE_VELOCITY : XM430_OPERATING_MODE_POSITION;
    if (t[XM430_ADDR_OPERATING_MODE] != mode &&
        (!setup_write(i, XM430_ADDR_OPERATING_MODE, mode, 1) || !setup_read(i, 1) ||
         t[XM430_ADDR_OPERATING_MODE] != mode))
      return BALBOT_PROTO_SERVO_SETUP_WRONG_MODE;
    if (t[XM430_ADDR_DRIVE_MODE] != 0u) return BALBOT_PROTO_SERVO_SETUP_WRONG_DRIVE_MODE;
    if (!setup_read(i, 12)) return BALBOT_PROTO_SERVO_SETUP_NO_ANSWER; /* 44..55 */
    const int32_t vlim = emu_ct_get_s32(role_servo(i), XM430_ADDR_VELOCITY_LIMIT);
    if (vlim < (i < 2 ? BALBOT_WHEEL_GOAL_LIMIT : BALBOT_DXL_KNEE_PROFILE_VELOCITY))
      return BALBOT_PROTO_SERVO_SETUP_VELOCITY_LIMIT_LOW;
    if (i >= 2 && (emu_ct_get_s32(role_servo(i), XM430_ADDR_MIN_POSITION_LIMIT) > BALBOT_KNEE_GOAL_MIN ||
                   emu_ct_get_s32(role_servo(i), XM430_ADDR_MAX_POSITION_LIMIT) < BALBOT_KNEE_GOAL_MAX))
      return BALBOT_PROTO_SERVO_SETUP_POSITION_LIMITS;
    uint16_t addr;
    uint8_t want[8];
    int n;
    setup_ram(i, &addr, want, &n);
    if (!setup_write(i, addr, emu_ct_get(want, 0, 4), n < 4 ? n : 4) ||
        (n > 4 && !setup_write(i, (uint16_t)(addr + 4), emu_ct_get(want, 4, 4), 4)) ||
        !setup_read(i, (uint32_t)n))
      return BALBOT_PROTO_SERVO_SETUP_NO_ANSWER;
    if (memcmp(t + addr, want, (size_t)n) != 0) return BALBOT_PROTO_SERVO_SETUP_NOT_VERIFIED;
  }
  *motor = -1;
  return BALBOT_PROTO_SERVO_SETUP_OK;
}

/* Sync Read of the set-up RAM items of a pair; a silent servo ends it after the timeout. */
bool hal_motors_setup_read(bool knees, uint8_t *lost) {
  emu_world_t *w = &emu_w;
  *lost = 0;
  const int first = knees ? 2 : 0;
  uint16_t addr;
  uint8_t want[8];
  int n;
  setup_ram(first, &addr, want, &n);
  const bool heard = instruction(DXL_FRAME + 4 + 2);
  const uint64_t request_us = w->now_us;
  for (int i = first; i < first + 2; i++) {
    const bool same = memcmp(role_servo(i)->ct + addr, want, (size_t)n) == 0;
    if (!status_packet(i, heard, request_us, (uint32_t)n)) return false;
    if (!same) *lost |= (uint8_t)(1u << i);
  }
  return true;
}

/* Reboot instruction (no parameters) with its status packet; the servo reboots after
 * sending it (XM430 e-manual: Reboot). */
bool hal_motors_reboot(int motor) {
  if (motor < 0 || motor >= HAL_NUM_MOTORS || !setup_tx(motor, 0)) return false;
  const bool ok = setup_rx(motor, 0);
  emu_servo_reboot(emu_servo_for(motor)); /* the servo that heard it (by ID) */
  return ok;
}
