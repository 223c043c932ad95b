/* The emulator's random numbers: xoshiro256**, seeded by splitmix64; one stream per concern
 * (IMU noise, gyro walk, link faults) so that a link fault never shifts the IMU noise
 * sequence. */
#include "emu_internal.h"

#include <math.h>

static uint64_t splitmix64(uint64_t *s) {
  uint64_t z = (*s += 0x9E3779B97F4A7C15ull);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

void emu_rng_seed(emu_rng_t *r, uint64_t seed) {
  for (int i = 0; i < 4; i++) r->s[i] = splitmix64(&seed);
}

static inline uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

uint64_t emu_rng_next(emu_rng_t *r) {
  uint64_t *s = r->s;
  const uint64_t out = rotl(s[1] * 5, 7) * 9, t = s[1] << 17;
  s[2] ^= s[0];
  s[3] ^= s[1];
  s[1] ^= s[2];
  s[0] ^= s[3];
  s[2] ^= t;
  s[3] = rotl(s[3], 45);
  return out;
}

double emu_rng_uniform(emu_rng_t *r) { /* (0, 1] */
  return ((double)(emu_rng_next(r) >> 11) + 1.0) * (1.0 / 9007199254740992.0);
}

double emu_rng_normal(emu_rng_t *r) { /* Box-Muller, one value per call (simple, exact) */
  const double u1 = emu_rng_uniform(r), u2 = emu_rng_uniform(r);
  return sqrt(-2.0 * log(u1)) * cos(6.283185307179586 * u2);
}
