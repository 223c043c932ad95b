/* A robot built wrong on purpose (`balbot emulate --build-error`), and the tester's hands
 * on a bring-up stand (`emulate-ctl place --stand`, bringup --truth): kept apart from the
 * run-time faults (emu_faults.c), which happen to a robot built right. The servo tables'
 * part (IDs, bauds, models) is written through emu_servo_poke by hil/world.py. */
#include <string.h>

#include "balbot_config.h"
#include "emu_internal.h"

/* v_board from v_body for the board's orientation (codegen/orientation.py: body axis i =
 * sign[i] * board axis axis[i]). */
void emu_board_from_body(const double body[3], double board[3]) {
  const balbot_orientation_t *o = &balbot_orientations[emu_w.board_orient];
  for (int i = 0; i < 3; i++) board[o->axis[i]] = (double)o->sign[i] * body[i];
}

int emu_build_error(int kind, double a, double b) {
  emu_world_t *w = &emu_w;
  const int role = (int)a;
  switch (kind) {
    case EMU_B_SERVO_REVERSED: /* the servo's horn faces the other way: its turns are -1x */
      if (role < 0 || role >= EMU_NUM_SERVOS) return -1;
      w->mount_sign[role] = -w->mount_sign[role];
      return 0;
    case EMU_B_SERVO_OFFSET: /* the horn a spline off: the table reads b ticks more */
      if (role < 0 || role >= EMU_NUM_SERVOS) return -1;
      w->mount_ofs[role] += b;
      return 0;
    case EMU_B_BOARD_ORIENT:
      if (role < 0 || role >= (int)BALBOT_ORIENTATION_COUNT) return -1;
      w->board_orient = role;
      return 0;
    default:
      return -1;
  }
}

int emu_hold(int idx, double value, uint64_t until_us) {
  emu_world_t *w = &emu_w;
  if (idx < 0 || idx >= w->nx) return -1;
  for (int i = 0; i < w->n_hold; i++)
    if (w->hold[i].idx == idx) {
      w->hold[i].value = value;
      w->hold[i].until_us = until_us;
      return 0;
    }
  if (w->n_hold == EMU_HOLD_CAP) return -1;
  w->hold[w->n_hold].idx = idx;
  w->hold[w->n_hold].value = value;
  w->hold[w->n_hold].until_us = until_us;
  w->n_hold++;
  return 0;
}

void emu_hold_release(void) { emu_w.n_hold = 0; }

void emu_apply_holds(void) {
  emu_world_t *w = &emu_w;
  int kept = 0;
  for (int i = 0; i < w->n_hold; i++) {
    if (w->t_x >= w->hold[i].until_us) continue; /* let go */
    w->x[w->hold[i].idx] = w->hold[i].value;
    w->hold[kept++] = w->hold[i];
  }
  w->n_hold = kept;
}

int emu_plant_param_set(int i, double value) {
  if (i < 0 || i >= emu_plant_np) return -1;
  emu_w.p[i] = value;
  return 0;
}

double emu_plant_param_get(int i) { return i >= 0 && i < emu_plant_np ? emu_w.p[i] : 0.0; }

void emu_state(double *x) { memcpy(x, emu_w.x, sizeof(double) * (size_t)emu_w.nx); }
