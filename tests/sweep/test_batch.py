"""One in-process run of the C firmware + plant (hil/batch.py), checked against hand
calculations and against the faults put in."""

from __future__ import annotations

import math

import pytest
from balbot.codegen.robot import RobotDescriptionError
from balbot.hil.batch import run_one
from balbot.hil.lockstep import Job, Scenario

pytestmark = pytest.mark.hil


def test_a_run_is_a_function_of_the_job() -> None:
    job = Job(Scenario("c", "circle", duration=6.0), plant={"body_mass": 3.0}, seed=4)
    a, b = run_one(job), run_one(job)
    assert a == b or all(a[k] == b[k] or (a[k] != a[k] and b[k] != b[k]) for k in a)
    c = run_one(Job(job.scenario, plant=job.plant, seed=5))     # other sensor noise
    assert c["final_position_error_m"] != a["final_position_error_m"]


def test_plant_parameters_act_by_name_and_unknown_names_are_refused() -> None:
    with pytest.raises(RobotDescriptionError, match="tyre_wear"):   # no plant has it
        run_one(Job(Scenario("c", "line", duration=1.0), plant={"tyre_wear": 0.8}))
    # Wheels 1 % larger than the firmware's odometry assumes (the plant's own radii): the
    # heading turns 1 % faster than odometry believes, so on the circle
    # (w_r = 0.5 rad/s) the true heading error grows as 0.01 * 0.5 * t rad while the
    # odometry's stays ~0. RMS over the last 10 s of 20 s:
    # 0.005 * sqrt((20^3 - 10^3) / (3 * 10)) = 0.0764 rad = 4.38 deg.
    r = run_one(Job(Scenario("c", "circle", duration=20.0), plant={"wheel_radius_left": 0.101,
                                                                "wheel_radius_right": 0.101},
                    seed=1))
    assert not r["fell"]
    assert r["final_heading_error_deg"] == pytest.approx(4.38, rel=0.15)
    assert r["odometry_heading_error_deg"] < 0.2
    # 20x (was 50x on the ideal plant): odometry's own error is ~1 mm now on the XM430 servo
    # with its quantised speed and the IMU library's filter (was ~0.2 mm)
    assert r["final_position_error_m"] > 20 * r["odometry_position_error_m"]


def test_live_parameters_reach_the_firmware() -> None:
    # max_speed 0.1 m/s against a 0.25 m/s line: the error grows by 0.15 m/s, so its RMS
    # over 0..10 s is 0.15 * 10 / sqrt(3) = 0.866 m (less a little for the acceleration).
    r = run_one(Job(Scenario("l", "line", duration=10.0), params={"max_speed": 0.1}, seed=1))
    assert r["final_position_error_m"] == pytest.approx(0.866, rel=0.08)
    assert r["max_pitch_deg"] < 5


def test_faults_of_the_scenario_are_injected_and_reported() -> None:
    # wheel servo id 1 disappears 2 s into the line: the firmware reports MOTOR_MISSING and
    # the robot, one wheel dead, goes down (cut short long before the 10 s)
    r = run_one(Job(Scenario("l", "line", duration=10.0, faults=("servo-missing:id=1,at=2",)),
                    seed=1))
    assert "motor_missing" in r["faults"].split(",")
    assert r["fell"] and 2.0 < r["sim_s"] < 6.0


@pytest.mark.parametrize("kind, step, col", [("yaw_step", 0.5, "final_yaw_rate_error"),
                                             ("speed_step", 0.25, "final_speed_error")])
def test_the_papers_step_simulations_settle_on_the_setpoint(kind, step, col) -> None:
    r = run_one(Job(Scenario("s", "", kind, duration=8.0, step=step, step_at=1.0), seed=2))
    assert not r["fell"]
    # within 10 % of the step (RMS, last 3.5 s); 5 % on the ideal plant: the realistic servo
    # (quantised present velocity, PWM limit) and IMU leave a ~7 % speed ripple on 0.25 m/s
    assert r[col] < 0.10 * step
    assert math.isnan(r["final_position_error_m"])  # no pose reference in mode teleop


def test_the_series_is_returned_when_asked() -> None:
    r = run_one(Job(Scenario("c", "circle", duration=2.0), series=True))
    s = r["series"]
    assert len(s["t"]) == len(s["pitch"]) >= 300     # 2 s of 5 ms records
    assert s["t"][-1] == pytest.approx(2.1, abs=0.02)   # lead 0.1 s + 2 s


def test_a_reused_library_copy_runs_as_a_fresh_load_does(monkeypatch) -> None:
    import balbot.hil.batch as batch

    # a run that leaves the firmware changed: a live parameter set, the LQR controller, a
    # servo gone (MOTOR_MISSING latched), the robot down
    dirty = Job(Scenario("l", "line", duration=3.0, faults=("servo-missing:id=1,at=1",)),
                params={"max_speed": 0.1}, controller="lqr", seed=1)
    job = Job(Scenario("c", "circle", duration=3.0), seed=2)
    monkeypatch.setattr(batch, "REUSE", False)      # the reference: a fresh copy per run
    fresh = run_one(job)
    monkeypatch.setattr(batch, "REUSE", True)
    monkeypatch.setattr(batch, "_FREE", {})
    assert run_one(dirty)["fell"]
    (copies,) = batch._FREE.values()
    first = copies[0]
    again = run_one(job)                            # on the copy the dirty run left behind
    assert batch._FREE[next(iter(batch._FREE))] == [first]
    assert again.keys() == fresh.keys()
    assert all(again[k] == fresh[k] or (again[k] != again[k] and fresh[k] != fresh[k])
               for k in fresh)


def test_a_reset_copy_has_the_writable_bytes_of_a_fresh_load() -> None:
    import ctypes as C

    import balbot.hil.batch as batch
    from balbot.hil.library_cache import nominal_robot, plant_library

    lib = plant_library(nominal_robot(), nominal_robot())
    used = batch._Copy(lib)
    used.lib.emu_run_until.argtypes = [C.c_uint64]
    w = batch.World(used.lib, nominal_robot(), seed=3)
    w.boot()
    w.run_until(300_000)                    # the world and the firmware have run
    used.reset()
    fresh = batch._Copy(lib)                # dlopen's own: another copy, another address
    delta = batch._load_address(fresh.lib) - batch._load_address(used.lib)
    assert len(used.regions) == len(fresh.regions) >= 1
    for (a, _), (b, data) in zip(used.regions, fresh.regions, strict=True):
        assert b - a == delta
        n = len(data)
        x = (C.c_uint64 * (n // 8)).from_address(a)
        y = (C.c_uint64 * (n // 8)).from_address(b)
        # equal, but for pointers into the library itself (relocated by the load address)
        assert all(p == q or q - p == delta for p, q in zip(x, y, strict=True))
        assert C.string_at(a + n // 8 * 8, n % 8) == C.string_at(b + n // 8 * 8, n % 8)
