"""`balbot experiment`'s sequence and its safety (host/experiment.py), against a scripted
robot: bounded by the robot's limits, stopped on a fault, a tilt or Ctrl-C, and never left
driving (zero setpoint, then balance; idle when balance is refused), telemetry rate put
back."""

from __future__ import annotations

import math
import types

import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.host.experiment import SEGMENTS, duration, run_experiment, schedule
from balbot.host.link import CommandRefused
from balbot.host.teleop import Limits

ROBOT = load()


def test_the_sequence_stays_within_the_robot_limits_and_ends_still() -> None:
    lim = Limits.from_robot(ROBOT)
    ts = [k * 0.005 for k in range(int(duration() / 0.005) + 400)]
    sp = [schedule(t) for t in ts]
    assert max(abs(v) for v, _, _ in sp) <= ROBOT["max_speed"]
    assert max(abs(w) for _, w, _ in sp) <= ROBOT["max_yaw_rate"]
    assert all(lim.knee_min <= k <= lim.knee_max for _, _, k in sp)
    assert schedule(duration() + 0.01) == (0.0, 0.0, 0.0)
    assert schedule(duration() - 0.01) == (0.0, 0.0, 0.0)       # the last segment is still
    assert duration() == pytest.approx(sum(s[0] for s in SEGMENTS))
    assert duration(2.0) == pytest.approx(2 * duration())
    # the chirp: 0.06 m/s amplitude, starting at 0 (a linear chirp's phase by hand)
    start = sum(s[0] for s in SEGMENTS[:5])
    assert schedule(start)[0] == pytest.approx(0.0, abs=1e-12)
    tau = 0.5       # phase 2 pi (0.3 tau + 2.2 tau^2 / 10)
    assert schedule(start + tau)[0] == pytest.approx(
        0.06 * math.sin(2 * math.pi * (0.3 * tau + 2.2 * tau * tau / 10)))
    # every kind of excitation is there
    assert any(v > 0.1 for v, _, _ in sp) and any(v < -0.1 for v, _, _ in sp)
    assert any(w > 0.5 for _, w, _ in sp) and any(w < -0.5 for _, w, _ in sp)
    assert any(k > 0.02 for _, _, k in sp)


class FakeRobot:
    """Telemetry frames every 5 ms of robot time; ``script(t, frame)`` edits a frame or
    raises (KeyboardInterrupt as Ctrl-C would)."""

    def __init__(self, script=lambda t, f: None, refuse_balance: bool = False) -> None:
        self.info = types.SimpleNamespace(control_rate_hz=200, mode=P.Mode.BALANCE)
        self.calls: list[tuple] = []
        self.mode = P.Mode.BALANCE
        self.rate = 50.0
        self.t_us = 1_000_000
        self.script = script
        self.refuse_balance = refuse_balance

    def param_get(self, name, timeout=1.0):
        return types.SimpleNamespace(value=self.rate)

    def param_set(self, name, value, timeout=1.0):
        self.calls.append(("param_set", name, value))
        self.rate = value

    def current_controller(self, timeout=1.0):
        return 0

    def set_mode(self, name, controller=None, timeout=1.0):
        self.calls.append(("mode", name))
        if name == "balance" and self.refuse_balance and self.mode == P.Mode.TELEOP:
            raise CommandRefused("refused", "not_upright")
        self.mode = getattr(P.Mode, name.upper())

    def send_setpoint(self, v, w, knee=0.0):
        self.calls.append(("sp", v, w, knee))

    def read_telemetry(self, timeout=0.5):
        if timeout == 0:             # nothing queued: one frame per wait
            return None
        self.t_us += 5000
        f = {"t_us": self.t_us, "mode": self.mode, "faults": 0, "pitch": 0.0, "roll": 0.0}
        self.script(self.t_us * 1e-6, f)
        return f


def _tail_is_stopped(robot: FakeRobot) -> None:
    names = [c[0] for c in robot.calls]
    last_sp = max(i for i, n in enumerate(names) if n == "sp")
    assert robot.calls[last_sp] == ("sp", 0.0, 0.0, 0.0)
    assert robot.calls[-1] == ("param_set", "telemetry_rate_hz", 50.0)   # put back
    assert ("param_set", "telemetry_rate_hz", 200.0) in robot.calls       # every period


def test_a_full_run_ends_still_and_balancing() -> None:
    r = FakeRobot()
    res = run_experiment(r, scale=0.5)
    assert res.stopped == "" and res.ended_in == "balance"
    assert res.seconds == pytest.approx(duration(0.5), abs=0.01)
    assert len(res.sent) == pytest.approx(duration(0.5) / 0.005, abs=2)
    _tail_is_stopped(r)
    assert r.mode == P.Mode.BALANCE


def test_ctrl_c_stops_the_robot_and_keeps_what_was_done() -> None:
    def interrupt(t, f):
        if t > 1.0 + 3.0:            # 3 s in: driving at +0.15 m/s
            raise KeyboardInterrupt

    r = FakeRobot(interrupt)
    res = run_experiment.__globals__["ExperimentResult"]()
    with pytest.raises(KeyboardInterrupt):
        run_experiment(r, result=res)
    assert res.sent and res.sent[-1][1] != 0.0       # it was driving when interrupted
    _tail_is_stopped(r)
    assert r.mode == P.Mode.BALANCE


@pytest.mark.parametrize("edit, why", [
    (lambda f: f.update(faults=1), "fault"),
    (lambda f: f.update(pitch=math.radians(25)), "tilt 25.0 deg > 20"),
    (lambda f: f.update(mode=P.Mode.IDLE), "left teleop"),
])
def test_a_fault_tilt_or_mode_change_stops_it(edit, why) -> None:
    def script(t, f):
        if t > 3.0:
            edit(f)

    r = FakeRobot(script)
    res = run_experiment(r)
    assert why in res.stopped
    assert res.seconds < 2.1
    _tail_is_stopped(r)


def test_a_robot_that_refuses_balance_is_left_idle() -> None:
    r = FakeRobot(lambda t, f: f.update(pitch=math.radians(40)) if t > 2.0 else None,
                  refuse_balance=True)
    res = run_experiment(r)
    assert "tilt" in res.stopped and res.ended_in == "idle" and r.mode == P.Mode.IDLE
    _tail_is_stopped(r)
