"""The emulated robot against numbers from outside the code: the XM430 e-manual's velocity
unit, the documented host watchdog in every mode, the direction of a push in the world frame.

Each expected value is written out here (datasheet or hand arithmetic), never taken from the
code under test: the controller and the plant share ``codegen.units.Units``, so an error in it
cancels in the closed loop and only a number from outside catches it.
"""

from __future__ import annotations

import math

import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P

from tests.hil.harness import Session, balancing

pytestmark = pytest.mark.hil
ROBOT = load()

# XM430-W350 e-manual, Goal Velocity (104) / Present Velocity (128): 1 unit = 0.229 rev/min.
# 1 unit = 0.229 * 2 pi / 60 rad/s = 1.438849 / 60 = 0.0239808 rad/s
XM430_RAD_S_PER_UNIT = 0.0239808
# Present Position (132): 4096 pulses per revolution -> 1 rad = 4096 / (2 pi) = 651.899 ticks
XM430_TICKS_PER_RAD = 651.899


def test_wheel_speed_registers_follow_the_xm430_velocity_unit(session) -> None:
    """Driving at 0.3 m/s on R = 0.1 m wheels, upright (pitch rate ~0), each wheel turns at
    v / R = 0.3 / 0.1 = 3.0 rad/s relative to the body, so Present Velocity must read
    3.0 / 0.0239808 = 125.1 units (left +, right - : mirrored mounting) and Present Position
    must advance 3.0 * 651.899 = 1955.7 ticks per second (the tick count is an independent
    scale: 4096 per turn)."""
    assert ROBOT["wheel_radius"] == 0.1  # the hand arithmetic above assumes it
    s = balancing(session, seed=3, record_every_us=5000)
    robot = s.robot
    assert robot is not None
    s.call(robot.set_mode, "teleop")
    s.run(4.0, each=lambda t: robot.send_setpoint(0.3, 0.0), period_s=0.02)
    recs = [r for r in s.records() if r["t_us"] >= s.t_us - 1_000_000]   # the last second
    v = sum(r["v"] for r in recs) / len(recs)
    assert v == pytest.approx(0.3, abs=0.02)            # the truth: it does drive at 0.3 m/s
    want = v / 0.1 / XM430_RAD_S_PER_UNIT                # ~125 units
    left = sum(r["present_velocity"][0] for r in recs) / len(recs)
    right = sum(r["present_velocity"][1] for r in recs) / len(recs)
    assert left == pytest.approx(want, rel=0.05) and right == pytest.approx(-want, rel=0.05)
    # the wheel's goal register (what the firmware wrote) in the same unit
    goal_l = sum(r["u"][0] for r in recs) / len(recs)
    assert goal_l == pytest.approx(want, rel=0.05)
    # the position register advances at the same wheel rate (ticks, not velocity units)
    dt = (recs[-1]["t_us"] - recs[0]["t_us"]) * 1e-6
    dticks = recs[-1]["present_position"][0] - recs[0]["present_position"][0]
    assert dticks / dt == pytest.approx(v / 0.1 * XM430_TICKS_PER_RAD, rel=0.05)


# -- the host watchdog (robot.toml host_timeout_ms = 500, docs/design.md: "applies in every
#    driving mode, onboard included: a robot whose host went silent stops and balances") ----
HOST_TIMEOUT_US = 500_000
T_US = 5_000  # one control period at control_rate_hz = 200


def _enter(s: Session, mode: str) -> None:
    robot = s.robot
    assert robot is not None
    if mode == "track":      # a few points standing still, due from now on (robot ms)
        t_ms = s.drain()[-1]["t_ms"]
        pose = s.drain()[-1]
        for k in range(6):
            robot.send_traj_point(t_ms + 50 * k, pose["x"], pose["y"], pose["theta"], 0.0, 0.0)
    s.call(robot.set_mode, mode)


@pytest.mark.parametrize("mode", ["teleop", "track", "onboard"])
def test_a_silent_host_stops_every_driving_mode_after_host_timeout_ms(session, mode) -> None:
    assert ROBOT["host_timeout_ms"] == 500
    s = balancing(session, seed=4, record_every_us=1000)
    robot = s.robot
    assert robot is not None
    _enter(s, mode)
    feed = (lambda t: robot.send_setpoint(0.0, 0.0)) if mode == "teleop" else (
        lambda t: robot.send_heartbeat())
    s.run(1.0, each=feed, period_s=0.1)          # fed every 100 ms: no timeout
    tel = s.drain()
    assert tel[-1]["mode"] == P.Mode[mode.upper()], tel[-1]
    assert not tel[-1]["faults"] & P.Fault.HOST_TIMEOUT
    silent_from = s.truth.stats()["last_rx_us"]
    s.run(1.0)
    after = [t for t in s.drain() if t["t_us"] > silent_from]
    # telemetry frames every 20 ms: the first frame past the timeout shows it, none before
    before = [t for t in after if t["t_us"] <= silent_from + HOST_TIMEOUT_US - T_US]
    assert before and all(t["mode"] == P.Mode[mode.upper()] for t in before), mode
    assert not any(t["faults"] & P.Fault.HOST_TIMEOUT for t in before)
    stop = next((t for t in after if t["faults"] & P.Fault.HOST_TIMEOUT), None)
    assert stop is not None, f"no host_timeout in mode {mode}"
    assert stop["t_us"] - silent_from <= HOST_TIMEOUT_US + 20_000 + 2 * T_US
    assert stop["mode"] == P.Mode.BALANCE and after[-1]["mode"] == P.Mode.BALANCE


def test_a_silent_host_leaves_mode_balancebalancing(session) -> None:
    """Balance is what the watchdog falls back to: silence there changes nothing. For four
    host timeouts every frame stays in mode balance with no fault, the wheels keep their
    torque, and the robot stands where it was: upright within 0.5 deg (the balancing
    jitter is ~0.05 deg) and within 5 mm of its place (~0.6 mm measured), not driving (a
    watchdog that stopped it, or a balancer of the wrong sign, fails here)."""
    s = balancing(session, seed=4, record_every_us=5000)
    silent_from = s.truth.stats()["last_rx_us"]
    start = s.records()[-1]
    s.run(4 * HOST_TIMEOUT_US * 1e-6)
    tel = [t for t in s.drain() if t["t_us"] > silent_from]
    recs = [r for r in s.records() if r["t_us"] > start["t_us"]]
    assert tel[-1]["t_us"] - silent_from >= 4 * HOST_TIMEOUT_US - 20_000
    assert all(t["mode"] == P.Mode.BALANCE and t["faults"] == 0 for t in tel)
    assert len(recs) >= 390 and all(r["torque_enable"][:2] == [1, 1] for r in recs)
    assert max(abs(r["pitch"]) for r in recs) < math.radians(0.5)
    assert max(math.hypot(r["x"] - start["x"], r["y"] - start["y"]) for r in recs) < 0.005
    assert max(abs(r["v"]) for r in recs) < 0.02


# -- a push in the world frame --------------------------------------------------------------
@pytest.mark.parametrize("yaw", [0.0, math.pi / 2])
def test_a_push_along_the_heading_moves_and_tilts_the_robot_that_way(session, yaw) -> None:
    """A 10 N push for 0.1 s at the body's centre of mass along the heading (yaw 0: world +x;
    yaw 90 deg: world +y). The force acts L above the axle, so its moment about the axle
    (F L cos(pitch) > 0) first tips the body forward: pitch (positive = leaning forward,
    codegen/model.py) rises. The impulse 10 * 0.1 = 1 N s pushes the robot's momentum the
    same way, and the balancer drives under the leaning body: the axle moves forward, i.e.
    +x at yaw 0 and +y at yaw 90 deg, and never noticeably backwards."""
    s: Session = session(seed=7, record_every_us=1000)
    s.truth.request("place", x=0.0, y=0.0, yaw=yaw, pitch=0.0)
    robot = s.connect()
    s.call(robot.set_mode, "balance")
    s.run(1.0)
    t0 = s.t_us
    start = s.records()[-1]
    at = t0 * 1e-6 + 0.1
    assert s.truth.fault(f"push:force=10,duration=0.1,at={at:.3f}")["ok"]
    s.run(1.5)
    recs = [r for r in s.records() if r["t_us"] > t0]
    during = [r for r in recs if at * 1e6 < r["t_us"] <= at * 1e6 + 100_000]
    assert max(r["pitch"] for r in during) > start["pitch"] + math.radians(0.2)
    # never backwards beyond the body's own jitter (0.05 deg on the ideal plant; the XM430
    # model's quantised speed and the IMU library leave ~+-0.07 deg while balancing)
    assert min(r["pitch"] for r in during) > start["pitch"] - math.radians(0.1)
    ux, uy = math.cos(yaw), math.sin(yaw)    # the heading in the world frame
    ahead = [(r["x"] - start["x"]) * ux + (r["y"] - start["y"]) * uy for r in recs]
    assert max(ahead) > 0.03 and min(ahead) > -0.01, (max(ahead), min(ahead))
    assert abs(recs[-1]["pitch"]) < math.radians(5)    # and it recovered
