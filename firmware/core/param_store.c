/* balbot persistent parameters (layout: param_store.h). */
#include "param_store.h"

#include <string.h>

#include "balbot.h"
#include "balbot_config.h"
#include "balbot_proto.h"
#include "hal.h"

#define TABLE_BYTES (BALBOT_PARAM_STORE_HEADER + 4u * BALBOT_PARAM_COUNT + 2u)

static balbot_param_store_t S;
static bool loading; /* balbot_param_set during load/reset: not a user change */

static void put16(uint8_t *b, uint16_t v) {
  b[0] = (uint8_t)v;
  b[1] = (uint8_t)(v >> 8);
}
static void put32(uint8_t *b, uint32_t v) {
  put16(b, (uint16_t)v);
  put16(b + 2, (uint16_t)(v >> 16));
}
static uint16_t get16(const uint8_t *b) { return (uint16_t)(b[0] | (b[1] << 8)); }
static uint32_t get32(const uint8_t *b) { return get16(b) | ((uint32_t)get16(b + 2) << 16); }

static uint16_t crc(const uint8_t *b, size_t n) {
  uint16_t c = 0xFFFFu; /* CRC-16/CCITT-FALSE, as the frames */
  for (size_t i = 0; i < n; ++i) c = balbot_crc16_update(c, b[i]);
  return c;
}

static void header(uint8_t *b) {
  put32(b, BALBOT_PARAM_STORE_MAGIC);
  put16(b + 4, BALBOT_PARAM_STORE_LAYOUT);
  put16(b + 6, (uint16_t)BALBOT_PARAM_COUNT);
  put32(b + 8, BALBOT_PROTO_SPEC_HASH);
  memcpy(b + 12, BALBOT_ROBOT_DIGEST, 16); /* 16 hex digits */
}

static void defaults(void) {
  loading = true; /* two passes: r1/r2 are checked against each other */
  for (int pass = 0; pass < 2; ++pass)
    for (uint16_t i = 0; i < BALBOT_PARAM_COUNT; ++i)
      (void)balbot_param_set(i, balbot_param_defs[i].value);
  loading = false;
  S.source = BALBOT_PROTO_PARAM_SOURCE_DEFAULTS;
  S.modified = false;
}

/* Which state the table bytes b hold; on ok, the values are in vals. */
static uint8_t table_state(const uint8_t *b, float *vals) {
  if (get32(b) != BALBOT_PARAM_STORE_MAGIC) {
    /* No table was ever stored when the magic's four bytes read alike: erased (0xFF),
     * zeroed, or never written on the OpenCR, whose drv_eeprom_read_byte then returns its
     * uninitialised stack variable, the same stale byte for every such cell. Anything
     * else is a damaged table. */
    const bool blank = b[1] == b[0] && b[2] == b[0] && b[3] == b[0];
    return blank ? BALBOT_PROTO_PARAM_STORE_STATE_EMPTY : BALBOT_PROTO_PARAM_STORE_STATE_BAD_CRC;
  }
  const size_t body = BALBOT_PARAM_STORE_HEADER + 4u * BALBOT_PARAM_COUNT;
  uint8_t want[BALBOT_PARAM_STORE_HEADER];
  header(want);
  if (memcmp(b, want, sizeof want) != 0) return BALBOT_PROTO_PARAM_STORE_STATE_BAD_LAYOUT;
  if (get16(b + body) != crc(b, body)) return BALBOT_PROTO_PARAM_STORE_STATE_BAD_CRC;
  for (size_t i = 0; i < BALBOT_PARAM_COUNT; ++i) {
    const uint32_t u = get32(b + BALBOT_PARAM_STORE_HEADER + 4u * i);
    memcpy(&vals[i], &u, sizeof u);
  }
  return BALBOT_PROTO_PARAM_STORE_STATE_OK;
}

/* Which state the storage holds; on ok, the values are in vals. */
static uint8_t read_table(float *vals) {
  uint8_t b[TABLE_BYTES];
  if (hal_nv_size() < TABLE_BYTES) return BALBOT_PROTO_PARAM_STORE_STATE_NO_STORAGE;
  if (!hal_nv_read(0, b, sizeof b)) return BALBOT_PROTO_PARAM_STORE_STATE_NO_STORAGE;
  return table_state(b, vals);
}

/* hal_nv_write writes every byte it is given (flash wear: one page entry each). Over a
 * valid stored table only the bytes that differ need writing, and the CRC (so that every
 * commit exercises the write: a dead EEPROM is reported even for an unchanged table); over
 * anything else every byte is written: a never-written cell may read (stale) as the very
 * value wanted, and skipping it would leave it unwritten, reading something else after the
 * next boot. */
static bool write_table(const uint8_t *b, size_t n) {
  uint8_t old[TABLE_BYTES];
  float vals[BALBOT_PARAM_COUNT];
  if (!hal_nv_read(0, old, n) || table_state(old, vals) != BALBOT_PROTO_PARAM_STORE_STATE_OK)
    return hal_nv_write(0, b, n);
  old[n - 2u] = (uint8_t)~b[n - 2u];
  old[n - 1u] = (uint8_t)~b[n - 1u];
  size_t i = 0;
  while (i < n) {
    if (old[i] == b[i]) {
      i++;
      continue;
    }
    size_t j = i;
    while (j < n && old[j] != b[j]) j++;
    if (!hal_nv_write(i, b + i, j - i)) return false;
    i = j;
  }
  return true;
}

void balbot_param_store_load(void) {
  float vals[BALBOT_PARAM_COUNT];
  S.bytes = (uint16_t)TABLE_BYTES;
  S.state = read_table(vals);
  S.source = BALBOT_PROTO_PARAM_SOURCE_DEFAULTS;
  S.modified = false;
  if (S.state != BALBOT_PROTO_PARAM_STORE_STATE_OK) return;
  /* all or nothing: a table with one refused value is not half applied. r1/r2 are checked
   * together (balbot_param_refusal looks at the other one), so apply in two passes. */
  loading = true;
  bool ok = true;
  for (int pass = 0; pass < 2; ++pass)
    for (uint16_t i = 0; i < BALBOT_PARAM_COUNT; ++i)
      if (!balbot_param_set(i, vals[i]) && pass == 1) ok = false;
  loading = false;
  if (!ok) {
    defaults();
    S.state = BALBOT_PROTO_PARAM_STORE_STATE_BAD_VALUE;
    return;
  }
  S.source = BALBOT_PROTO_PARAM_SOURCE_STORED;
}

bool balbot_param_store_commit(void) {
  uint8_t b[TABLE_BYTES];
  S.bytes = (uint16_t)TABLE_BYTES;
  if (hal_nv_size() < TABLE_BYTES) {
    S.state = BALBOT_PROTO_PARAM_STORE_STATE_NO_STORAGE;
    return false;
  }
  header(b);
  for (uint16_t i = 0; i < BALBOT_PARAM_COUNT; ++i) {
    float v = 0.0f;
    (void)balbot_param_get(i, &v);
    uint32_t u;
    memcpy(&u, &v, sizeof u);
    put32(b + BALBOT_PARAM_STORE_HEADER + 4u * i, u);
  }
  const size_t body = sizeof b - 2u;
  put16(b + body, crc(b, body));
  uint8_t back[TABLE_BYTES];
  if (!write_table(b, sizeof b) || !hal_nv_read(0, back, sizeof back) ||
      memcmp(b, back, sizeof b) != 0) {
    S.state = BALBOT_PROTO_PARAM_STORE_STATE_WRITE_FAILED;
    return false;
  }
  S.state = BALBOT_PROTO_PARAM_STORE_STATE_OK;
  S.source = BALBOT_PROTO_PARAM_SOURCE_STORED;
  S.modified = false;
  return true;
}

bool balbot_param_store_reset(bool commit) {
  defaults();
  if (!commit) return true;
  const bool ok = balbot_param_store_commit();
  S.source = BALBOT_PROTO_PARAM_SOURCE_DEFAULTS; /* stored now, but they are the defaults */
  return ok;
}

void balbot_param_store_touch(void) {
  if (!loading) S.modified = true;
}

const balbot_param_store_t *balbot_param_store(void) { return &S; }
