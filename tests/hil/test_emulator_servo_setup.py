"""Servo set-up and servo reboots (issue 22). balbot_init sets every servo up
(hal_motors_setup: ping, Model Number 1020, Firmware Version, Operating Mode, Drive Mode,
Velocity Limit (44), position limits, then the wheels' Velocity I/P gains (76/78) and the
knees' Profile Acceleration/Velocity (108/112) written and read back); a wrong one refuses
to arm with hello_reply naming the servo and what is wrong. A servo that reboots (a
brownout, a Reboot) comes back with its RAM area at the e-manual's defaults (torque off,
Velocity P/I 100/1920, profiles 0): the firmware finds it (the set-up items read back as
the defaults), stops the robot with fault servo_setup, refuses to arm until idle has set it
up again and verified it, and counts it in hello_reply.servo_reboots (`balbot info`).
Oracles: robot.toml's values, the XM430 e-manual's addresses and initial values
(codegen/xm430.toml). Robot time only."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.common import xm430
from balbot.hil.world import World, parse_fault, record_dict

from tests.hil.harness import BOOT_US

pytestmark = pytest.mark.hil
ROBOT = load()
T_US = int(1e6 / ROBOT["control_rate_hz"])
WHEEL_L, KNEE_L = 0, 2


def _world(lib: Path, faults: tuple[str, ...] = ()) -> World:
    w = World.create(ROBOT, lib=lib, private=True, seed=3, record_every_us=1000)
    for f in faults:
        w.fault(parse_fault(f, ROBOT))
    w.run_until(BOOT_US + 400_000)      # booted, sensing, attitude settled
    w.host_tx()
    return w


def _frames(w: World) -> list[Any]:
    return [f.msg for f in P.Decoder().feed(w.host_tx())]


def _hello(w: World) -> Any:
    w.host_rx(P.encode(P.HelloMsg(protocol_version=P.PROTOCOL_VERSION, spec_hash=P.SPEC_HASH), 9))
    w.run_until(w.t_us + 20_000)
    return next(m for m in _frames(w) if m.NAME == "hello_reply")


def _mode(w: World, mode: int) -> Any:
    """Ask for a mode; the ack or nack."""
    w.host_rx(P.encode(P.ModeMsg(mode=mode, controller=0), 7))
    w.run_until(w.t_us + 20_000)
    return next(m for m in _frames(w) if m.NAME in ("ack", "nack"))


def _u16(w: World, role: int, addr: int) -> int:
    return int.from_bytes(w.servo_peek(role, addr, 2), "little")


def _u32(w: World, role: int, addr: int) -> int:
    return int.from_bytes(w.servo_peek(role, addr, 4), "little")


def _set_up_as_robot_toml(w: World) -> None:
    for role in (0, 1):
        assert _u16(w, role, xm430.Addr.VELOCITY_I_GAIN) == ROBOT["velocity_i_gain"]
        assert _u16(w, role, xm430.Addr.VELOCITY_P_GAIN) == ROBOT["velocity_p_gain"]
    for role in (2, 3):
        assert _u32(w, role, xm430.Addr.PROFILE_VELOCITY) == ROBOT["knee_profile_velocity"]
        assert (_u32(w, role, xm430.Addr.PROFILE_ACCELERATION)
                == ROBOT["knee_profile_acceleration"])


def test_boot_sets_every_servo_up_and_verifies_it(emu_lib: Path) -> None:
    w = _world(emu_lib)
    hello = _hello(w)
    assert (hello.servo_setup, hello.servo_setup_id, hello.servo_reboots) == (
        P.ServoSetup.OK, 0, 0)
    assert not hello.faults & P.Fault.SERVO_SETUP
    _set_up_as_robot_toml(w)


def test_a_rebooted_wheel_stops_the_robot_and_it_rearms_only_after_a_new_setup(
        emu_lib: Path) -> None:
    w = _world(emu_lib)
    assert _mode(w, P.Mode.BALANCE).NAME == "ack"
    w.run_until(w.t_us + 1_000_000)
    t0 = w.t_us
    w.fault(parse_fault("servo-reboot:id=1", ROBOT), now=True)
    w.run_until(t0 + 200_000)
    recs = [record_dict(r) for r in w.records() if r.t_us >= t0]
    assert next(r for r in recs if r["t_us"] >= t0 + 2000)["torque_enable"][WHEEL_L] == 0
    # the right wheel is stopped too once the read-back finds the left's defaults: the
    # wheels' Torque Enable every 8 periods, then one period for the set-up read
    off = next(r for r in recs if r["torque_enable"][1] == 0)
    assert off["t_us"] - t0 <= 10 * T_US, off["t_us"] - t0
    assert all(r["torque_enable"][:2] == [0, 0] for r in recs if r["t_us"] >= off["t_us"])
    hello = _hello(w)
    assert (hello.servo_setup, hello.servo_setup_id) == (P.ServoSetup.REBOOTED,
                                                         ROBOT["wheel_id_left"])
    assert hello.faults & P.Fault.SERVO_SETUP
    assert P.servo_setup_summary(hello) == f"servo {int(ROBOT['wheel_id_left'])}: rebooted"
    # its gains are the factory ones: arming is refused, naming why
    assert _u16(w, WHEEL_L, xm430.Addr.VELOCITY_P_GAIN) == 100   # the e-manual's initial value
    nack = _mode(w, P.Mode.BALANCE)
    assert nack.NAME == "nack" and nack.reason == "servo set-up"
    # idle: set up again and verified, counted
    assert _mode(w, P.Mode.IDLE).NAME == "ack"
    w.run_until(w.t_us + 600_000)
    hello = _hello(w)
    assert (hello.servo_setup, hello.servo_reboots) == (P.ServoSetup.OK, 1)
    assert not hello.faults & P.Fault.SERVO_SETUP
    assert P.servo_setup_summary(hello) == "set up (1 reboot recovered)"    # balbot info
    _set_up_as_robot_toml(w)
    assert _mode(w, P.Mode.BALANCE).NAME == "ack"
    w.run_until(w.t_us + 1_000_000)
    last = record_dict(w.snapshot())
    assert last["torque_enable"] == [1, 1, 1, 1] and abs(last["pitch"]) < 0.1


def test_a_brownout_while_idle_is_found_before_arming(emu_lib: Path) -> None:
    w = _world(emu_lib)
    w.fault(parse_fault("servo-brownout", ROBOT), now=True)
    w.run_until(w.t_us + 100_000)   # idle: the set-up items read back every 8 periods
    hello = _hello(w)
    # found, and idle already set it up again (at most SETUP_RETRY_US = 0.5 s later)
    assert hello.servo_setup in (P.ServoSetup.REBOOTED, P.ServoSetup.OK)
    w.run_until(w.t_us + 600_000)
    hello = _hello(w)
    assert (hello.servo_setup, hello.servo_reboots) == (P.ServoSetup.OK, 1)
    _set_up_as_robot_toml(w)


@pytest.mark.parametrize("fault, verdict, servo", [
    ("servo-model:id=3,model=1030", P.ServoSetup.WRONG_MODEL, "knee_id_left"),   # XM430-W210
    ("servo-velocity-limit:id=2,value=100", P.ServoSetup.VELOCITY_LIMIT_LOW, "wheel_id_right"),
])
def test_a_wrong_servo_at_boot_refuses_to_arm_naming_it(emu_lib: Path, fault: str,
                                                        verdict: int, servo: str) -> None:
    w = _world(emu_lib, (fault,))
    hello = _hello(w)
    assert (hello.servo_setup, hello.servo_setup_id) == (verdict, ROBOT[servo])
    assert hello.faults & P.Fault.SERVO_SETUP
    nack = _mode(w, P.Mode.BALANCE)
    assert nack.NAME == "nack" and nack.reason == "servo set-up"
    w.run_until(w.t_us + 1_000_000)             # idle retries: still wrong, still refused
    assert _hello(w).servo_setup == verdict
    assert all(r.torque_enable[0] == 0 for r in w.records())


def test_a_servo_left_in_position_mode_is_set_to_velocity_mode(emu_lib: Path) -> None:
    w = _world(emu_lib, ("servo-mode:id=1,mode=3",))
    assert _hello(w).servo_setup == P.ServoSetup.OK
    assert w.servo_peek(WHEEL_L, xm430.Addr.OPERATING_MODE, 1)[0] == (
        xm430.OPERATING_MODES["velocity"])
    assert _mode(w, P.Mode.BALANCE).NAME == "ack"


def test_balbot_info_names_the_wrong_servo(emu_lib: Path, capsys) -> None:
    """`balbot emulate --fault servo-model:id=3,...`: `balbot info` says which servo and
    what is wrong; `balbot mode balance` is refused with the reason."""
    from balbot.cli.main import main
    from balbot.hil.truth import EmulatorProcess

    with EmulatorProcess(speed="max", seed=3, lib=emu_lib,
                         faults=["servo-model:id=3,model=1030"]) as emu:
        assert main(["info", "--json", "--port", emu.port]) == 0
        info = json.loads(capsys.readouterr()[0])
        assert info["servos"] == "servo 3: not an XM430-W350"
        assert info["servo_setup"] == "wrong_model" and "servo_setup" in info["faults"]
        code = main(["mode", "balance", "--port", emu.port])
        out, err = capsys.readouterr()
        assert code != 0 and "servo set-up" in out + err


def test_an_overload_shutdown_is_cleared_by_an_automatic_reboot_in_idle(emu_lib: Path) -> None:
    """Hardware Error Status latches (torque off) until a Reboot instruction (e-manual);
    in idle the firmware sends one, sets the servo up again, and the robot may re-arm."""
    w = _world(emu_lib)
    assert _mode(w, P.Mode.BALANCE).NAME == "ack"
    w.run_until(w.t_us + 500_000)
    w.fault(parse_fault("servo-stall:id=1", ROBOT), now=True)
    w.run_until(w.t_us + 300_000)
    assert _hello(w).faults & P.Fault.MOTOR_ERROR
    assert w.servo_peek(WHEEL_L, xm430.Addr.HARDWARE_ERROR_STATUS, 1)[0] != 0
    assert _mode(w, P.Mode.BALANCE).NAME == "nack"          # latched: no re-arming
    assert _mode(w, P.Mode.IDLE).NAME == "ack"
    w.run_until(w.t_us + 300_000)
    assert w.servo_peek(WHEEL_L, xm430.Addr.HARDWARE_ERROR_STATUS, 1)[0] == 0
    hello = _hello(w)
    assert (hello.servo_setup, hello.servo_reboots) == (P.ServoSetup.OK, 1)
    assert not hello.faults & (P.Fault.MOTOR_ERROR | P.Fault.SERVO_SETUP)
    _set_up_as_robot_toml(w)
