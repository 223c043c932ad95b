"""Safety lives in the firmware: what the emulated robot does when the host, the balance, a
servo or the supply fails. Times are robot time, from telemetry and the truth records."""

from __future__ import annotations

import math

import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.host.link import CommandRefused

from tests.hil.harness import balancing

pytestmark = pytest.mark.hil

ROBOT = load()
T_US = int(1e6 / ROBOT["control_rate_hz"])


def _first(recs, pred, after_us: int = 0):
    return next((r for r in recs if r["t_us"] >= after_us and pred(r)), None)


def test_host_silence_stops_the_wheels_within_100_ms(session) -> None:
    s = balancing(session, record_every_us=1000)
    robot = s.robot
    assert robot is not None
    s.call(robot.param_set, "host_timeout_ms", 50.0)
    s.call(robot.set_mode, "teleop")
    s.run(2.0, each=lambda t: robot.send_setpoint(0.25, 0.0), period_s=0.02)
    moving = s.records()[-1]
    assert moving["v"] > 0.15
    silent_from = s.truth.stats()["last_rx_us"]
    # 2.5 s (was 1.5): on the IMU library's estimate the robot still sways at 1.5 s after the
    # ramp to zero; the stop's timing checks below are unchanged
    s.run(2.5)
    tel = [t for t in s.telemetry if t["t_us"] > silent_from]
    stop = next(t for t in tel if t["faults"] & P.Fault.HOST_TIMEOUT)
    assert stop["t_us"] - silent_from <= 100_000
    assert stop["mode"] == P.Mode.BALANCE
    # from there the firmware brings the wheels to a stop: a balancing robot cannot halt
    # at once without falling, so v_ref ramps down monotonically to 0, then it stands
    after = [t["v_ref"] for t in tel if t["t_us"] >= stop["t_us"]]
    assert after[0] < moving["v"] and all(b <= a for a, b in zip(after, after[1:], strict=False))
    zero = next(t for t in tel if t["t_us"] >= stop["t_us"] and t["v_ref"] == 0.0)
    assert zero["t_us"] - stop["t_us"] <= 500_000
    end = s.records()[-1]
    assert abs(end["v"]) < 0.05 and abs(end["pitch"]) < math.radians(5)


def test_a_push_past_the_tilt_limit_turns_wheel_torque_off_within_one_period(session) -> None:
    s = balancing(session, record_every_us=1000)
    robot = s.robot
    assert robot is not None
    t0 = s.t_us
    s.truth.fault("push:force=80,duration=0.15")
    s.run(1.5)
    recs = [r for r in s.records() if r["t_us"] >= t0]
    limit = ROBOT["tilt_cutoff_deg"]
    seen = _first(recs, lambda r: abs(r["imu"][1]) > limit)          # what the firmware reads
    crossed = _first(recs, lambda r: abs(math.degrees(r["pitch"])) > limit)   # truth
    off = _first(recs, lambda r: r["torque_enable"][0] == 0 and r["torque_enable"][1] == 0)
    assert seen and crossed and off
    # one control period for the firmware to sample it, plus the record resolution (1 ms)
    assert off["t_us"] - seen["t_us"] <= T_US + 1000
    assert off["t_us"] - crossed["t_us"] <= 2 * T_US + 1000 + 1e6 * ROBOT["imu_filter_lag"]
    tel = s.drain()[-1]
    assert tel["faults"] & P.Fault.TILT
    # lying down: no restart, and re-arming is refused away from upright
    assert all(r["torque_enable"][0] == 0 for r in recs if r["t_us"] > off["t_us"])
    with pytest.raises(CommandRefused):
        s.call(robot.set_mode, "balance")
    # stood back up by hand: re-armed near upright, the wheels drive again
    s.truth.request("place")
    s.step(0.05)
    s.call(robot.set_mode, "balance")
    s.run(1.0)
    last = s.records()[-1]
    assert last["torque_enable"][:2] == [1, 1]
    assert abs(last["pitch"]) < math.radians(3)
    assert not s.drain()[-1]["faults"] & P.Fault.TILT


def test_a_missing_servo_makes_a_safe_stop_with_the_fault_flag(session) -> None:
    s = balancing(session, record_every_us=1000)
    t0 = s.t_us
    s.truth.fault("servo-missing:id=2")
    s.run(0.5)
    recs = s.records()
    off = _first(recs, lambda r: r["torque_enable"][0] == 0, after_us=t0)
    # three failed reads in a row are tolerated (lost packets must not drop the robot:
    # safety.h), the fourth stops it: 4 periods, and one for the fault's own step
    assert off is not None and off["t_us"] - t0 <= 5 * T_US
    tel = s.drain()
    flagged = next(t for t in tel if t["t_us"] > t0 and t["faults"] & P.Fault.MOTOR_MISSING)
    # the 4th failed read, then the next telemetry frame (telemetry_rate_hz 50: 20 ms)
    assert flagged["t_us"] - t0 <= 4 * T_US + 20_000
    assert all(t["wheel_goal_l"] == 0 for t in tel if t["t_us"] >= flagged["t_us"])
    # the silent servo costs bus timeouts, never the loop rate
    assert s.truth.stats()["bus_timeouts"] >= 1
    assert max(t["t_us"] for t in tel) >= s.t_us - 30_000


def test_a_stalled_servo_reports_a_motor_error_and_the_wheels_stop(session) -> None:
    s = balancing(session)
    t0 = s.t_us
    s.truth.fault("servo-stall:id=1")
    s.run(0.3)
    tel = s.drain()
    flagged = next(t for t in tel if t["t_us"] > t0 and t["faults"] & P.Fault.MOTOR_ERROR)
    assert flagged["t_us"] - t0 <= 30_000
    assert s.records()[-1]["torque_enable"][:2] == [0, 0]


def test_low_battery_is_flagged(session) -> None:
    s = balancing(session)
    s.truth.fault("battery:v=9.5")
    s.run(4.0)
    tel = s.drain()[-1]
    assert tel["faults"] & P.Fault.LOW_BATTERY
    assert tel["battery_mv"] < ROBOT["low_battery_v"] * 1000


def test_an_imu_that_stops_answering_is_flagged_and_the_wheels_stop(session) -> None:
    s = balancing(session)
    t0 = s.t_us
    s.truth.fault("imu-fail")
    s.run(0.2)
    tel = s.drain()
    assert any(t["faults"] & P.Fault.IMU for t in tel if t["t_us"] > t0)
    assert s.records()[-1]["torque_enable"][:2] == [0, 0]
