/* Driver of tests/firmware/test_telemetry_generated.py: a core generated with one extra
 * telemetry value (`tilt_deg`, added only to TELEMETRY, control_step and the spec) boots on
 * the fake HAL pitched 3 deg; prints the status member and every byte the robot sent. */
#include <stdio.h>

#include "balbot.h"
#include "fake_hal.h"

int main(void) {
  fake_reset();
  fake_set_pitch_deg(3.0f);
  balbot_init();
  for (int i = 0; i < 1000; ++i) { /* 1 s, polled every 1 ms */
    balbot_poll();
    fake.now_us += 1000u;
  }
  printf("status %.9g %.9g\n", (double)balbot_status()->tilt_deg, (double)balbot_status()->pitch);
  printf("tx ");
  for (size_t i = 0; i < fake.tx_len; ++i) printf("%02x", fake.tx[i]);
  printf("\n");
  return 0;
}
