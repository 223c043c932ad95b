"""The emulator's plant takes its parameters at run time (hil.plant.RUNTIME through
emu_config_t.plant_p): one library for every robot of a sweep, the same world as a library
with the values compiled in, and each parameter acting as a hand calculation says."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.hil import library_cache, lockstep
from balbot.hil.batch import run_one
from balbot.hil.build import build_emulator
from balbot.hil.lockstep import Job, Scenario
from balbot.hil.world import World

pytestmark = pytest.mark.hil

NOMINAL = load()
# a robot unlike the nominal one in every plant module (body, wheels, servo PI and motor,
# battery, IMU mounting and biases, knees)
PLANT = {"body_mass": 3.1, "com_height": 0.26, "wheel_radius_left": 0.101,
         "wheel_radius_right": 0.0995, "half_track": 0.103, "velocity_p_gain": 90.0,
         "velocity_i_gain": 1500.0, "motor_resistance": 5.6, "battery_voltage": 11.4,
         "battery_resistance": 0.25, "imu_pitch_bias_deg": 0.7, "imu_gyro_bias_y_dps": 2.0,
         "imu_mount_z": 0.12, "knee_servo_tau": 0.05, "actuation_latency": 0.012}


def _drive_teleop(lib: Path, plant: dict[str, float], seed: int = 3) -> np.ndarray:
    """Boot, balance, then drive a speed + yaw-rate setpoint; every record (5 ms) as an
    array of (truth, u, present velocity/position, imu, battery)."""
    pr = NOMINAL.with_overrides(plant)
    w = World.create(NOMINAL, lib=lib, private=True, seed=seed, plant_robot=pr,
                     record_every_us=5000)
    w.run_until(2_000_000)
    w.host_rx(P.encode(P.ModeMsg(mode=P.Mode.BALANCE, controller=0), 1))
    w.run_until(2_600_000)
    w.host_rx(P.encode(P.ModeMsg(mode=P.Mode.TELEOP, controller=0), 2))
    for k in range(200):                      # 4 s at 50 Hz: 0.2 m/s, 0.5 rad/s
        w.host_rx(P.encode(P.SetpointMsg(v=0.2, w=0.5, knee_height=0.0), 3 + k))
        w.run_until(2_600_000 + 20_000 * (k + 1))
    return np.array([[*r.truth, *r.u, *r.present_velocity, *r.present_position, *r.imu,
                      r.battery_v] for r in w.records()])


def test_one_library_serves_robots_that_differ_in_runtime_parameters() -> None:
    a = library_cache.plant_library(NOMINAL, NOMINAL.with_overrides(PLANT))
    b = library_cache.plant_library(NOMINAL, NOMINAL.with_overrides({"body_mass": 2.0}))
    assert a == b == library_cache.plant_library(NOMINAL, NOMINAL)


def test_the_runtime_vector_gives_the_world_of_the_values_compiled_in(tmp_path: Path) -> None:
    runtime = library_cache.plant_library(NOMINAL, NOMINAL)
    baked = build_emulator(NOMINAL, tmp_path, plant_robot=NOMINAL.with_overrides(PLANT),
                           baked_plant=True).path
    a, b = _drive_teleop(runtime, PLANT), _drive_teleop(baked, PLANT)
    assert a.shape == b.shape and len(a) > 1000
    # The robot really drove (1 s of 0.2 m/s is 0.2 m): not a trivially equal rest.
    assert np.hypot(a[-1, 0] - a[0, 0], a[-1, 1] - a[0, 1]) > 0.4
    # Same expressions, once with literals folded in by CasADi and once on the inputs p:
    # they agree to rounding (~1e-16 relative per operation); the closed loop carries such
    # differences as ~1e-10 over these 6 s (measured), and the integer sensor words
    # (ticks, velocity units, goals) match exactly unless a value lands within that of a
    # rounding boundary. 1e-6 in SI units / degrees is far below any physical effect.
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)


def test_battery_parameters_set_the_supply_as_the_battery_model_says() -> None:
    # At power-on the servos' torque is off, so no motor current: the supply is the
    # open-circuit voltage less the board's own draw through the internal resistance,
    # V = V_oc - R_b I_0 = 11.0 - 0.4 * 0.5 = 10.8 V (hil/plant/battery.py); the servos'
    # Present Input Voltage (address 144, 0.1 V units) reads 108.
    lib = library_cache.plant_library(NOMINAL, NOMINAL)
    pr = NOMINAL.with_overrides({"battery_voltage": 11.0, "battery_resistance": 0.4,
                                 "board_current": 0.5})
    w = World.create(NOMINAL, lib=lib, private=True, plant_robot=pr)
    assert w.snapshot().battery_v == pytest.approx(10.8, abs=1e-12)
    assert int.from_bytes(w.servo_peek(0, 144, 2), "little") == 108
    nominal = World.create(NOMINAL, lib=lib, private=True)
    expect = NOMINAL["battery_voltage"] - NOMINAL["battery_resistance"] * NOMINAL["board_current"]
    assert nominal.snapshot().battery_v == pytest.approx(expect, abs=1e-12)


def test_the_imu_pitch_bias_shifts_what_the_imu_reports_by_itself() -> None:
    # the board mounted crooked (imu.raw_readings rotates the raw words): with the same seed
    # the truth does not move, and once cIMU's filter has converged (begin()'s calibration
    # ends at 1.28 s; Madgwick turns at <= 11.5 deg/s, so 1.5 deg takes ~0.13 s) the reported
    # pitch differs by the bias; the noise is the same draw, so only its nonlinear filtering
    # differs (0.05 deg)
    lib = library_cache.plant_library(NOMINAL, NOMINAL)
    out = []
    for bias in (0.0, 1.5):
        w = World.create(NOMINAL, lib=lib, private=True, seed=2, record_every_us=5000,
                         plant_robot=NOMINAL.with_overrides({"imu_pitch_bias_deg": bias}))
        w.run_until(2_000_000)                # booted, calibrated, torque still off
        out.append(np.array([[r.t_us, r.imu[1], r.truth[3]] for r in w.records()]))
    assert len(out[0]) > 100
    late = out[0][:, 0] >= 1_600_000
    np.testing.assert_allclose(out[1][late, 1] - out[0][late, 1], 1.5, atol=0.05)
    np.testing.assert_array_equal(out[1][:, 2], out[0][:, 2])

def test_a_larger_wheel_carries_the_robot_further_than_its_odometry_believes() -> None:
    # The firmware's odometry integrates its nominal radius (0.1 m) over the wheel angle;
    # the plant rolls its own: truth / odometry distance = 0.11 / 0.1 = 1.1 on a straight
    # drive. Overriding wheel_radius alone scales both wheels the same (robot.toml).
    def ratio(plant: dict[str, float]) -> float:
        r = run_one(Job(Scenario("s", "", "speed_step", duration=6.0, step=0.2, step_at=0.5),
                        plant=plant, seed=1, series=True))
        s = r["series"]
        assert not r["fell"]
        return (s["x"][-1] - s["x"][0]) / (s["tel_x"][-1] - s["tel_x"][0])

    nominal = ratio({})
    assert nominal == pytest.approx(1.0, abs=0.01)   # the same wheel: odometry is right
    # (the small common offset: the series' first record and telemetry frame differ by
    # a few ms of motion; it cancels in the quotient)
    assert ratio({"wheel_radius_left": 0.11, "wheel_radius_right": 0.11}) / nominal == \
        pytest.approx(1.1, rel=0.003)
    assert ratio({"wheel_radius": 0.11}) / nominal == pytest.approx(1.1, rel=0.003)


def test_many_exchanges_in_one_call_are_those_exchanges_one_by_one() -> None:
    """emu_host_exchanges (the sweep's host loop) against emu_host_rx / emu_run_until /
    emu_host_tx called in turn on a second world with the same seed."""
    lib = library_cache.plant_library(NOMINAL, NOMINAL)
    frames = [P.encode(P.ModeMsg(mode=P.Mode.BALANCE, controller=0), 0)] + [
        P.encode(P.HeartbeatMsg(host_time_ms=k), k & 0xFF) * (k % 3) for k in range(1, 80)]
    times = 2_000_000 + 20_000 * np.arange(1, 81, dtype=np.uint64)
    one = World.create(NOMINAL, lib=lib, private=True, seed=4, record_every_us=5000)
    one.boot()
    ref, marks, nows = b"", [], []
    for f, t in zip(frames, times, strict=True):
        one.host_rx(f)
        nows.append(one.run_until(int(t)))
        ref += one.host_tx()
        marks.append(len(ref))
    many = World.create(NOMINAL, lib=lib, private=True, seed=4, record_every_us=5000)
    host = lockstep.LockstepHost(many)
    blob = b"".join(frames)
    offsets = np.cumsum([0] + [len(f) for f in frames], dtype=np.uint32)
    host.exchanges(times[:40], blob, offsets[:41])
    host.exchanges(times[40:80], blob, offsets[40:81])
    assert bytes(host.data) == ref and len(ref) > 5000     # telemetry came back
    assert host.marks == marks and host.nows == nows
    assert [list(r.truth) for r in many.records()] == [list(r.truth) for r in one.records()]


def test_a_library_for_other_runtime_parameters_is_refused(tmp_path: Path) -> None:
    # a library whose parameter list is not hil.plant.RUNTIME (built by another version):
    # one clear error instead of a vector read in the wrong order
    lib = tmp_path / "libfake.so"
    src = tmp_path / "fake.c"
    src.write_text('const char emu_plant_param_names[] = "body_mass,gravity";\n'
                   "int emu_nx(void) { return 17; }\n")
    import subprocess

    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
    with pytest.raises(RuntimeError, match="other run-time plant parameters"):
        World(lib, NOMINAL)


def test_the_run_time_plant_check_passes_no_casadi_value_to_numpy() -> None:
    """Issue 17: every emulator build printed casadi's long FutureWarning (a numpy function
    called on a casadi DM, casadi issue #2959); as an error here it would fail the check."""
    import warnings

    from balbot.hil.plant import build_plant, check_runtime_plant

    robot = load()
    fns = build_plant(robot, runtime=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", FutureWarning)
        check_runtime_plant(robot, fns)
