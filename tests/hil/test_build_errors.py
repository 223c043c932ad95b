"""The emulator built wrong on purpose (`--build-error`, hil/world.py World.build_error) and
its bring-up stand (World.stand / hand / tilt), against numbers from outside the code: the
XM430 e-manual (4096 ticks a turn, 0.229 rev/min per velocity unit, Baud Rate index 1 =
57600, Model Number 1060 = XL430-W250), robot.toml read directly (IDs, knee_zero_ticks), and
the geometry of a turned board worked by hand."""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from balbot.hil.world import BuildError, World, parse_build_error

from balbot.paths import PACKAGE_ROOT

TOML = tomllib.loads((PACKAGE_ROOT / "codegen" / "robot.toml").read_text())
MOTOR = TOML["motor"]
ZERO = TOML["knee"]["knee_zero_ticks"]["value"]
TICKS_PER_RAD = 4096 / (2 * math.pi)           # e-manual: 4096 ticks a turn
UNITS_PER_RAD_S = 60 / (2 * math.pi) / 0.229   # e-manual: 0.229 rev/min per unit


def _world(emu_lib: Path, *errors: str) -> World:
    w = World.create(lib=emu_lib, private=True, seed=1)
    for e in errors:                 # built so before power-on
        w.build_error(e)
    w.run_until(2_000_000)
    return w


def _turn_left_wheel(w: World) -> tuple[int, int]:
    """On the stand, the left wheel turned forward at 1 rad/s for 1 s: its table's present
    position change and present velocity mid-turn."""
    w.stand(True)
    w.run_until(w.t_us + 100_000)
    p0 = w.snapshot().present_position[0]
    w.hand("wheel", "left", 1.0, rate=1.0)
    w.run_until(w.t_us + 500_000)
    vel = w.snapshot().present_velocity[0]
    w.run_until(w.t_us + 500_000)
    return w.snapshot().present_position[0] - p0, vel


def test_a_hand_turns_a_free_wheel_on_the_stand(emu_lib: Path) -> None:
    w = _world(emu_lib)
    dpos, vel = _turn_left_wheel(w)
    # 1 rad: 651.9 ticks (the held rate is set after each plant step: a step's lag less)
    assert dpos == pytest.approx(TICKS_PER_RAD, abs=8)
    assert vel == pytest.approx(UNITS_PER_RAD_S, abs=1.0)     # 41.7 units
    s = w.snapshot()
    assert (s.truth[0], s.truth[1], s.truth[3]) == (0.0, 0.0, 0.0)   # the body held


def test_a_reversed_wheel_reads_its_forward_turn_negative(emu_lib: Path) -> None:
    dpos, vel = _turn_left_wheel(_world(emu_lib, "wheel-reversed:side=left"))
    assert dpos == pytest.approx(-TICKS_PER_RAD, abs=8)
    assert vel == pytest.approx(-UNITS_PER_RAD_S, abs=1.0)


def test_a_knee_a_spline_off_reads_the_offset_at_rest(emu_lib: Path) -> None:
    w = _world(emu_lib, "knee-offset:side=right,ticks=120")
    w.stand(True)
    w.hand("knee", "right", 0.5)        # held at the nominal angle
    w.run_until(w.t_us + 200_000)
    pos = list(w.snapshot().present_position)
    assert pos[3] == ZERO + 120 and pos[2] == ZERO


def test_servo_tables_built_wrong(emu_lib: Path) -> None:
    w = _world(emu_lib, "wheel-ids-swapped", "servo-baud:id=3,baud=57600",
               "servo-model:id=4,model=1060")
    ids = [w.servo_peek(r, 7, 1)[0] for r in range(4)]        # ID, address 7
    assert ids == [MOTOR["wheel_id_right"], MOTOR["wheel_id_left"], MOTOR["knee_id_left"],
                   MOTOR["knee_id_right"]]
    assert w.servo_peek(2, 8, 1)[0] == 1                      # Baud Rate 1: 57600
    assert int.from_bytes(w.servo_peek(3, 0, 2), "little") == 1060


def test_a_board_turned_90_deg_reports_a_forward_tilt_as_its_roll(emu_lib: Path) -> None:
    w = _world(emu_lib, "board-rotated:yaw=90")
    w.stand(True)
    w.tilt(math.radians(30))
    w.run_until(w.t_us + 100_000)
    roll, pitch = w.snapshot().imu[:2]
    right = _world(emu_lib)
    right.stand(True)
    right.tilt(math.radians(30))
    right.run_until(right.t_us + 100_000)
    right_roll, right_pitch = right.snapshot().imu[:2]
    # board x = body y, board y = -body x: up (-0.5, 0, 0.866) in the body is (0, 0.5,
    # 0.866) on the board: roll atan2(0.5, 0.866) = +30 deg, pitch 0; a board mounted
    # right reads it as pitch 30 (both the filter's, ~1 deg from the accelerometer 0.1 m
    # above the axle settling after the tilt)
    assert roll == pytest.approx(30.0, abs=1.5) and pitch == pytest.approx(0.0, abs=0.5)
    assert right_pitch == pytest.approx(30.0, abs=1.5) and right_roll == pytest.approx(0, abs=0.5)
    assert roll == pytest.approx(right_pitch, abs=0.3)


@pytest.mark.parametrize("spec", ["wheel-reversed:side=middle", "board-rotated:yaw=45",
                                  "knee-offset:side=left,ticks=1.5", "servo-baud:id=1,baud=1234",
                                  "servo-model:id=9", "wheels-on-backwards"])
def test_bad_build_error_specs_are_refused_before_the_library(spec: str) -> None:
    from balbot.codegen.robot import load
    with pytest.raises(BuildError):
        parse_build_error(spec, load())


def _cli(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "balbot.cli.main", *argv], capture_output=True,
                          text=True, timeout=300)


def test_emulate_refuses_a_bad_build_error_in_one_line() -> None:
    r = _cli("emulate", "--build-error", "board-rotated:yaw=45")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "board-rotated" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_bringup_refuses_a_missing_truth_socket(tmp_path: Path) -> None:
    r = _cli("bringup", "--port", "/dev/null", "--truth", str(tmp_path / "none.sock"))
    assert r.returncode != 0
    assert "Traceback" not in r.stderr and "truth socket" in r.stderr


def test_emulate_ctl_puts_the_robot_on_the_stand_and_back(session) -> None:
    s = session(seed=1)
    s.step(2.0)
    r = _cli("emulate-ctl", "--truth", s.emu.truth_path, "place", "--stand")
    assert r.returncode == 0 and "on the stand" in r.stdout, r.stderr
    s.truth.request("hand", what="wheel", side="right", seconds=0.5, rate=2.0)
    p0 = s.truth.snapshot()["present_position"][1]
    s.step(0.5)
    snap = s.truth.snapshot()
    # 2 rad/s for 0.5 s: 1 rad of the right wheel, 651.9 ticks on a servo mounted mirrored
    # (robot.toml wheel_dir_right = -1: forward is its negative turn); the body stayed
    assert snap["present_position"][1] - p0 == pytest.approx(-TICKS_PER_RAD, abs=15)
    s.step(0.5)       # let go: the free wheel coasts on (no floor to stop it)
    assert s.truth.snapshot()["present_position"][1] - p0 < -TICKS_PER_RAD - 50
    assert (snap["x"], snap["y"], snap["pitch"]) == (0.0, 0.0, 0.0)
    r = _cli("emulate-ctl", "--truth", s.emu.truth_path, "place", "--pitch", "5")
    assert r.returncode == 0 and "stand" not in r.stdout, r.stdout
    s.step(1.0)
    # on the floor again, idle, 5 deg forward: nothing holds it, it tips on (0.087 rad)
    assert s.truth.snapshot()["pitch"] > 0.2
