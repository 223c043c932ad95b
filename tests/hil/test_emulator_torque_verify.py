"""A lost torque-on (issue 22): torque-on is a sync write with no status packet, so the
firmware reads Torque Enable (address 64) back, from the period after it was switched on
(the wheels first) and then one pair every 4 control periods, and sends it again. Outcome:
`--fault torque-lost:id=1` (the left wheel never hears the arming packet) leaves that wheel
limp for at most 3 periods (arming, read-back, re-send: the bus-drop test's limit), and the
robot keeps balancing.
Robot time only (truth records every 1 ms)."""

from __future__ import annotations

import math

import pytest
from balbot.codegen.robot import load

pytestmark = pytest.mark.hil
ROBOT = load()
T_US = int(1e6 / ROBOT["control_rate_hz"])


def test_a_lost_torque_on_is_read_back_and_resent_within_a_few_periods(session) -> None:
    s = session(record_every_us=1000)
    robot = s.connect()
    s.truth.fault("torque-lost:id=1")          # wheel_id_left = 1 (robot.toml)
    t0 = s.t_us
    s.call(robot.set_mode, "balance")
    s.run(1.5)
    recs = [r for r in s.records() if r["t_us"] >= t0]
    armed = next(r for r in recs if r["torque_enable"][1] == 1)      # the right wheel took it
    left = next(r for r in recs if r["torque_enable"][0] == 1)
    assert armed["torque_enable"][0] == 0, "test premise: the left wheel missed torque-on"
    assert left["t_us"] - armed["t_us"] <= 3 * T_US, left["t_us"] - armed["t_us"]
    end = recs[-1]
    assert end["torque_enable"] == [1, 1, 1, 1] and abs(end["pitch"]) < math.radians(5)
