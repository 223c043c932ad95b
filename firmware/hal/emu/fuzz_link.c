/* libFuzzer target: the firmware's host-link input path.
 *  1. the generated frame parser alone (fresh state per input: reproducible findings);
 *  2. the same bytes through the whole firmware on the emulated OpenCR: USB RX -> link poll
 *     -> parser -> message handlers -> control step -> telemetry, for 20 ms of robot time
 *     (state carries over between inputs, as on a robot that never reboots).
 * Built by hil/build.py (kind="fuzz") with -fsanitize=fuzzer,address,undefined. */
#include <stddef.h>
#include <stdint.h>

#include "balbot_proto.h"
#include "emu.h"
#include "emu_config_default.h"
#include "emu_plant.h"

static volatile uint8_t touched;

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
  static int booted;
  static uint8_t sink[1 << 16];
  balbot_parser_t p;
  balbot_parser_init(&p);
  for (size_t i = 0; i < size; i++) {
    const balbot_frame_t *f = balbot_parser_feed(&p, data[i]);
    uint8_t len, extra;
    if (!f) continue;
    /* a frame the parser accepts has a known id and exactly that message's length */
    if (!balbot_msg_info(f->msg_id, &len, &extra) || len != f->len) __builtin_trap();
    for (uint8_t k = 0; k < f->len; k++) touched ^= f->payload[k]; /* ASan checks bounds */
  }
  (void)balbot_parser_dropped(&p);

  if (!booted) {
    emu_config_t cfg = emu_config_default(1);
    if (emu_init(&cfg, emu_plant_x0) != 0) __builtin_trap();
    emu_boot();
    emu_run_until(50000);
    booted = 1;
  }
  emu_host_rx(data, size);
  emu_run_until(emu_time_us() + 20000);
  while (emu_host_tx(sink, sizeof sink) > 0) {
  }
  emu_record_t rec;
  while (emu_records(&rec, 1) > 0) {
  }
  return 0;
}
