"""The emulated OpenCR's timing model, in-process (hil.world over the C library): bus
transfer times, actuation latency, a silent servo's timeout."""

from __future__ import annotations

from pathlib import Path

import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.hil.world import World, parse_fault

from tests.hil.harness import BOOT_S, BOOT_US

pytestmark = pytest.mark.hil
ROBOT = load()
T_US = int(1e6 / ROBOT["control_rate_hz"])
BYTE_US = 10e6 / ROBOT["dxl_baud"]          # 8N1
READ_US = (18 + 4 * 19) * BYTE_US           # Sync Read of 8 bytes from 4 servos
WRITE_US = 2 * (14 + 2 * 5) * BYTE_US       # two Sync Writes of 4 bytes to 2 servos
TORQUE_US = (14 + 4 * 2) * BYTE_US          # Sync Write of Torque Enable to 4 servos
# idle, every 8th step (issue 22): Sync Read of the set-up RAM items of a pair, the wheels'
# gains (4 B) or the knees' profiles (8 B): 14 + 2 instruction, 2 x (11 + n) status
SETUP_READ_US = {n: (16 + 2 * (11 + n)) * BYTE_US for n in (4, 8)}
# With the wheels off (idle, faults) the core writes zero goals every period and re-sends
# torque-off every 100 ms: a period costs the goal writes, sometimes the torque write too.


def _balancing(lib: Path) -> World:
    w = World.create(ROBOT, lib=lib, private=True, seed=1)
    # the firmware starts after the IMU calibration (BOOT_US); arming waits att_settle_s
    # (0.25 s) of a steady attitude estimate
    w.run_until(BOOT_US + 400_000)
    w.host_rx(P.encode(P.ModeMsg(mode=P.Mode.BALANCE, controller=0), 1))
    return w


def test_goals_reach_the_plant_actuation_latency_after_the_sample(emu_lib: Path) -> None:
    w = _balancing(emu_lib)
    # a control step starts here: the grid starts at balbot_init, before its Bus Watchdog
    # write delays the first poll
    t_step = BOOT_US + 200 * T_US
    w.run_until(t_step + 2_000)
    st = w.stats()
    # the step read the servos (sample at t_step), then wrote over the bus
    assert st["last_goal_write_us"] == t_step + round(READ_US + WRITE_US)
    # the goals in use now were written one period earlier and applied exactly latency after
    # their sample: the plant step starting at t_step
    latency = round(ROBOT["actuation_latency"] * 1e6)
    assert st["last_goal_apply_us"] == t_step - T_US + latency
    w.run_until(t_step + latency + 1)
    assert w.stats()["last_goal_apply_us"] == t_step + latency


def test_a_silent_servo_costs_the_bus_timeout_in_each_group_read(emu_lib: Path) -> None:
    w = World.create(ROBOT, lib=emu_lib, private=True, seed=1, bus_timeout_us=1000)
    w.fault(parse_fault(f"servo-missing:id=4,at={BOOT_S + 0.5}", ROBOT))
    w.run_until(BOOT_US + 1_000_000)
    tel = [f.msg for f in P.Decoder().feed(w.host_tx()) if f.msg.NAME == "telemetry"]
    before = [t for t in tel if t.t_us < BOOT_US + 500_000][-1]
    after = [t for t in tel if t.t_us > BOOT_US + 510_000 and t.faults & P.Fault.MOTOR_MISSING]
    extra = {0, round(TORQUE_US)} | {round(v) for v in SETUP_READ_US.values()}
    assert before.loop_time_us - round(READ_US + WRITE_US) in extra
    # the firmware backs off: most periods skip the read; those that read wait the packet
    # timeout (issue 22: HAL_MOTORS_READ_TIMEOUT_MS = 2, in millis() ticks: it fires 2..3 ms
    # after the request) and stop there, as the OpenCR's layer does
    slowest = max(t.loop_time_us for t in after)
    request = 18 * BYTE_US
    assert request + 2000 + WRITE_US < slowest <= request + 3000 + WRITE_US + TORQUE_US + 1
    assert w.stats()["bus_timeouts"] >= 1
