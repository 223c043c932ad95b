/* Sanitizer driver: the emulated OpenCR without Python, built with ASan + UBSan. Replays a
 * host byte script (what the host sends and at which robot time), applies faults, runs the
 * firmware against the plant and writes everything the firmware sent to a file.
 *
 *   emu_selftest SCRIPT TX_OUT SECONDS SEED [KIND,T_US,A,B ...]
 *
 * SCRIPT: records of (u64 t_us, u32 len, len bytes), little endian, in time order.
 * Prints one JSON line: final truth, the largest |pitch| seen, world counters. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "emu.h"
#include "emu_config_default.h"
#include "emu_plant.h"

static uint64_t get_le(const uint8_t *b, int n) {
  uint64_t v = 0;
  for (int i = 0; i < n; i++) v |= (uint64_t)b[i] << (8 * i);
  return v;
}

int main(int argc, char **argv) {
  if (argc < 5) {
    fprintf(stderr, "usage: %s SCRIPT TX_OUT SECONDS SEED [KIND,T_US,A,B ...]\n", argv[0]);
    return 2;
  }
  FILE *fs = fopen(argv[1], "rb");
  FILE *ft = fopen(argv[2], "wb");
  if (!fs || !ft) {
    perror("open");
    return 2;
  }
  const uint64_t end_us = (uint64_t)(atof(argv[3]) * 1e6);
  emu_config_t cfg = emu_config_default(strtoull(argv[4], NULL, 10));
  if (emu_init(&cfg, emu_plant_x0) != 0) return 3;
  for (int i = 5; i < argc; i++) {
    int kind;
    unsigned long long t;
    double a, b;
    if (sscanf(argv[i], "%d,%llu,%lf,%lf", &kind, &t, &a, &b) != 4 || emu_fault(t, kind, a, b)) {
      fprintf(stderr, "bad fault %s\n", argv[i]);
      return 2;
    }
  }
  emu_boot();
  static uint8_t buf[1 << 16];
  double max_pitch = 0.0;
  uint8_t hdr[12];
  bool have = fread(hdr, 1, sizeof hdr, fs) == sizeof hdr;
  while (emu_time_us() < end_us) {
    const uint64_t next = have ? get_le(hdr, 8) : end_us;
    const uint64_t stop = next < end_us ? next : end_us;
    while (emu_time_us() < stop) { /* 1 ms chunks, draining the link as the host would */
      const uint64_t t = emu_time_us() + 1000 < stop ? emu_time_us() + 1000 : stop;
      emu_run_until(t);
      size_t n;
      while ((n = emu_host_tx(buf, sizeof buf)) > 0) fwrite(buf, 1, n, ft);
      emu_record_t rec;
      size_t got;
      while ((got = emu_records(&rec, 1)) > 0)
        if (fabs(rec.truth[3]) > max_pitch) max_pitch = fabs(rec.truth[3]);
    }
    if (have && next <= emu_time_us()) {
      const size_t len = (size_t)get_le(hdr + 8, 4);
      if (len > sizeof buf || fread(buf, 1, len, fs) != len) {
        fprintf(stderr, "truncated script\n");
        return 2;
      }
      emu_host_rx(buf, len);
      have = fread(hdr, 1, sizeof hdr, fs) == sizeof hdr;
    }
  }
  emu_record_t r;
  emu_snapshot(&r);
  emu_stats_t s;
  emu_stats(&s);
  printf("{\"t_us\": %llu, \"truth\": [", (unsigned long long)r.t_us);
  for (int i = 0; i < EMU_TRUTH_N; i++) printf("%s%.9g", i ? ", " : "", r.truth[i]);
  printf("], \"max_abs_pitch\": %.9g, \"polls\": %llu, \"plant_steps\": %llu, "
         "\"host_rx_bytes\": %llu, \"host_tx_bytes\": %llu, \"bus_timeouts\": %llu}\n",
         max_pitch, (unsigned long long)s.polls, (unsigned long long)s.plant_steps,
         (unsigned long long)s.host_rx_bytes, (unsigned long long)s.host_tx_bytes,
         (unsigned long long)s.bus_timeouts);
  fclose(fs);
  fclose(ft);
  return 0;
}
