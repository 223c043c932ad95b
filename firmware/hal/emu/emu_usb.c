/* The USB CDC link between the host and the firmware: the board's receive and transmit
 * buffers and the bytes on the host side (byte FIFOs), the host's bytes in through the
 * link faults (silence, drops, garbling), the device's IN endpoint draining the transmit
 * buffer once per plant step, and the host's bytes out. */
#include "emu_internal.h"

#include <string.h>

/* Byte FIFOs (ring buffers: at most two copies per call, the bytes every USB frame
 * and host read move were a per-byte division before) */
size_t emu_fifo_push(emu_fifo_t *f, const uint8_t *b, size_t n) {
  const size_t k = n < f->cap - f->len ? n : f->cap - f->len;
  const size_t tail = (f->head + f->len) % f->cap;
  const size_t first = k < f->cap - tail ? k : f->cap - tail;
  if (k == 0) return 0;
  memcpy(f->buf + tail, b, first);
  memcpy(f->buf, b + first, k - first);
  f->len += k;
  return k;
}

size_t emu_fifo_pop(emu_fifo_t *f, uint8_t *b, size_t n) {
  const size_t k = n < f->len ? n : f->len;
  const size_t first = k < f->cap - f->head ? k : f->cap - f->head;
  if (k == 0) return 0;
  memcpy(b, f->buf + f->head, first);
  memcpy(b + first, f->buf, k - first);
  f->head = (f->head + k) % f->cap;
  f->len -= k;
  return k;
}

/* One plant step of the IN endpoint (plant_step calls it after the IMU). */
void emu_usb_step(void) {
  emu_world_t *w = &emu_w;
  /* the device's IN endpoint moves this many bytes per millisecond to the host */
  uint8_t tmp[512];
  uint32_t budget = (uint32_t)((uint64_t)w->cfg.usb_bytes_per_ms * w->cfg.plant_dt_us / 1000u);
  while (budget > 0 && w->tx.len > 0) {
    size_t n = emu_fifo_pop(&w->tx, tmp, budget < sizeof tmp ? budget : sizeof tmp);
    size_t k = emu_fifo_push(&w->wire, tmp, n);
    w->stats.host_tx_overflow += n - k;
    w->stats.host_tx_bytes += k;
    budget -= (uint32_t)n;
  }
}

size_t emu_host_rx(const uint8_t *buf, size_t len) {
  emu_world_t *w = &emu_w;
  size_t accepted = 0;
  for (size_t i = 0; i < len; i++) {
    uint8_t b = buf[i];
    if (w->link_silent) {
      w->stats.host_rx_dropped++;
      continue;
    }
    if (w->link_drop_p > 0 && emu_rng_uniform(&w->rng_link) <= w->link_drop_p) {
      w->stats.host_rx_dropped++;
      continue;
    }
    if (w->link_garble_p > 0 && emu_rng_uniform(&w->rng_link) <= w->link_garble_p) {
      b ^= (uint8_t)(1u << (emu_rng_next(&w->rng_link) & 7u));
      w->stats.host_rx_garbled++;
    }
    if (emu_fifo_push(&w->rx, &b, 1) == 1) {
      accepted++;
      w->stats.host_rx_bytes++;
    } else {
      w->stats.host_rx_overflow++; /* the CDC receive buffer is full: the byte is lost */
    }
  }
  if (accepted) {
    w->stats.last_rx_us = w->now_us;
    if (!w->rx_mark) {
      w->rx_mark = true;
      w->rx_mark_us = w->now_us;
    }
  }
  return accepted;
}

size_t emu_host_tx(uint8_t *buf, size_t max) { return emu_fifo_pop(&emu_w.wire, buf, max); }

size_t emu_host_exchanges(size_t n, const uint64_t *t_us, const uint8_t *rx,
                          const uint32_t *rx_off, uint8_t *tx, size_t tx_max, uint32_t *tx_marks,
                          uint64_t *now_us) {
  size_t used = 0;
  for (size_t i = 0; i < n; i++) {
    emu_host_rx(rx + rx_off[i], rx_off[i + 1] - rx_off[i]);
    now_us[i] = emu_run_until(t_us[i]);
    used += emu_host_tx(tx + used, tx_max - used);
    tx_marks[i] = (uint32_t)used;
  }
  return used;
}
