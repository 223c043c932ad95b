"""Deliberate bugs ("mutations") that the suite must catch, and a check that it does.

    python -m tests.mutations             # baseline, then every mutation; exit 1 if one survives
    python -m tests.mutations --list
    python -m tests.mutations --only push-sign --no-baseline

Each mutation is applied to a temporary copy of the checkout (tracked and untracked,
non-ignored files; nothing here is touched), whose packages are imported in place of the
editable install (links in the copy's balbot/ folder); then the tests it names run there. A
mutation is *killed* when at least one of them fails, *survives* when all pass. The baseline
run (the same tests on the unmutated copy) must pass, or a kill would mean nothing.

By hand: make the listed replacement in the file, run the listed tests, see them fail.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutation:
    name: str
    file: str            # relative to the checkout
    original: str        # must occur exactly once
    mutated: str
    tests: tuple[str, ...]
    why: str


HIL = "tests/hil/test_oracles.py"
BRINGUP = "tests/hil/test_bringup.py::test_bringup_finds_and_fixes_then_the_circle_is_tracked"
MUTATIONS: list[Mutation] = [
    Mutation("velocity-unit-x2", "codegen/units.py",
             'robot["velocity_unit_rpm"] * 2 * math.pi / 60',
             'robot["velocity_unit_rpm"] * 4 * math.pi / 60',
             ("tests/controllers/test_units.py",
              "tests/controllers/test_blocks.py::test_measure_converts_opencr_units_to_the_robot_frame",
              f"{HIL}::test_wheel_speed_registers_follow_the_xm430_velocity_unit"),
             "controller and plant share Units: only the e-manual's 0.229 rev/min catches it"),
    Mutation("watchdog-off-in-onboard", "firmware/core/safety.c",
             "mode == BALBOT_MODE_TRACK ||\n                      "
             "mode == BALBOT_MODE_ONBOARD;",
             "mode == BALBOT_MODE_TRACK;",
             (f"{HIL}::test_a_silent_host_stops_every_driving_mode_after_host_timeout_ms",),
             "docs/design.md: the watchdog applies in every driving mode, onboard included"),
    Mutation("watchdog-off-in-track", "firmware/core/safety.c",
             "mode == BALBOT_MODE_TELEOP || mode == BALBOT_MODE_TRACK ||",
             "mode == BALBOT_MODE_TELEOP ||",
             (f"{HIL}::test_a_silent_host_stops_every_driving_mode_after_host_timeout_ms",),
             "the same, mode track"),
    Mutation("push-sign", "hil/plant/__init__.py",
             "model.qdd(q, qd, tau, d[2] + slope_push, L, f_contact)",
             "model.qdd(q, qd, tau, -d[2] + slope_push, L, f_contact)",
             (f"{HIL}::test_a_push_along_the_heading_moves_and_tilts_the_robot_that_way",),
             "a push along +x (heading) must tip the body forward and move it +x"),
    Mutation("j-common-without-torque-split", "codegen/model.py",
             "return 1.0 / (2.0 * (self.B2 / R - self.B4))",
             "return 1.0 / (self.B2 / R - self.B4)",
             ("tests/controllers/test_blocks.py::"
              "test_torque_to_speed_integrates_each_mode_with_its_own_inertia",),
             "hand-computed J_common = 0.00654446 kg m^2 from Table 1"),
    Mutation("knee-ticks-sign", "codegen/units.py",
             "return self.knee_zero + (angle - self.knee_nominal) / self.tick",
             "return self.knee_zero - (angle - self.knee_nominal) / self.tick",
             ("tests/controllers/test_units.py",
              "tests/controllers/test_blocks.py::"
              "test_knee_levelling_shortens_the_high_side_and_respects_the_geometry"),
             "hand-computed 2144 ticks for a 1 cm higher stance"),
    Mutation("yaw-smc-switching-sign", "codegen/controllers.py",
             "c_y = (ry[1] - g_y[0] * sat(s_eta / g_y[2])",
             "c_y = (ry[1] + g_y[0] * sat(s_eta / g_y[2])",
             ("tests/controllers/test_blocks.py::"
              "test_yaw_smc_with_both_gains_on_decays_at_the_rate_of_eq_26",),
             "with K_eta2 on, the decay rate of eq. 26 (16/s, 14/s when flipped)"),
    Mutation("param-min-exclusive", "firmware/core/balbot.c",
             "value >= d->min && value <= d->max",
             "value > d->min && value <= d->max",
             ("tests/hil/test_param_bounds.py",),
             "every bound is inclusive: a parameter at its min is accepted"),
    Mutation("param-max-exclusive", "firmware/core/balbot.c",
             "value >= d->min && value <= d->max",
             "value >= d->min && value < d->max",
             ("tests/hil/test_param_bounds.py",),
             "every bound is inclusive: a parameter at its max is accepted"),
    Mutation("ram-hog", "codegen/robot.toml",
             "track_queue_points = { value = 16,",
             "track_queue_points = { value = 4096,",
             ("tests/firmware/test_target.py::test_the_sketch_fits_the_opencr_and_its_budget",),
             "a 4096-point queue (~130 KB) fits 320 KB but not balbot's RAM budget"),
    Mutation("gyro-walk-dt", "firmware/hal/emu/emu_imu.c",
             "w->gyro_walk[i] += sqrt(dt) * emu_rng_normal",
             "w->gyro_walk[i] += dt * emu_rng_normal",
             ("tests/hil/test_gyro_walk.py",),
             "a Wiener process steps by sqrt(dt): with dt its variance after T is T dt, not T"),
    Mutation("calibration-not-applied", "hil/sweep/calibration.py",
             "out.append(replace(j, params={**j.params, **geo}))",
             "out.append(replace(j, params=dict(j.params)))",
             ("tests/sweep/test_calibration.py",),
             "the runs must drive the robot's calibrated geometry, not the nominal one"),
    Mutation("mcap-never-flushed", "host/recording.py",
             "elif now - self._flushed_t >= FLUSH_S:",
             "elif False:",
             ("tests/hil/test_crash_safe_recording.py",),
             "issue 17: without the periodic chunk flush a kill -9 leaves an unreadable MCAP"),
    Mutation("csv-not-line-flushed", "host/telemetry_io.py",
             "flush_every: int = 1) -> None:",
             "flush_every: int = 500) -> None:",
             ("tests/host/test_recording.py::test_csv_rows_are_on_disk_before_the_recorder_is_closed",
              "tests/hil/test_crash_safe_recording.py"),
             "issue 17: a CSV flushed every 500 rows loses up to 10 s to a kill -9"),
    Mutation("telemetry-summary-own-count", "cli/commands/telemetry.py",
             "                    frames = recorder.frames\n",
             "",
             ("tests/host/test_recording.py::test_the_telemetry_summary_counts_the_rows_of_its_recording",),
             "issue 17: the summary must count the rows the recording holds"),
    Mutation("xm430-bus-watchdog-address", "codegen/xm430.toml",
             "bus_watchdog           = { addr = 98,",
             "bus_watchdog           = { addr = 99,",
             ("tests/codegen/test_xm430.py",),
             "issue 22: the control table is written once; the e-manual's addresses check it"),
    Mutation("fault-table-servo-id-not-role", "hil/world.py",
             "return float(_role_of(robot, float(vals[key])))",
             "return float(vals[key])",
             ("tests/hil/test_fault_table.py", "tests/hil/test_fault_spec.py"),
             "issue 22: the table's role:key maps a servo ID to the C world's role 0..3"),
    Mutation("safety-fourth-miss-tolerated", "firmware/core/safety.c",
             "s->motor_misses[i] > BALBOT_SAFETY_MOTOR_MISSES_TOLERATED",
             "s->motor_misses[i] > BALBOT_SAFETY_MOTOR_MISSES_TOLERATED + 1u",
             ("tests/firmware/test_safety.py::test_safety["
              "three_missed_reads_in_a_row_are_tolerated_the_fourth_is_a_fault]",
              "tests/hil/test_emulator_safety.py::"
              "test_a_missing_servo_makes_a_safe_stop_with_the_fault_flag"),
             "issue 22: a silent servo must stop the wheels after the tolerated misses"),
    Mutation("safety-knee-miss-skips-the-step", "firmware/core/safety.c",
             "if (i < 2) wheel_missed = true;",
             "wheel_missed = true;",
             ("tests/firmware/test_safety.py::test_safety["
              "three_missed_reads_in_a_row_are_tolerated_the_fourth_is_a_fault]",),
             "issue 22: a knee's lost status packet must not blind the balance step"),
    Mutation("safety-imu-latch-in-idle-only", "firmware/core/safety.c",
             "if (!imu_ok && mode != BALBOT_MODE_IDLE) s->imu_latched = true;",
             "if (!imu_ok && mode == BALBOT_MODE_IDLE) s->imu_latched = true;",
             ("tests/firmware/test_safety.py::test_safety["
              "an_imu_failure_latches_only_while_driving]",),
             "issue 22: an IMU failure while driving latches until re-armed"),
    Mutation("mode-refusal-transient-by-text", "host/link.py",
             "TRANSIENT_REFUSALS = (P.ModeRefusal.ATTITUDE_SETTLING, "
             "P.ModeRefusal.NO_SENSOR_DATA_YET)",
             "TRANSIENT_REFUSALS = (P.ModeRefusal.NO_SENSOR_DATA_YET,)",
             ("tests/host/test_link.py",),
             "issue 22: attitude settling is a transient refusal the host asks again through"),
    Mutation("nv-empty-only-when-erased", "firmware/core/param_store.c",
             "const bool blank = b[1] == b[0] &&",
             "const bool blank = (b[0] == 0xFFu || b[0] == 0u) && b[1] == b[0] &&",
             ("tests/hil/test_emulator_eeprom_flash.py::"
              "test_a_fresh_board_reads_empty_not_bad_crc",),
             "issue 22: a never-written OpenCR EEPROM reads a stale stack byte, not 0xFF"),
    Mutation("nv-commit-skips-cells-of-an-invalid-table", "firmware/core/param_store.c",
             "if (!hal_nv_read(0, old, n) || table_state(old, vals) != "
             "BALBOT_PROTO_PARAM_STORE_STATE_OK)",
             "if (!hal_nv_read(0, old, n))",
             ("tests/hil/test_emulator_eeprom_flash.py::"
              "test_a_first_commit_writes_every_cell_and_survives_a_reboot",),
             "issue 22: a stale read that matches must not leave a cell unwritten"),
    Mutation("bus-watchdog-never-set", "firmware/core/balbot.c",
             "#define BUS_WATCHDOG_UNITS 5u",
             "#define BUS_WATCHDOG_UNITS 0u",
             ("tests/hil/test_emulator_hang.py",
              "tests/firmware/test_core.py::test_core["
              "the_watchdogs_are_started_refreshed_and_set_on_arming]"),
             "issue 22: a hung board left the wheels at their last goal velocity"),
    Mutation("bus-watchdog-not-rewritten", "firmware/core/balbot.c",
             "(g.bus_dog_stale || now - g.goals_sent_us > BUS_QUIET_US))",
             "(false))",
             ("tests/firmware/test_core.py::test_core["
              "the_watchdogs_are_started_refreshed_and_set_on_arming]",),
             "issue 22: a Bus Watchdog tripped by a quiet bus or a servo fault refuses goals"),
    Mutation("torque-read-back-not-after-arming", "firmware/core/balbot.c",
             "      g.torque_check = TORQUE_VERIFY_STEPS - 2u;\n",
             "",
             ("tests/firmware/test_core.py::test_core["
              "torque_is_read_back_after_arming_and_again_after_no_answer]",),
             "issue 22: a lost torque-on left a wheel limp a whole verify cycle"),
    Mutation("torque-read-back-not-retried", "firmware/core/balbot.c",
             "      g.torque_check = TORQUE_VERIFY_STEPS - 1u; /* no answer",
             "      g.torque_check = 0u; /* no answer",
             ("tests/firmware/test_core.py::test_core["
              "torque_is_read_back_after_arming_and_again_after_no_answer]",),
             "issue 22: a read-back lost on the bus waited a whole verify cycle"),
    Mutation("torque-read-back-after-a-timeout", "firmware/core/balbot.c",
             "TORQUE_VERIFY_STEPS && g.motors.ok_mask == ALL_MOTORS)",
             "TORQUE_VERIFY_STEPS)",
             ("tests/hil/test_emulator_bus_drop.py::"
              "test_the_circle_tracks_within_2_cm_with_2_percent_of_bus_packets_lost",),
             "issue 22: two packet timeouts in one step overran the period"),
    Mutation("knee-miss-uses-stale-wheels", "firmware/core/balbot.c",
             "    if (!((answered >> i) & 1u)) continue;\n",
             "",
             ("tests/firmware/test_core.py::test_core["
              "a_knees_lost_status_runs_the_step_on_its_last_position]",),
             "issue 22: a partial group read's zeros taken as a knee's position"),
    Mutation("servo-setup-verdict-ignored", "firmware/core/balbot.c",
             ".servos_set_up = g.setup.state == BALBOT_PROTO_SERVO_SETUP_OK,",
             ".servos_set_up = true,",
             ("tests/hil/test_emulator_servo_setup.py::"
              "test_a_wrong_servo_at_boot_refuses_to_arm_naming_it",
              "tests/firmware/test_core.py::test_core["
              "a_rebooted_servo_stops_the_robot_until_idle_sets_it_up_again]"),
             "issue 22: a wrong or rebooted servo must refuse arming"),
    Mutation("servo-reboot-not-detected", "firmware/core/balbot.c",
             "      if (lost) servo_rebooted(lost);\n",
             "",
             ("tests/hil/test_emulator_servo_setup.py::"
              "test_a_rebooted_wheel_stops_the_robot_and_it_rearms_only_after_a_new_setup",
              "tests/firmware/test_core.py::test_core["
              "a_rebooted_servo_stops_the_robot_until_idle_sets_it_up_again]"),
             "issue 22: a rebooted servo re-armed on factory gains"),
    Mutation("servo-setup-not-checked-in-idle", "firmware/core/balbot.c",
             "    servo_setup_check();\n",
             "",
             ("tests/hil/test_emulator_servo_setup.py::"
              "test_a_brownout_while_idle_is_found_before_arming",),
             "issue 22: a brownout while limp went unnoticed until after arming"),
    Mutation("servo-setup-not-retried", "firmware/core/balbot.c",
             "  servo_setup_retry();\n",
             "",
             ("tests/hil/test_emulator_servo_setup.py::"
              "test_a_rebooted_wheel_stops_the_robot_and_it_rearms_only_after_a_new_setup",),
             "issue 22: a rebooted servo was never set up again"),
    Mutation("knee-goal-not-from-present", "firmware/core/balbot.c",
             "  if (apply_torque(now, true, true)) {",
             "  if (apply_torque(now, true, true) && false) {",
             ("tests/firmware/test_core.py::test_core["
              "arming_starts_the_knee_goal_from_the_present_position]",),
             "issue 22: a knee that sagged while limp snapped back on arming"),
    Mutation("emu-setup-model-unchecked", "firmware/hal/emu/emu_hal.c",
             "if (emu_ct_get(t, XM430_ADDR_MODEL_NUMBER, 2) != XM430_DEFAULT_MODEL_NUMBER)",
             "if (false)",
             ("tests/hil/test_emulator_servo_setup.py::"
              "test_a_wrong_servo_at_boot_refuses_to_arm_naming_it",),
             "issue 22: a servo of another model passed set-up"),
    Mutation("emu-setup-knee-profiles-not-written", "firmware/hal/emu/emu_hal.c",
             "    *addr = XM430_ADDR_PROFILE_ACCELERATION;\n    emu_ct_put(bytes, 0, "
             "BALBOT_DXL_KNEE_PROFILE_ACCELERATION, 4);",
             "    *addr = XM430_ADDR_PROFILE_ACCELERATION;\n    emu_ct_put(bytes, 0, 0, 4);",
             ("tests/hil/test_emulator_servo_setup.py::"
              "test_boot_sets_every_servo_up_and_verifies_it",),
             "issue 22: knee Profile Acceleration left unlimited"),
    Mutation("servo-error-never-rebooted", "firmware/core/balbot.c",
             "    servo_error_reboot(now);\n",
             "",
             ("tests/firmware/test_core.py::test_core["
              "idle_reboots_a_servo_in_hardware_error_and_sets_it_up_again]",
              "tests/hil/test_emulator_servo_setup.py::"
              "test_an_overload_shutdown_is_cleared_by_an_automatic_reboot_in_idle"),
             "issue 22: an overload alert latched the motor fault until a power cycle"),
    Mutation("iwdg-never-started", "firmware/core/balbot.c",
             "  hal_watchdog_start(IWDG_TIMEOUT_MS);\n",
             "",
             ("tests/hil/test_emulator_hang.py",
              "tests/firmware/test_core.py::test_core["
              "the_watchdogs_are_started_refreshed_and_set_on_arming]"),
             "issue 22: the core's wdg driver was never started: a hang never resets"),
    Mutation("torque-not-verified", "firmware/core/balbot.c",
             "(on & pair) != pair)",
             "(on & pair) != pair && false)",
             ("tests/hil/test_emulator_torque_verify.py",),
             "issue 22: a lost torque-on (sync write, no status) left a wheel limp"),
    Mutation("silent-servo-sdk-timeout", "firmware/core/hal.h",
             "#define HAL_MOTORS_READ_TIMEOUT_MS 2u",
             "#define HAL_MOTORS_READ_TIMEOUT_MS 11u",
             ("tests/hil/test_emulator_silent_servo.py",),
             "issue 22: the SDK's own ~11 ms timeout made a silent servo cost two blind periods"),
    Mutation("fault-nan-accepted", "hil/world.py",
             "if not math.isfinite(float(vals[key])):",
             "if False:",
             ("tests/host/test_bad_input_17.py",),
             "issue 17: a nan push force made the emulator's whole state nan"),
    Mutation("report-written-in-place", "hil/sweep/parts.py",
             "        yield tmp\n        os.replace(tmp, path)\n",
             "        yield path\n",
             ("tests/sweep/test_resume.py::test_an_interrupted_write_leaves_the_previous_file",),
             "issue 17: Ctrl-C while the report is written must leave the previous file whole"),
    Mutation("resume-reruns-finished-runs", "hil/sweep/__init__.py",
             "todo = [i for i in range(len(jobs)) if i not in done]",
             "todo = list(range(len(jobs)))",
             ("tests/sweep/test_resume.py::test_sigint_after_half_the_runs_then_resume_gives_the_uninterrupted_rows",),
             "issue 17: --resume runs only the runs not yet done"),
    Mutation("survival-equal-width-bins", "hil/sweep/report.py",
             "edges = np.unique(np.quantile(x, np.linspace(0.0, 1.0, bins + 1)))",
             "edges = np.linspace(x.min(), x.max(), bins + 1)",
             ("tests/sweep/test_resume.py::test_survival_against_a_parameter_has_no_empty_bin",),
             "issue 17: equal-width bins leave empty ones (gaps) where the draws are sparse"),
    Mutation("tune-bar-says-sweep", "cli/commands/tune.py",
             'progress(args.trials, "trials", label="tune")', 'progress(args.trials, "trials")',
             ("tests/host/test_ux_17.py::test_tune_names_its_bar_tune",),
             "issue 17: tune's progress bar said sweep"),
    Mutation("casadi-filter-any-module", "cli/main.py",
             'module=r"casadi(\\.|$)",', 'module="",',
             ("tests/host/test_ux_17.py::test_casadis_numpy_notice_is_hidden_and_nothing_else",),
             "issue 17: the filter hides casadi's own notice only, not the same text elsewhere"),
    Mutation("runtime-plant-check-numpy-on-dm", "hil/plant/__init__.py",
             "np.ravel(v.full())", "np.ravel(v)",
             ("tests/hil/test_runtime_plant.py::test_the_run_time_plant_check_passes_no_casadi_value_to_numpy",),
             "issue 17: the emulator's plant check called numpy on casadi DMs (the notice)"),
    Mutation("sweep-help-lists-ray", "cli/commands/sweep.py",
             'choices=("local", "dask")', 'choices=("local", "dask", "ray")',
             ("tests/host/test_ux_17.py::test_help_offers_only_the_engines_that_are_built_in",),
             "issue 17: --help must not offer an engine that is not built in"),
    Mutation("balance-smc-feedforward-sign", "codegen/controllers.py",
             "r2 * (f22 - rb[1] + ki * ev)",
             "r2 * (f22 + rb[1] + ki * ev)",
             ("tests/controllers/test_balance_smc.py",),
             "eq. 31-33: v_ref' cancels in S1'; under a 0.2 m/s^2 ramp the hand-derived lag is "
             "103.1 mm/s, 139.5 with the sign flipped"),
    Mutation("speed-integral-unclamped", "codegen/controllers.py",
             "z_next = clamp(zb + T * ev, -zmax, zmax)",
             "z_next = zb + T * ev",
             ("tests/controllers/test_balance_smc.py::"
              "test_the_speed_integral_is_clamped_to_z_max_and_unwinds_at_once",),
             "z_max is the speed integral's anti-windup clamp: held wheels wind it to 0.5 m, "
             "not 2.5 m"),
    Mutation("sweep-p95-counts-fallen", "hil/sweep/__init__.py",
             'for r in rows if not r["fell"]], 95)',
             "for r in rows], 95)",
             ("tests/sweep/test_tune.py::"
              "test_score_is_the_survival_rate_and_the_p95_of_the_survivors_errors",),
             "the P95 is the survivors' (hand-computed 19.05 mm of 1..20 mm), fallen runs "
             "count in the survival rate"),
    Mutation("track-lead-in-seconds", "host/track.py",
             "now_ms + round(1000 * lead)",
             "now_ms + round(lead)",
             ("tests/host/test_track.py::"
              "test_the_trajectory_starts_lead_seconds_after_the_robot_time_it_was_started_at",),
             "lead is in s, robot time in ms: 0.1 s starts the trajectory 100 ms ahead"),
    Mutation("fuzz-ignores-failing-exit", "hil/fuzz.py",
             "crashes = len(crash_files) or (1 if r.returncode != 0 else 0)",
             "crashes = len(crash_files)",
             ("tests/hil/test_emulator_build.py::"
              "test_fuzz_counts_a_failing_fuzzer_even_without_a_crash_file",),
             "libFuzzer exits non-zero without a crash-* file on OOM, leaks, timeouts"),
    Mutation("rearm-without-accelerometer", "firmware/core/safety.c",
             "fabsf(in->pitch) < r && fabsf(in->acc_tilt) < r &&",
             "fabsf(in->pitch) < r &&",
             ("tests/firmware/test_core.py::test_core["
              "the_accelerometer_refuses_a_robot_tilted_at_boot_whatever_the_settle_setting]",
              "tests/firmware/test_safety.py::test_safety["
              "each_tilt_estimate_alone_refuses_beyond_rearm_tilt]"),
             "with att_settle_s = 0 and cIMU's pitch, only the accelerometer sees a robot "
             "tilted at boot in its first 0.26 s"),
    Mutation("sim-gyro-walk-dt", "hil/sim.py",
             "walk += np.sqrt(dts[i]) * walk_rng.standard_normal(imu.NWALK)",
             "walk += dts[i] * walk_rng.standard_normal(imu.NWALK)",
             ("tests/sim/test_gyro_walk_sim.py",),
             "balbot sim's walk as a Wiener process: sigma from 1 s window means within "
             "0.60..1.43 of 0.2 dps/sqrt(s), the estimate following the complementary filter"),
    Mutation("watchdog-in-every-mode", "firmware/core/safety.c",
             "if (!moving || host_age_us <= timeout_us) return false;",
             "if (host_age_us <= timeout_us) return false;",
             (f"{HIL}::test_a_silent_host_leaves_mode_balancebalancing",
              "tests/firmware/test_safety.py::test_safety["
              "a_silent_host_drops_every_driving_mode_to_balance]"),
             "balance is the watchdog's fallback: silence there raises no host_timeout"),
    Mutation("battery-regeneration-sign", "hil/plant/battery.py",
             "num = num + Rb * e * d * motor.ke * w / motor.R",
             "num = num - Rb * e * d * motor.ke * w / motor.R",
             ("tests/model/test_plant_physics.py::test_regeneration_lifts_the_supply",),
             "a braking motor pushes current back: V by fixed-point iteration on V = Voc - "
             "Rb (I0 + d i), i = (d V - ke w) / R, above Voc - Rb I0"),
    Mutation("antiwindup-time-x100", "hil/plant/actuator.py",
             'self.aw_time = robot["servo_antiwindup_time"]',
             'self.aw_time = 100 * robot["servo_antiwindup_time"]',
             ("tests/model/test_plant_physics.py::"
              "test_the_integrator_empties_within_ten_servo_cycles_of_torque_off",),
             "T = 1 ms: 600 PWM decays below 600 e^-5 = 4 PWM in 10 ms (at 100 ms: 543)"),
    Mutation("backlash-halved", "hil/plant/actuator.py",
             'self.half_gap = robot["gear_backlash_deg"] * (math.pi / 360.0)',
             'self.half_gap = robot["gear_backlash_deg"] * (math.pi / 720.0)',
             ("tests/sim/test_backlash_sim.py", "tests/model/test_backlash.py"),
             "gear_backlash_deg is the whole play: balancing in place the motor crosses "
             "-0.125..+0.125 deg at each torque reversal"),
    Mutation("imu-mount-height-sign", "hil/plant/imu.py",
             'r = ca.vertcat(robot["imu_mount_x"], 0, robot["imu_mount_z"] + mount_dz)',
             'r = ca.vertcat(robot["imu_mount_x"], 0, -(robot["imu_mount_z"] + mount_dz))',
             ("tests/hil/test_imu_mount.py",),
             "the board h above the axle: the attitude block removes h alpha''; at -h a push "
             "leaves 2 h alpha'' / g of tilt, 0.86 deg through att_tau 0.3 s (bound 0.25)"),
    Mutation("gear-efficiency-quadrants-swapped", "hil/plant/actuator.py",
             "mu_f * (1 + sigma) / 2 + mu_b * (1 - sigma) / 2",
             "mu_f * (1 - sigma) / 2 + mu_b * (1 + sigma) / 2",
             ("tests/model/test_plant_parts.py::"
              "test_each_plant_parameter_moves_the_plant_by_the_hand_computed_amount",),
             "motoring loses 1 - eta, back-driven 1/eta_b - 1 (hand torques at 2 and 6 rad/s)"),
    Mutation("imu-pitch-bias-sign", "hil/plant/imu.py",
             'return (math.pi / 180 * robot["imu_pitch_bias_deg"],',
             'return (-math.pi / 180 * robot["imu_pitch_bias_deg"],',
             ("tests/model/test_plant_parts.py::"
              "test_each_imu_parameter_moves_the_raw_words_by_the_hand_computed_amount",),
             "a board pitched 1 deg forward reads -sin(1 deg) f_z more on x: -285 LSB"),
    Mutation("imu-dlpf-bypassed", "hil/plant/imu.py",
             "words = ca.fmin(ca.fmax(ca.floor(ca.vertcat(*ys) + 0.5), -32768), 32767)",
             "words = ca.fmin(ca.fmax(ca.floor(x + 0.5), -32768), 32767)",
             ("tests/model/test_imu_dlpf.py", "tests/hil/test_imu_dlpf_emulator.py"),
             "the chips' DLPF (41 Hz MPU-9250): gyroData lags the true rate by 5.3 + 3.75 ms"),
    Mutation("imu-chips-swapped", "hil/plant/imu.py",
             "DLPF_HZ = {0: (41.0, 44.8), 1: (51.2, 50.4)}",
             "DLPF_HZ = {1: (41.0, 44.8), 0: (51.2, 50.4)}",
             ("tests/model/test_imu_dlpf.py", "tests/hil/test_imu_dlpf_emulator.py"),
             "imu_chip 0 is the MPU-9250 (imu_selector.cpp probes it first): 41 Hz, not 51.2"),
    Mutation("foxglove-any-origin", "host/foxglove_guard.py",
             "    if origin is None:\n        return True\n",
             "    if True:\n        return True\n",
             ("tests/host/test_foxglove.py",),
             "issue 17: a page of another origin must not read or retune the robot"),
    Mutation("foxglove-token-ignored", "host/foxglove_guard.py",
             "    if token is not None:\n        sent = _token_given",
             "    if False:\n        sent = _token_given",
             ("tests/host/test_foxglove.py",),
             "beyond loopback the Foxglove port, like --listen, only with the token"),
    Mutation("foxglove-parameters-always-advertised", "cli/commands/serve.py",
             "caps = [Capability.Parameters] if args.foxglove_write else []",
             "caps = [Capability.Parameters]",
             ("tests/host/test_foxglove.py",),
             "no capability advertised that the server does not honour (sets need "
             "--foxglove-write)"),
    Mutation("foxglove-no-unsubscribe-callback", "cli/commands/serve.py",
             "    def on_unsubscribe(self, client: Any, channel: Any) -> None:",
             "    def on_unsubscribed(self, client: Any, channel: Any) -> None:",
             ("tests/host/test_foxglove.py",),
             "issue 17: every unsubscription printed an AttributeError on serve's stderr"),
    Mutation("foxglove-gate-claim-ignored", "cli/commands/serve.py",
             "around = self.gated and client.id not in self._through_gate",
             "around = False",
             ("tests/host/test_foxglove.py",),
             "a client on the SDK's own port (around the Origin and token gate) must not set"),
    Mutation("foxglove-doubled-unit", "host/foxglove_channels.py",
             "if base and tail.lower() in _UNIT_TAILS:",
             "if False:",
             ("tests/host/test_foxglove.py", "tests/host/test_recording.py"),
             "battery_mv shown in V is battery_V, not battery_mv_V"),
    Mutation("rise-time-80pct", "common/metrics.py",
             "t10, t90 = _crossing(ta, e, 0.1), _crossing(ta, e, 0.9)",
             "t10, t90 = _crossing(ta, e, 0.1), _crossing(ta, e, 0.8)",
             ("tests/sim/test_step_metrics.py",),
             "rise time is 10-90 %: ln(9) tau for a first-order step"),
    Mutation("settling-band-5pct", "common/metrics.py", "SETTLE_BAND = 0.02", "SETTLE_BAND = 0.05",
             ("tests/sim/test_step_metrics.py",),
             "settling is to 2 %: -ln(0.02) tau for a first-order step"),
    Mutation("sim-yaw-step-on-speed", "hil/sim.py", '"yaw-step": ("w", "yaw_rate")',
             '"yaw-step": ("v", "yaw_rate")',
             ("tests/sim/test_sim_step.py::test_yaw_step_follows_the_yaw_smcs_designed_closed_loop",),
             "a yaw step must step the yaw-rate setpoint (w_sp), judged on the true yaw rate"),
    Mutation("replay-other-seed", "hil/sweep/__init__.py",
             'int(row["seed"]),\n               row["controller"]',
             'int(row["seed"]) + 1,\n               row["controller"]',
             ("tests/sweep/test_replay.py::test_replay_reproduces_every_row_exactly",),
             "a replay must run the row's own noise seed, or it only looks like the row"),
    Mutation("serve-empty-token-accepted", "host/server.py",
             "        if not checked and self._token_ok(given):",
             "        if not checked and (not given or self._token_ok(given)):",
             ("tests/host/test_serve.py::test_an_empty_token_is_refused",),
             "issue 17: a server that let an empty token in passed all 44 of its tests"),
    Mutation("serve-hello-reply-to-everyone", "host/serve_hub.py",
             "            targets = [c for c, t in self._pending_hello.items() if now - t < "
             "_PENDING_S]",
             "            targets = list(self.clients)",
             ("tests/host/test_serve.py::test_hello_reply_goes_only_to_the_client_that_asked",),
             "a hello_reply is the asker's: another client would take it for its own "
             "handshake"),
    Mutation("serve-commands-from-anyone", "host/serve_hub.py",
             "        if self.controller is client:\n            return True",
             "        if True:\n            return True",
             ("tests/host/test_serve.py::test_one_client_commands_the_others_read",),
             "issue 17: another client switched mode teleop in the middle of a track"),
    Mutation("serve-no-auth-delay", "host/server.py",
             "            until = now + min(_AUTH_DELAY_S * 2 ** (count - 1), _AUTH_DELAY_MAX_S)",
             "            until = now",
             ("tests/host/test_serve.py::test_wrong_tokens_are_answered_ever_later",),
             "issue 17: 200 wrong tokens were answered in 0.16 s"),
    Mutation("track-stopped-early-exits-0", "cli/commands/track.py",
             'return 1 if m["fell"] or res.stopped_early else 0',
             'return 1 if m["fell"] else 0',
             ("tests/host/test_track.py::test_a_run_the_robot_left_without_falling_exits_1",),
             "issue 17: a track another client cut short exited 0 (a script took it for done)"),
    Mutation("tls-client-trusts-any-server", "host/link.py",
             'ctx = ssl.create_default_context(cafile=os.environ.get("BALBOT_TLS_CA") or None)',
             "ctx = ssl._create_unverified_context()",
             ("tests/host/test_serve.py::test_tls_carries_the_link_and_a_plain_client_is_told_to_use_it",),
             "TLS that accepts any certificate hands the token to whoever answers"),
    Mutation("serve-no-in-flight-cap", "host/serve_hub.py",
             "if in_flight >= self.max_in_flight or",
             "if in_flight >= 10**9 or",
             ("tests/host/test_serve.py::test_the_hub_holds_a_client_to_8_requests_in_flight_and_50_per_second",),
             "issue 17: one client's param list flood made another's track fail"),
    Mutation("serve-rate-never-refills", "host/serve_hub.py",
             "self.level = min(self.burst, self.level + (now - self.t) * self.rate)",
             "self.level = min(self.burst, self.level)",
             ("tests/host/test_serve.py::test_the_hub_holds_a_client_to_8_requests_in_flight_and_50_per_second",),
             "a limited client must get its rate back, or one burst silences it for good"),
    Mutation("lockstep-ignores-track-points", "hil/emulator.py",
             "self.points_streaming = True", "self.points_streaming = False",
             ("tests/hil/test_harness.py::"
              "test_lockstep_keeps_robot_time_behind_what_a_streaming_host_has_seen",),
             "lockstep by the last byte alone lets a host that answers old frames drag robot "
             "time on (track through serve starved)"),
    Mutation("lockstep-stream-never-ends", "hil/emulator.py",
             'elif f.name == "mode":', 'elif f.name == "no such message":',
             ("tests/hil/test_harness.py::"
              "test_lockstep_keeps_robot_time_behind_what_a_streaming_host_has_seen",),
             "after its last point a track host asks for mode balance: held behind the old "
             "points the robot could never answer it"),
    Mutation("knee-servo-first-order", "hil/plant/__init__.py",
             "    knee_dot = knee_rate\n",
             "    knee_dot = knee_rate_goal\n",
             ("tests/model/test_knee_servo.py",),
             "a first-order knee lag jumps its rate at each goal: the accelerometer read a "
             "one-signed false lateral force (hand: -0.29 m/s over the manoeuvre)"),
    Mutation("roll-gate-ignores-knee-speed", "codegen/controllers.py",
             "k * v_g2 / (v_g2 + knee_speed ** 2)",
             "k * v_g2 / (v_g2 + 0 * knee_speed ** 2)",
             ("tests/controllers/test_attitude.py::test_roll_is_fused_with_the_roll_gyro",
              "tests/sim/test_scenarios.py::"
              "test_knee_control_keeps_the_body_level_over_a_step_under_one_wheel"),
             "issue 16: the knees' transients held the roll estimate 1.4 deg low on the step "
             "(peak roll 1.67 deg against the hand bound 0.97)"),
    Mutation("link-telemetry-duration-units", "host/link.py",
             "if duration is not None and now - t0 >= 1000 * duration:",
             "if duration is not None and now - t0 >= duration:",
             ("tests/host/test_track.py::"
              "test_robot_telemetry_counts_its_duration_in_robot_time",),
             "Robot.telemetry(duration) counts the robot's t_ms: 1 s is 50 frames at 50 Hz"),
    Mutation("serve-retries-any-error", "host/server.py",
             "                except OSError:   # PortError, serial.SerialException: not "
             "there (yet)",
             "                except Exception:  # noqa: BLE001",
             ("tests/host/test_serve.py::"
              "test_a_bug_in_open_port_stops_the_server_instead_of_being_retried",),
             "issue 23: a TypeError inside open_port was retried every 0.5 s for ever, the "
             "server silently without its robot"),
    Mutation("serve-takes-http-requests", "host/server.py",
             "                if _HTTP_METHOD.match(buf):",
             "                if False:",
             ("tests/host/test_serve.py::"
              "test_a_web_page_cannot_drive_the_robot_through_the_link",),
             "any page in the browser can POST to 127.0.0.1:5790: frames in its body must not "
             "reach the robot"),
    Mutation("state-next-swapped-entries", "codegen/controllers.py",
             '"v_prev": v, "pitch_rate_prev": prate',
             '"v_prev": prate, "pitch_rate_prev": v',
             ("tests/codegen/test_control_step_layout.py::"
              "test_each_state_next_entry_is_the_update_of_its_own_name",),
             "issue 23: state_next built positionally let two swapped entries through (only "
             "its length was checked); the attitude block's a_fwd and pitch_rate_dot would read "
             "each other's previous value"),
    Mutation("telemetry-last-value-not-sent", "codegen/templates/firmware/balbot_telemetry.h.j2",
             "{%- for name in sent %}",
             "{%- for name in sent[:-1] %}",
             ("tests/firmware/test_telemetry_generated.py",),
             "a value added to TELEMETRY and the spec must reach the wire with no hand edit"),
    Mutation("common-imports-host", "common/pacing.py",
             "from balbot.codegen.robot import load as load_robot\n",
             "from balbot.codegen.robot import load as load_robot\n"
             "from balbot.host import errors as _errors  # noqa: F401\n",
             ("tests/test_layers.py::test_the_checkout_keeps_its_layers",),
             "issue 23: the shared layer reaching up into host is what made host and hil "
             "import each other"),
    Mutation("lockstep-imports-batch", "hil/lockstep.py",
             "from balbot.hil.run_rows import run_row\n",
             "from balbot.hil.run_rows import run_row\n"
             "from balbot.hil import batch as _batch  # noqa: F401\n",
             ("tests/test_layers.py::test_the_checkout_keeps_its_layers",),
             "issue 23: batch.py and the calibration imported each other; a cycle inside hil "
             "must be found too"),
    Mutation("reused-copy-not-reset", "hil/batch.py",
             "            C.memmove(addr, data, len(data))",
             "            pass",
             ("tests/sweep/test_batch.py::test_a_reset_copy_has_the_writable_bytes_of_a_fresh_load",),
             "issue 19: a run reuses a loaded library copy; without writing its load-time data "
             "back, statics that balbot_init / emu_init do not clear would leak between runs"),
    Mutation("fbfn-adaptation-sign", "codegen/fbfn.py",
             "wi + T * (gam * si * xi - leak * wi)",
             "wi + T * (-gam * si * xi - leak * wi)",
             ("tests/controllers/test_fbfn.py",),
             "issue 18: the Lyapunov law is W' = +gamma S xi; the other sign pushes the weights "
             "onto their bound and the surface away from 0"),
    Mutation("fbfn-projection-removed", "codegen/fbfn.py",
             "upd = ca.fmin(ca.fmax(wi + T * (gam * si * xi - leak * wi), -lim), lim)",
             "upd = wi + T * (gam * si * xi - leak * wi)",
             ("tests/controllers/test_fbfn.py",),
             "issue 18: without the projection the weights are bounded only by the leak"),
    Mutation("fbfn-not-frozen-when-saturated", "codegen/fbfn.py",
             "ca.fmax(ca.fabs(wheel[0]), ca.fabs(wheel[1])) < 0.98 * vel_limit)",
             "ca.fmax(ca.fabs(wheel[0]), ca.fabs(wheel[1])) < 2 * vel_limit)",
             ("tests/controllers/test_fbfn.py",),
             "issue 18: a saturated wheel does not apply the law's C; S would learn the limit"),
    Mutation("fbfn-estimate-sign", "codegen/fbfn.py",
             "((1.0 - keep) * ks1 * sat_b - d_b) / den",
             "((1.0 - keep) * ks1 * sat_b + d_b) / den",
             ("tests/controllers/test_fbfn.py",),
             "issue 18: the estimate must cancel the uncertainty, not add to it"),
    Mutation("fbfn-weights-kept-on-rearm", "codegen/controllers.py",
             "w_fb = ca.if_else(reset > 0.5, 0, ca.vertcat(*(X[n] for n in FBFN_WEIGHTS)))",
             "w_fb = ca.vertcat(*(X[n] for n in FBFN_WEIGHTS))",
             ("tests/controllers/test_fbfn.py::test_weights_restart_from_zero_on_every_arming",),
             "issue 18: the weights are firmware state that restarts from 0 on every arming; "
             "kept, a robot re-armed after a fall would start with what it learnt while falling"),
    Mutation("emu-ramp-not-held", "firmware/hal/emu/emu_world.c",
             "w->d[6] = cfg->hold_until_driven ? 1.0 : 0.0;",
             "w->d[6] = 0.0;",
             ("tests/hil/test_emulator_payload.py::"
              "test_on_a_ramp_the_robot_is_held_until_it_arms_then_leans_into_the_slope",),
             "issue 18: unheld on a ramp, the robot's unpowered wheels roll it down and it "
             "falls during the boot, before it can arm"),
    Mutation("experiment-no-zero-on-exit", "host/experiment.py",
             "            robot.send_setpoint(0.0, 0.0, 0.0)\n        except Exception:",
             "            pass\n        except Exception:",
             ("tests/host/test_experiment.py::"
              "test_ctrl_c_stops_the_robot_and_keeps_what_was_done",),
             "issue 20: Ctrl-C while the experiment drives at 0.15 m/s must zero the setpoint"),
    Mutation("experiment-ignores-tilt", "host/experiment.py",
             "abs(tel[\"pitch\"]) > tilt or", "abs(tel[\"pitch\"]) > 10 * tilt or",
             ("tests/host/test_experiment.py::test_a_fault_tilt_or_mode_change_stops_it",),
             "issue 20: the experiment stops on a tilt beyond --max-tilt-deg (25 > 20 deg)"),
    Mutation("bringup-wheel-sign", "host/bringup.py",
             'verdict = "ok" if own > 0 else "reversed"',
             'verdict = "ok" if own != 0 else "reversed"',
             ("tests/host/test_bringup_logic.py::test_wheel_verdicts",),
             "issue 20: a wheel turned forward that the odometry saw go backward is reversed"),
    Mutation("bringup-swap-as-missing", "host/bringup.py",
             "    elif moved_other:\n        verdict = \"swapped\"",
             "    elif moved_other:\n        verdict = \"still\"",
             ("tests/host/test_bringup_logic.py::test_wheel_verdicts",
              f"{BRINGUP}[wheel-ids-swapped]"),
             "issue 20: the other wheel moving means the two wheel IDs are swapped"),
    Mutation("bringup-forward-tilt-sign", "host/bringup.py",
             'xj, xs = _axis([-c for c in d], "tilted forward", TILT_MIN)',
             'xj, xs = _axis(d, "tilted forward", TILT_MIN)',
             ("tests/host/test_bringup_logic.py::test_every_orientation_is_found_from_its_tilts",
              f"{BRINGUP}[board-rotated:yaw=90]"),
             "issue 20: nose down, the up vector gains -x: body x is the change reversed"),
    Mutation("bringup-no-tilt-minimum", "host/bringup.py",
             'xj, xs = _axis([-c for c in d], "tilted forward", TILT_MIN)',
             'xj, xs = _axis([-c for c in d], "tilted forward")',
             ("tests/host/test_bringup_logic.py::test_a_tilt_too_small_or_on_a_slant_is_refused",),
             "issue 20: a robot not tilted at all must not yield an orientation from noise"),
    Mutation("bringup-knee-live-offset", "host/bringup.py",
             "return int(round((knee_rad - knee_nominal) / tick_rad + live_ofs))",
             "return int(round((knee_rad - knee_nominal) / tick_rad))",
             ("tests/host/test_bringup_logic.py::test_knee_zero_by_hand",),
             "issue 20: the telemetry's knee angle already has the live offset taken off"),
    Mutation("core-wheel-flip-not-on-goal", "firmware/core/balbot.c",
             "wheel[i] = isfinite(w) ? (int32_t)(wheel_flip(i) * w) : 0;",
             "wheel[i] = isfinite(w) ? (int32_t)w : 0;",
             (f"{BRINGUP}[wheel-reversed:side=left]",),
             "issue 20: a reversed wheel's goal must be flipped as its encoder is"),
    Mutation("core-imu-acc-not-turned", "firmware/core/balbot.c",
             "  orient3(o, imu->acc_raw);\n", "",
             (f"{BRINGUP}[board-rotated:yaw=90]",),
             "issue 20: the fused attitude reads the accelerometer in body axes"),
    Mutation("core-build-params-while-driving", "firmware/core/balbot.c",
             'if (build && g.st.mode != BALBOT_MODE_IDLE) return "mode idle only";', "",
             ("tests/hil/test_bringup.py::test_how_the_robot_is_built_changes_only_in_mode_idle",),
             "issue 20: a wheel sign or the IMU's axes changed while balancing flips the loop"),
    Mutation("core-knee-goal-not-moved", "firmware/core/balbot.c",
             "g.st.knee_goal[i] += (int32_t)value - knee_ofs(i);",
             "g.st.knee_goal[i] += 0 * i;",
             (f"{BRINGUP}[knee-offset:side=right,ticks=120]",),
             "issue 20: a knee zero set in idle must not swing the knee at the next arming"),
    Mutation("emu-servo-by-role-not-id", "firmware/hal/emu/emu_servos.c",
             "if (!s->present || s->ct[XM430_ADDR_ID] != id || "
             "s->ct[XM430_ADDR_BAUD_RATE] != baud) continue;",
             "(void)id; /* still compiles */\n"
             "    if (!s->present || j != role || s->ct[XM430_ADDR_BAUD_RATE] != baud) continue;",
             (f"{BRINGUP}[wheel-ids-swapped]",),
             "issue 20: the firmware addresses servos by ID; swapped IDs drive the other wheel"),
    Mutation("replay-many-one-delay", "hil/replay.py",
             "hist[-1 - delays[i]][:, i] for i in cols", "hist[-1 - delays[0]][:, i] for i in cols",
             ("tests/hil/test_replay_many.py::test_side_by_side_is_alone",),
             "issue 20: plants replayed side by side each keep their own latency"),
]


def _files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                         cwd=ROOT, capture_output=True, check=True).stdout.decode()
    return [f for f in out.split("\0") if f and (ROOT / f).is_file()]


def _copy(dest: Path) -> None:
    for f in _files():
        (dest / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dest / f)
    # The copy's own sources as `balbot.*` (the editable install points at ROOT): links in
    # the copy's balbot/ folder, which is first on sys.path when pytest runs there.
    # Which folders: pyproject's package-dir mapping (a hand-kept list missed common/, cli/).
    import tomllib

    dirs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    for name, folder in dirs.items():
        if name.count(".") == 1:                    # balbot.X -> X/
            (dest / "balbot" / name.split(".")[1]).symlink_to(dest / folder,
                                                               target_is_directory=True)


def _apply(dest: Path, m: Mutation) -> None:
    path = dest / m.file
    text = path.read_text()
    if text.count(m.original) != 1:
        raise SystemExit(f"{m.name}: {m.file} holds {text.count(m.original)} copies of the "
                         f"original text (need exactly 1): update the mutation list")
    path.write_text(text.replace(m.original, m.mutated))


def _run_tests(dest: Path, tests: tuple[str, ...]) -> dict[str, str]:
    """test id -> passed / failed / skipped."""
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "BALBOT_BUILD_DIR")}
    env["PYTHONPATH"] = str(dest)
    env["BALBOT_BUILD_DIR"] = str(dest / "build")
    xml = dest / "junit.xml"
    subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                    "-o", "addopts=", f"--junitxml={xml}", *tests], cwd=dest, env=env,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    if not xml.exists():
        return {"<pytest>": "failed"}
    res: dict[str, str] = {}
    for case in ET.parse(xml).iter("testcase"):
        tid = f"{case.get('classname')}::{case.get('name')}"
        state = "passed"
        for child in case:
            if child.tag in ("failure", "error"):
                state = "failed"
            elif child.tag == "skipped" and state == "passed":
                state = "skipped"
        res[tid] = state
    xml.unlink()
    return res


def _check(m: Mutation | None, tests: tuple[str, ...]) -> dict[str, str]:
    with tempfile.TemporaryDirectory(prefix="balbot-mutation-") as tmp:
        dest = Path(tmp)
        _copy(dest)
        if m is not None:
            _apply(dest, m)
        return _run_tests(dest, tests)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.mutations", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    ap.add_argument("--only", action="append", default=[], metavar="NAME")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the unmutated run of the same tests")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTATIONS if not args.only or m.name in args.only]
    if args.only and len(chosen) != len(args.only):
        known = ", ".join(m.name for m in MUTATIONS)
        print(f"unknown mutation in {args.only}; known: {known}", file=sys.stderr)
        return 2
    if args.list:
        for m in MUTATIONS:
            print(f"{m.name:32s} {m.file}: {m.original!r} -> {m.mutated!r}\n"
                  f"{'':32s} tests: {' '.join(m.tests)}\n{'':32s} ({m.why})")
        return 0
    rc = 0
    if not args.no_baseline:
        every = tuple(dict.fromkeys(t for m in chosen for t in m.tests))
        t0 = time.monotonic()
        base = _check(None, every)
        bad = {t: s for t, s in base.items() if s != "passed"}
        print(f"baseline: {len(base) - len(bad)}/{len(base)} tests pass unmutated "
              f"({time.monotonic() - t0:.0f} s)", flush=True)
        if bad or not base:
            for t, s in bad.items():
                print(f"  {s}: {t}")
            print("baseline failed: fix the suite before judging mutations", file=sys.stderr)
            return 1
    for m in chosen:
        t0 = time.monotonic()
        res = _check(m, m.tests)
        failed = [t for t, s in res.items() if s == "failed"]
        skipped = [t for t, s in res.items() if s == "skipped"]
        if failed:
            verdict = f"KILLED by {len(failed)}/{len(res)}"
        elif skipped:
            verdict, rc = f"NOT JUDGED ({len(skipped)} skipped)", 1
        else:
            verdict, rc = "SURVIVED", 1
        print(f"{m.name:32s} {verdict} ({time.monotonic() - t0:.0f} s)", flush=True)
        for t in failed[:3]:
            print(f"    failed: {t}")
        if len(failed) > 3:
            print(f"    (and {len(failed) - 3} more)")
    return rc


if __name__ == "__main__":
    sys.exit(main())
