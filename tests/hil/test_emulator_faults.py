"""Faults the emulator injects that the firmware must ride through: a noisy or biased IMU,
a lossy or garbling host link, a plant that differs from the description."""

from __future__ import annotations

import math

import pytest
from balbot.common import protocol as P

from tests.hil.harness import Session

pytestmark = pytest.mark.hil


def test_teleop_rides_through_a_lossy_garbling_host_link(session) -> None:
    s: Session = session(seed=9)
    robot = s.connect()
    s.call(robot.set_mode, "teleop")
    s.truth.fault("link-drop:p=0.03")
    s.truth.fault("link-garble:p=0.03")
    s.run(3.0, each=lambda t: robot.send_setpoint(0.2, 0.0), period_s=0.02)
    st = s.truth.stats()
    assert st["host_rx_dropped"] > 10 and st["host_rx_garbled"] > 10
    tel = s.drain()
    last = tel[-1]
    assert last["crc_errors"] + last["rx_dropped"] > 5          # counted, ignored
    assert last["mode"] == P.Mode.TELEOP                         # enough setpoints got through
    rec = s.records()[-1]
    assert rec["x"] > 0.4 and abs(rec["pitch"]) < math.radians(5)


def test_a_biased_noisy_imu_leans_the_robot_but_it_balances(session) -> None:
    s: Session = session(seed=10, faults=["imu-bias:axis=pitch,value=1.5", "imu-noise:scale=4"])
    robot = s.connect()
    s.call(robot.set_mode, "balance")
    s.run(6.0)
    since = s.t_us - 2_000_000
    recs = [r for r in s.records() if r["t_us"] > since]
    tel = [t for t in s.drain() if t["t_us"] > since]
    mean_pitch = sum(r["pitch"] for r in recs) / len(recs)
    mean_est = sum(t["pitch"] for t in tel) / len(tel)
    # the board tilted 1.5 deg: the raw words, so the firmware's own estimate, read 1.5 deg
    # more than the truth; standing still needs the CoM over the axle, so the speed
    # integral settles it truly upright with the estimate saying 1.5 deg. abs 0.2 (was 0.1
    # on cIMU's output): the attitude block's 2 s mean under 4 x noise came out 1.36-1.51
    # over six runs (cIMU's own 0.64-1.88), and the runs differ: when the host thread's
    # mode request lands in robot time is not fixed (noticed, see the closing note)
    assert math.degrees(mean_est - mean_pitch) == pytest.approx(1.5, abs=0.2)
    assert mean_pitch == pytest.approx(0.0, abs=math.radians(0.3))
    assert max(abs(r["v"]) for r in recs) < 0.1
    assert not s.drain()[-1]["faults"] & P.Fault.TILT


def test_a_heavier_plant_than_the_firmware_was_built_for_still_balances(session) -> None:
    s: Session = session(seed=11, extra=["--plant-param", "body_mass=3.2"])
    robot = s.connect()
    s.call(robot.set_mode, "balance")
    s.run(3.0)
    assert abs(s.records()[-1]["pitch"]) < math.radians(2)
