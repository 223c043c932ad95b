"""A hung board (issue 22): `--fault hang` stops the firmware's loop as a spinning
HardFault_Handler would (variants/OpenCR/bsp/opencr/stm32f7xx_it.c). Outcome: the wheels'
Bus Watchdog (XM430 address 98, set by the firmware to 5 x 20 ms at boot) stops
them within 150 ms of robot time, the STM32 IWDG (the core's wdg driver, 2 s) resets the
board, and it comes back in mode idle with every servo limp. Robot time only (truth
records every 1 ms, the emulator's counters)."""

from __future__ import annotations

import pytest
from balbot.common import protocol as P
from balbot.host.link import Robot

from tests.hil.harness import balancing

pytestmark = pytest.mark.hil


def test_a_hung_board_stops_its_wheels_and_resets_into_idle(session) -> None:
    s = balancing(session, record_every_us=1000)
    robot = s.robot
    assert robot is not None
    s.call(robot.set_mode, "teleop")
    s.run(1.5, each=lambda t: robot.send_setpoint(0.25, 0.0), period_s=0.02)
    before = s.records()[-1]
    assert before["v"] > 0.1 and any(abs(u) > 0 for u in before["u"][:2])
    s.truth.fault("hang")
    for _ in range(350):            # 3.5 s of robot time; no host traffic (the board hangs)
        s.step(0.01)
    st = s.truth.stats()
    hang_us = st["hang_us"]
    recs = [r for r in s.records() if r["t_us"] >= hang_us]
    stop = next(r for r in recs if r["u"][0] == 0.0 and r["u"][1] == 0.0)
    # 100 ms of bus silence (5 x 20 ms) + at most one 1 ms record: within 150 ms
    assert stop["t_us"] - hang_us <= 150_000, stop["t_us"] - hang_us
    assert st["bus_watchdog_trips"] >= 2
    # no wheel commanded 1 s after the hang (the runaway the issue names)
    late = [r for r in recs if r["t_us"] >= hang_us + 1_000_000]
    assert late and all(r["u"][0] == 0.0 and r["u"][1] == 0.0 for r in late)
    # the IWDG (2 s without a refresh) reset the board; it booted into idle, servos limp
    assert st["board_resets"] == 1
    assert all(t == 0 for t in recs[-1]["torque_enable"])
    robot.close()
    s.robot = s.call(Robot.connect, s.emu.port, timeout=5.0)
    assert s.robot.info.mode == P.Mode.IDLE
