"""A silent servo costs at most one control period (issue 22). The DynamixelSDK's own
packet timeout for the sync read is (11 + 8) x 4 byte times + 2 x 4 ms + 2 ms = 10.76 ms at
1 Mbit/s (protocol2_packet_handler.cpp syncReadTx, port_handler_arduino.cpp), counted in
millis(): 11-12 ms, more than two 5 ms periods. The OpenCR layer sets it to
HAL_MOTORS_READ_TIMEOUT_MS (2 ms, fires 2-3 ms after the request) and stops the group read
at the silent servo, as the emulator now does too. Outcome: every control step with the
servo gone fits in one period, no overrun is counted, and the robot stops safely with
motor_missing (tests/hil/test_emulator_safety.py). Robot time only."""

from __future__ import annotations

import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P

from tests.hil.harness import balancing

pytestmark = pytest.mark.hil
ROBOT = load()
T_US = int(1e6 / ROBOT["control_rate_hz"])


def test_a_silent_wheel_costs_less_than_one_control_period(session) -> None:
    s = balancing(session, record_every_us=1000)
    t0 = s.t_us
    s.truth.fault("servo-missing:id=1")       # the left wheel: the first answer of the read
    s.run(1.0)
    tel = [t for t in s.drain() if t["t_us"] > t0 + 20_000]
    assert tel and all(t["faults"] & P.Fault.MOTOR_MISSING for t in tel)
    # the reads the back-off still makes (after 8, 16, 32, ... periods) each wait for the
    # timeout; a step that ran past its period would be counted in overruns
    assert s.truth.stats()["bus_timeouts"] >= 4
    assert tel[-1]["overruns"] == tel[0]["overruns"], (tel[0]["overruns"], tel[-1]["overruns"])
    assert max(t["loop_time_us"] for t in tel) < T_US
