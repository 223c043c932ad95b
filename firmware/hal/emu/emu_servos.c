/* The four XM430-W350 control tables the firmware's bus talks to (the subset of the layout
 * the firmware and tools use): power-on defaults, who hears the bus, and the bridge that
 * lets hil/dxl_bus.py serve the same tables to the host's tools (peek/poke). */
#include "emu_internal.h"

#include <string.h>

/* Baud Rate (8) index of a bit rate; 0xFF if the servo has none. */
static uint8_t baud_index(uint32_t baud) {
  static const uint32_t rates[8] = {9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000,
                                    4500000};
  for (uint8_t i = 0; i < 8; i++)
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
  emu_ct_put(t, CT_MODEL_NUMBER, 1020, 2); /* XM430-W350 */
  emu_ct_put(t, CT_FIRMWARE_VERSION, 46, 1);
  emu_ct_put(t, CT_ID, id, 1);
  emu_ct_put(t, CT_BAUD_RATE, baud_index(cfg->dxl_baud), 1);
  emu_ct_put(t, CT_RETURN_DELAY, cfg->return_delay, 1);
  emu_ct_put(t, CT_OPERATING_MODE, wheel ? 1 : 3, 1); /* velocity / position */
  emu_ct_put(t, CT_TEMPERATURE_LIMIT, 80, 1);
  emu_ct_put(t, CT_MAX_VOLTAGE, 160, 2);
  emu_ct_put(t, CT_MIN_VOLTAGE, 95, 2);
  emu_ct_put(t, CT_PWM_LIMIT, 885, 2);
  emu_ct_put(t, CT_VELOCITY_LIMIT, (uint32_t)cfg->velocity_limit, 4);
  emu_ct_put(t, CT_MAX_POSITION, 4095, 4);
  emu_ct_put(t, CT_MIN_POSITION, 0, 4);
  emu_ct_put(t, CT_STATUS_RETURN_LEVEL, 2, 1);
  emu_ct_put(t, CT_PRESENT_TEMPERATURE, 32, 1);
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
    if (!s->present || s->ct[CT_ID] != id || s->ct[CT_BAUD_RATE] != baud) continue;
    if (found >= 0) return -1;
    found = j;
  }
  return found;
}
