/* Emulator configuration for the C-only drivers (sanitizer self-test, fuzzer), from the
 * generated firmware config so the IDs / baud / rates are robot.toml's. hil/world.py builds
 * the same struct from robot.toml for the Python-driven emulator. */
#ifndef BALBOT_EMU_CONFIG_DEFAULT_H
#define BALBOT_EMU_CONFIG_DEFAULT_H

#include "balbot_config.h"
#include "balbot_proto.h"
#include "emu.h"
#include "emu_plant.h"

static inline emu_config_t emu_config_default(uint64_t seed) {
  emu_config_t c = {0};
  c.seed = seed;
  c.plant_dt_us = emu_plant_dt_us;
  c.poll_us = 50;
  c.actuation_latency_us = emu_plant_latency_us;
  c.dxl_baud = BALBOT_DXL_BAUD;
  c.bus_timeout_us = 1000;
  c.dxl_id[0] = BALBOT_DXL_ID_WHEEL_L;
  c.dxl_id[1] = BALBOT_DXL_ID_WHEEL_R;
  c.dxl_id[2] = BALBOT_DXL_ID_KNEE_L;
  c.dxl_id[3] = BALBOT_DXL_ID_KNEE_R;
  c.return_delay = BALBOT_DXL_RETURN_DELAY;
  c.velocity_limit = BALBOT_WHEEL_GOAL_LIMIT;
  c.battery_v = 12.0;
  c.usb_bytes_per_ms = BALBOT_PROTO_USB_TX_BUFFER; /* protocol.toml: drained once per 1 ms */
  c.record_every_us = 1000;
  c.pitch_index = emu_plant_pitch_index;
  c.pitch_rate_index = emu_plant_pitch_rate_index;
  c.ground_pitch_rad = emu_plant_ground_pitch_rad;
  return c;
}

#endif /* BALBOT_EMU_CONFIG_DEFAULT_H */
