/* The four XM430-W350 control tables the firmware's bus talks to (the subset of the layout
 * the firmware and tools use): power-on defaults, who hears the bus, and the bridge that
 * lets hil/dxl_bus.py serve the same tables to the host's tools (peek/poke). */
#include "emu_internal.h"

#include <string.h>

/* Baud Rate (8) index of a bit rate; 0xFF if the servo has none. */
static uint8_t baud_index(uint32_t baud) {
  static const uint32_t rates[XM430_BAUD_RATE_COUNT] = XM430_BAUD_RATES;
  for (uint8_t i = 0; i < XM430_BAUD_RATE_COUNT; i++)
    if (rates[i] == baud) return i;
  return 0xFF;
}

int32_t emu_ct_get_s32(const emu_servo_t *s, uint16_t addr) {
  return (int32_t)emu_ct_get(s->ct, addr, 4);
}

void emu_ct_set_s32(emu_servo_t *s, uint16_t addr, int32_t v) {
  emu_ct_put(s->ct, addr, (uint32_t)v, 4);
}

void emu_servo_reset(emu_servo_t *s, uint8_t id, bool wheel, const emu_config_t *cfg) {
  memset(s, 0, sizeof *s);
  uint8_t *t = s->ct;
  /* the e-manual's initial values (codegen/xm430.toml) where the emulator uses them */
#define CT_PUT(name, v) emu_ct_put(t, XM430_ADDR_##name, (uint32_t)(v), XM430_SIZE_##name)
#define CT_DEFAULT(name) CT_PUT(name, XM430_DEFAULT_##name)
  CT_DEFAULT(MODEL_NUMBER); /* XM430-W350 */
  CT_PUT(FIRMWARE_VERSION, 46);
  CT_PUT(ID, id);
  CT_PUT(BAUD_RATE, baud_index(cfg->dxl_baud));
  CT_PUT(RETURN_DELAY_TIME, cfg->return_delay);
  CT_PUT(OPERATING_MODE, wheel ? XM430_OPERATING_MODE_VELOCITY : XM430_OPERATING_MODE_POSITION);
  CT_DEFAULT(TEMPERATURE_LIMIT);
  CT_DEFAULT(MAX_VOLTAGE_LIMIT);
  CT_DEFAULT(MIN_VOLTAGE_LIMIT);
  CT_DEFAULT(PWM_LIMIT);
  CT_PUT(VELOCITY_LIMIT, cfg->velocity_limit);
  CT_DEFAULT(MAX_POSITION_LIMIT);
  CT_DEFAULT(MIN_POSITION_LIMIT);
  CT_DEFAULT(STATUS_RETURN_LEVEL);
  /* RAM items set-up writes (the defaults a power-up or Reboot brings back) */
  CT_DEFAULT(VELOCITY_I_GAIN);
  CT_DEFAULT(VELOCITY_P_GAIN);
  CT_DEFAULT(PROFILE_ACCELERATION);
  CT_DEFAULT(PROFILE_VELOCITY);
  CT_DEFAULT(BUS_WATCHDOG);
  CT_DEFAULT(TORQUE_ENABLE);
  CT_PUT(PRESENT_TEMPERATURE, 32);
#undef CT_DEFAULT
#undef CT_PUT
  s->present = true;
}

bool emu_servo_present(int role) {
  return role >= 0 && role < EMU_NUM_SERVOS && emu_w.servo[role].present;
}

bool emu_servo_peek(int role, uint16_t addr, uint16_t len, uint8_t *out) {
  if (role < 0 || role >= EMU_NUM_SERVOS || (uint32_t)addr + len > EMU_CT_SIZE) return false;
  memcpy(out, emu_w.servo[role].ct + addr, len);
  return true;
}

bool emu_servo_poke(int role, uint16_t addr, uint16_t len, const uint8_t *data) {
  if (role < 0 || role >= EMU_NUM_SERVOS || (uint32_t)addr + len > EMU_CT_SIZE) return false;
  memcpy(emu_w.servo[role].ct + addr, data, len);
  return true;
}

/* The firmware addresses a role by its ID at the bus baud: the servo that answers is the
 * one on the bus with that ID and baud, wherever it is mounted (a robot built with two IDs
 * swapped drives the other wheel). Two at one ID answer at once: their status packets
 * collide, as on a real bus, and neither reads (-1, as none). Built right: servo `role`. */
int emu_servo_for(int role) {
  const uint8_t id = emu_w.cfg.dxl_id[role], baud = baud_index(emu_w.cfg.dxl_baud);
  int found = -1;
  for (int j = 0; j < EMU_NUM_SERVOS; j++) {
    const emu_servo_t *s = &emu_w.servo[j];
    if (!s->present || s->ct[XM430_ADDR_ID] != id || s->ct[XM430_ADDR_BAUD_RATE] != baud) continue;
    if (found >= 0) return -1;
    found = j;
  }
  return found;
}

/* A broadcast (a sync read or write): every servo on the bus at its baud receives it,
 * whatever its ID, and that restarts its Bus Watchdog (XM430 e-manual, Bus Watchdog). */
void emu_servos_heard(void) {
  const uint8_t baud = baud_index(emu_w.cfg.dxl_baud);
  for (int j = 0; j < EMU_NUM_SERVOS; j++) {
    emu_servo_t *s = &emu_w.servo[j];
    if (s->present && s->ct[XM430_ADDR_BAUD_RATE] == baud) s->last_rx_us = emu_w.now_us;
  }
}

/* XM430 e-manual, Bus Watchdog (98): with a value of 1..127 (x 20 ms), a servo that receives
 * no instruction packet for that long stops (velocity mode: Goal Velocity 0; position mode:
 * it holds where it is), sets the item to 0xFF (-1, Bus Watchdog Error) and refuses goal
 * writes until 0 is written. */
void emu_servo_bus_watchdog(int role, uint64_t t_us) {
  emu_servo_t *s = &emu_w.servo[role];
  const uint8_t wd = s->ct[XM430_ADDR_BUS_WATCHDOG];
  if (wd == 0u || wd > 127u || !s->present || t_us < s->last_rx_us ||
      t_us - s->last_rx_us <= (uint64_t)wd * 20000u)
    return;
  s->ct[XM430_ADDR_BUS_WATCHDOG] = 0xFFu;
  if (role < 2) emu_ct_set_s32(s, XM430_ADDR_GOAL_VELOCITY, 0);
  else emu_ct_set_s32(s, XM430_ADDR_GOAL_POSITION, emu_ct_get_s32(s, XM430_ADDR_PRESENT_POSITION));
  emu_w.stats.bus_watchdog_trips++;
}

/* Role `role`'s packets are answered: some servo has its ID at the bus baud (emu_servo_for). */
bool emu_servo_hears(int role) { return emu_servo_for(role) >= 0; }

/* XM430 e-manual, Control Table: a power-up (a brownout) or a Reboot instruction brings the
 * RAM area (64 and above) back to its initial values: torque off, Velocity P/I 100/1920,
 * profiles 0, Bus Watchdog 0, Hardware Error Status cleared; the EEPROM area (below 64)
 * keeps what was written. (The servo's boot time is not modelled: it answers at once.) */
void emu_servo_reboot(int role) {
  emu_world_t *w = &emu_w;
  if (role < 0 || role >= EMU_NUM_SERVOS) return;
  emu_servo_t *s = &w->servo[role];
  uint8_t eeprom[XM430_EEPROM_END];
  memcpy(eeprom, s->ct, sizeof eeprom);
  const bool present = s->present;
  emu_servo_reset(s, w->cfg.dxl_id[role], role < 2, &w->cfg);
  memcpy(s->ct, eeprom, sizeof eeprom);
  s->present = present;
  /* the goal position starts at the present one (as hil/dxl_servo.py's reboot) */
  emu_ct_set_s32(s, XM430_ADDR_GOAL_POSITION, emu_ct_get_s32(s, XM430_ADDR_PRESENT_POSITION));
  w->stats.servo_reboots++;
}
