"""`balbot bringup` against emulated robots built wrong on purpose (`--build-error`, issue 20):
each error is found, what can be fixed is fixed (live parameters committed, servo IDs and
bauds rewritten on the bus), and afterwards the robot balances and tracks the paper's circle
to a true error below 1 cm; a foreign servo is named and bringup fails; a robot built right
passes untouched (exit 0)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
from typing import Any

import pytest
from balbot.codegen.orientation import ORIENTATIONS, index_of
from balbot.codegen.robot import load
from balbot.hil.truth import TruthClient
from balbot.host.bringup import bringup
from balbot.host.errors import ParamError
from balbot.host.link import Robot

from tests.hil.harness import Session

pytestmark = pytest.mark.slow
ROBOT = load()
LOOKAHEAD_S = 0.6


def _circle(s: Session) -> dict[str, Any]:
    # as tests/hil/test_calibrate.py: lockstep on track's own progress
    r = s.host_process([sys.executable, "-m", "balbot.cli.main", "track", "--port", s.emu.port,
                        "--truth", s.emu.truth_path, "--trajectory", "circle", "--duration",
                        "30", "--rate", "20", "--lookahead", str(LOOKAHEAD_S)],
                       lookahead_s=LOOKAHEAD_S, wall_timeout=900)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _bringup(s: Session) -> tuple[Any, list[str]]:
    """host.bringup in a thread of this process (the SDK's latency timer raised by the
    dxl_latency fixture: its timeouts are wall clock), the emulator in lockstep with it;
    the emulator's hands on their own truth connection."""
    from balbot.cli.commands.bringup import _Emulator

    lines: list[str] = []
    box: dict[str, Any] = {}

    def target() -> None:
        try:
            with Robot.connect(s.emu.port, timeout=5.0) as robot, \
                    TruthClient(s.emu.truth_path) as truth:
                box["rep"] = bringup(robot, _Emulator(truth), nominal=ROBOT,
                                     dxl_port=s.emu.dxl_port, yes=True, log=lines.append,
                                     timeout=5.0)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the test thread
            box["error"] = exc

    th = threading.Thread(target=target, daemon=True)
    th.start()
    s.lockstep(lambda: not th.is_alive(), margin_s=None, wall_timeout=600, what="bringup")
    th.join(5.0)
    if "error" in box:
        raise box["error"]
    return box["rep"], lines


def _params(s: Session, *names: str) -> dict[str, float]:
    robot = s.connect()
    out = {n: s.call(robot.param_get, n, timeout=5.0).value for n in names}
    robot.close()
    s.robot = None
    return out


# each build error, what bringup must find (a word of the finding) and the live parameters
# it must leave, from the error alone: a reversed left wheel's sign is -(+1) (robot.toml
# wheel_dir_left = 1); the board turned by yaw about z: body x is board -y at 90 deg
# (hand: the board's x points left, along body y, so body x = -board y)
CASES = [
    ("wheel-reversed:side=left", "left wheel mounted the other way",
     {"wheel_dir_left": -1.0, "wheel_dir_right": -1.0}),
    ("wheel-reversed:side=right", "right wheel mounted the other way",
     {"wheel_dir_left": 1.0, "wheel_dir_right": 1.0}),
    ("wheel-ids-swapped", "wheel IDs swapped", {"wheel_dir_left": 1.0, "wheel_dir_right": -1.0}),
    ("board-rotated:yaw=90", "board mounted turned",
     {"imu_orientation": float(index_of(((0, -1, 0), (1, 0, 0), (0, 0, 1))))}),
    ("board-rotated:yaw=180", "board mounted turned",
     {"imu_orientation": float(index_of(((-1, 0, 0), (0, -1, 0), (0, 0, 1))))}),
    ("board-rotated:yaw=270", "board mounted turned",
     {"imu_orientation": float(index_of(((0, 1, 0), (-1, 0, 0), (0, 0, 1))))}),
    ("board-rotated:roll=180", "board mounted turned",     # upside down: y and z flip
     {"imu_orientation": float(index_of(((1, 0, 0), (0, -1, 0), (0, 0, -1))))}),
    ("knee-offset:side=right,ticks=120", "right knee zero +120",
     {"knee_zero_ofs_right": 120.0, "knee_zero_ofs_left": 0.0}),
    ("servo-baud:id=3,baud=57600", "at 57600 bit/s", {}),
]


def _bringup_cli(s: Session) -> subprocess.CompletedProcess[str]:
    """`balbot bringup --truth SOCKET --yes` in its own process, in lockstep with what it has
    read (it listens between its steps without sending, as calibrate: margin_s=None); the
    SDK's latency timer raised (its timeouts are wall clock, dxl_latency's reason)."""
    return s.host_process([sys.executable, "-m", "balbot.cli.main", "bringup", "--port",
                           s.emu.port, "--truth", s.emu.truth_path, "--yes",
                           "--dxl-latency-ms", "100"], margin_s=None, wall_timeout=600)


def _line(out: str, key: str) -> str:
    return next(ln for ln in out.splitlines() if ln.startswith(key + ": "))[len(key) + 2:]


@pytest.mark.timeout(2400)
@pytest.mark.parametrize("spec,finding,params", CASES, ids=[c[0] for c in CASES])
def test_bringup_finds_and_fixes_then_the_circle_is_tracked(session, spec: str, finding: str,
                                                           params: dict[str, float]) -> None:
    assert len(ORIENTATIONS) == 24
    s = session(seed=1, extra=["--build-error", spec])
    r = _bringup_cli(s)
    assert r.returncode == 0, (r.stdout, r.stderr)
    found, changed = _line(r.stdout, "found"), _line(r.stdout, "changed")
    assert finding in found, r.stdout
    assert changed != "nothing", r.stdout
    # what was set is stored (param commit), and what is on the robot now
    assert ("live parameters committed" in r.stdout) == (
        any(v != ROBOT[k] for k, v in params.items())), r.stdout
    if params:
        assert _params(s, *params) == params
    # back on the floor, idle: the knees hold what the (fixed) zero says is nominal, so the
    # body stands level (a knee 120 ticks = 10.5 deg off changes its leg, 2 x 0.1 m x
    # sin(knee / 2) at 90 deg, by 0.1 x cos 45 deg x 0.184 rad = 13 mm: 3.7 deg of roll over
    # the 0.2 m track)
    s.step(1.0)
    assert abs(s.truth.snapshot()["roll"]) < math.radians(0.5)
    after = _circle(s)
    print(f"{spec}: found {found}; changed {changed}; circle true error "
          f"{1000 * after['final_position_error_m']:.2f} mm, max pitch "
          f"{after['max_pitch_deg']:.2f} deg")
    assert not after["fell"]
    assert after["final_position_error_m"] < 0.01, after


@pytest.mark.timeout(1200)
def test_a_foreign_servo_is_named_and_bringup_fails(session, dxl_latency) -> None:
    # XL430-W250 is model 1060 (e-manual); the robot's servos are XM430-W350 (1020)
    s = session(seed=1, extra=["--build-error", "servo-model:id=2,model=1060"])
    rep, lines = _bringup(s)
    assert not rep.ok
    assert any("ID 2" in u and "XL430-W250" in u for u in rep.unfixable), rep.unfixable


@pytest.mark.timeout(1200)
def test_a_robot_built_right_passes_untouched(session) -> None:
    s = session(seed=1)
    r = s.host_process([sys.executable, "-m", "balbot.cli.main", "bringup", "--port",
                        s.emu.port, "--truth", s.emu.truth_path, "--yes"], margin_s=None,
                       wall_timeout=600)
    assert r.returncode == 0, r.stderr
    assert "found: nothing" in r.stdout and "changed: nothing" in r.stdout, r.stdout
    # a step line per step, each saying what it does
    assert [ln.split("]")[0] for ln in r.stderr.splitlines() if ln.startswith("[")] == \
        [f"[{i}/5" for i in range(1, 6)], r.stderr


@pytest.mark.timeout(600)
def test_how_the_robot_is_built_changes_only_in_mode_idle(session) -> None:
    # a wheel's sign flipped while balancing would be positive feedback at once
    s = session(seed=1)
    robot = s.connect()
    s.call(robot.set_mode, "balance", timeout=5.0)
    for name, value in (("wheel_dir_left", -1.0), ("imu_orientation", 10.0),
                        ("knee_zero_ofs_left", 50.0)):
        with pytest.raises(ParamError, match="mode idle only"):
            s.call(robot.param_set, name, value, timeout=5.0)
    s.call(robot.set_mode, "idle", timeout=5.0)
    assert s.call(robot.param_set, "wheel_dir_left", -1.0, timeout=5.0).value == -1.0


@pytest.mark.timeout(2400)
def test_five_build_errors_at_once(session, dxl_latency) -> None:
    # the left wheel's servo (mounted the other way) with the right's ID, the board turned
    # 270 deg, a knee off, a servo at another baud: found in one pass, all fixed
    errors = ["wheel-ids-swapped", "wheel-reversed:side=left", "board-rotated:yaw=270",
              "knee-offset:side=left,ticks=-80", "servo-baud:id=4,baud=115200"]
    s = session(seed=1, extra=[a for e in errors for a in ("--build-error", e)])
    rep, lines = _bringup(s)
    assert rep.ok, (rep.unfixable, lines)
    assert len(rep.found) == 5, rep.found
    # body x = board +y, y = board -x at 270 deg (hand: board x points right, -body y)
    assert _params(s, "wheel_dir_left", "imu_orientation", "knee_zero_ofs_left") == {
        "wheel_dir_left": -1.0, "knee_zero_ofs_left": -80.0,
        "imu_orientation": float(index_of(((0, 1, 0), (-1, 0, 0), (0, 0, 1))))}
    after = _circle(s)
    print(f"five build errors: circle true error {1000 * after['final_position_error_m']:.2f} "
          "mm")
    assert not after["fell"] and after["final_position_error_m"] < 0.01, after
