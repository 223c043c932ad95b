"""Teleop: the key map (pure), terminal decoding, the send loop on a fake clock, and the
command end to end against the fake robot with keys read line by line."""

from __future__ import annotations

import io
import math
import os
import termios
import time
from typing import Any

import pytest
from balbot.cli.main import main
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.host.teleop import (
    HELP,
    Limits,
    LineKeys,
    Setpoint,
    TtyKeys,
    apply_key,
    decode_keys,
    drive,
    format_status,
)

from tests.host.fake_robot import FakeRobot

LIM = Limits(v_step=0.05, w_step=0.25, knee_step=0.005, v_max=0.45, w_max=2.0,
             knee_min=-0.05, knee_max=0.05)


def press(*keys: str, state: Setpoint | None = None) -> Setpoint:
    state = state or Setpoint()
    for k in keys:
        state = apply_key(state, k, LIM)
    return state


# --- the key map ------------------------------------------------------------------------
@pytest.mark.parametrize(("keys", "expect"), [
    (("up",), Setpoint(v=0.05)),
    (("up", "up", "down"), Setpoint(v=0.05)),
    (("down",), Setpoint(v=-0.05)),
    (("left",), Setpoint(w=0.25)),          # counter-clockwise is positive
    (("right", "right"), Setpoint(w=-0.5)),
    (("pgup",), Setpoint(knee=0.005)),
    (("u", "u", "d"), Setpoint(knee=0.005)),
    (("pgdn",), Setpoint(knee=-0.005)),
    (("x", "F1", "?"), Setpoint()),         # unknown keys change nothing
])
def test_keys_step_the_setpoint(keys: tuple[str, ...], expect: Setpoint) -> None:
    assert press(*keys) == expect


def test_space_stops_driving_but_keeps_the_knee_height() -> None:
    assert press("up", "left", "u", "space") == Setpoint(knee=0.005)


def test_steps_return_exactly_to_zero() -> None:
    assert press(*["up"] * 7, *["down"] * 7).v == 0.0
    assert press(*["left"] * 3, *["right"] * 3).w == 0.0


def test_setpoints_are_clamped_to_the_limits() -> None:
    s = press(*["up"] * 50, *["left"] * 50, *["u"] * 50)
    assert (s.v, s.w, s.knee) == (0.45, 2.0, 0.05)
    s = press(*["down"] * 50, *["d"] * 50)
    assert (s.v, s.knee) == (-0.45, -0.05)


@pytest.mark.parametrize("key", ["q", "ctrl-c", "eof"])
def test_quit_keys_quit_and_keep_the_state(key: str) -> None:
    assert press("up", key) == Setpoint(v=0.05, quit=True)


def test_limits_come_from_the_robot_description() -> None:
    robot = load()
    lim = Limits.from_robot(robot)
    assert (lim.v_max, lim.w_max) == (robot["max_speed"], robot["max_yaw_rate"])
    assert lim.knee_min < 0 < lim.knee_max
    # Leg length 2 a sin(knee/2) for equal thigh and shin: knee_max 2.6 rad -> 0.1927 m.
    nominal = 0.2 * math.sin(robot["knee_nominal"] / 2)
    assert lim.knee_max == pytest.approx(0.2 * math.sin(1.3) - nominal)


# --- terminal bytes -------------------------------------------------------------------------
def test_decode_keys_knows_arrows_pages_and_plain_keys() -> None:
    keys, rest = decode_keys(b"\x1b[A\x1b[B\x1b[C\x1b[D\x1b[5~\x1b[6~ uq\x03")
    assert keys == ["up", "down", "right", "left", "pgup", "pgdn", "space", "u", "q", "ctrl-c"]
    assert rest == b""


def test_decode_keys_keeps_a_split_escape_sequence_for_the_next_read() -> None:
    keys, rest = decode_keys(b"u\x1b[")
    assert (keys, rest) == (["u"], b"\x1b[")
    assert decode_keys(rest + b"A") == (["up"], b"")


def test_decode_keys_drops_unknown_escape_sequences() -> None:
    assert decode_keys(b"\x1b[1;5Cq") == (["q"], b"")


def test_tty_keys_reads_a_terminal_in_cbreak_mode_and_restores_it() -> None:
    master, slave = os.openpty()
    try:
        with os.fdopen(os.dup(slave), "r") as stream:
            before = termios.tcgetattr(slave)
            with TtyKeys(stream) as keys:
                assert not termios.tcgetattr(slave)[3] & termios.ICANON
                os.write(master, b"\x1b[A\x1b[5~ q")
                got: list[str] = []
                deadline = time.monotonic() + 5.0
                while "q" not in got and time.monotonic() < deadline:
                    got += keys.poll(0.1)
            assert got == ["up", "pgup", "space", "q"]
            assert termios.tcgetattr(slave) == before
    finally:
        os.close(master)
        os.close(slave)


def test_line_keys_reads_words_and_ends_with_eof() -> None:
    keys = LineKeys(io.StringIO("up up\n\nleft\n"))
    got: list[str] = []
    deadline = time.monotonic() + 5.0
    while "eof" not in got and time.monotonic() < deadline:
        got += keys.poll(0.1)
    assert got == ["up", "up", "left", "eof"]


def test_status_line_shows_pitch_speed_battery_and_faults() -> None:
    tel = {"mode": 2, "faults": 0x3, "pitch": math.radians(2.5), "v": 0.12, "yaw_rate": 0.3,
           "battery_mv": 11800}
    line = format_status(tel, Setpoint(v=0.1, w=-0.25, knee=0.01))
    for part in ("v+0.10 w-0.25 knee+10mm |", "teleop", "pitch+2.5deg", "v+0.12", "11.8V",
                 "tilt,host_timeout"):
        assert part in line, (part, line)
    assert "no telemetry yet" in format_status(None, Setpoint())


def test_status_line_fits_80_columns_at_its_longest() -> None:
    # Every field at its widest: -0.45 m/s, -2.00 rad/s, -50 mm, a fallen robot at
    # -123.4 deg, mode "balance", 16.8 V and every fault bit set.
    tel = {"mode": 1, "faults": 0xFF, "pitch": math.radians(-123.4), "v": -0.45,
           "yaw_rate": -2.0, "battery_mv": 16800}
    line = format_status(tel, Setpoint(v=-0.45, w=-2.0, knee=-0.05))
    assert len(line) <= 79, line
    assert "pitch-123.4deg" in line and line.endswith(" +7")    # 8 faults: 1 shown + 7
    assert all(len(h) <= 79 for h in HELP.splitlines())


def test_piped_keys_take_effect_one_per_period() -> None:
    clock = Clock()
    robot = RecordingRobot(clock)

    class Burst:
        """Three keys and quit, all in one read, as a pipe delivers them."""
        paced = True
        sent = False

        def poll(self, timeout: float) -> list[str]:
            if not self.sent:
                self.sent = True
                return ["up", "up", "left", "q"]
            clock.t += timeout
            return []

    drive(robot, Burst(), LIM, rate_hz=20.0, clock=clock)
    changes = []
    for t, kind, sp in robot.log:
        if kind == "setpoint" and (not changes or changes[-1][1] != sp):
            changes.append((t, sp))
    # 0.05 m/s per up, 0.25 rad/s per left (LIM), one key each 1/20 s = 0.05 s
    assert changes[:3] == [(100.0, (0.05, 0.0, 0.0)), (100.05, (0.1, 0.0, 0.0)),
                           (100.1, (0.1, 0.25, 0.0))]
    assert robot.log[-2:] == [(100.15, "setpoint", (0.0, 0.0, 0.0)),
                              (100.15, "mode", "balance")]


# --- the send loop on a fake clock ----------------------------------------------------------
class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class ScriptedKeys:
    """poll() lets fake time pass (the whole timeout, or up to the next scripted key)."""

    def __init__(self, clock: Clock, script: list[tuple[float, str]]) -> None:
        self.clock, self.script = clock, sorted(script)

    def poll(self, timeout: float) -> list[str]:
        if self.script and self.script[0][0] <= self.clock.t + timeout:
            at, key = self.script.pop(0)
            self.clock.t = max(self.clock.t, at)
            return [key]
        self.clock.t += timeout
        return []


class RecordingRobot:
    def __init__(self, clock: Clock, mode: int = P.Mode.BALANCE) -> None:
        self.clock, self.log = clock, []
        self.info = type("Info", (), {"mode": mode})()

    def send_setpoint(self, v: float, w: float, knee: float = 0.0) -> None:
        self.log.append((round(self.clock.t, 6), "setpoint", (v, w, knee)))

    def set_mode(self, name: str) -> None:
        self.log.append((round(self.clock.t, 6), "mode", name))

    def read_telemetry(self, timeout: float | None = 0.5) -> dict[str, Any] | None:
        return None


def test_setpoints_go_out_at_a_steady_rate_and_at_once_on_a_key() -> None:
    clock = Clock()
    robot = RecordingRobot(clock)
    keys = ScriptedKeys(clock, [(100.503, "up"), (102.0, "q")])
    drive(robot, keys, LIM, rate_hz=20.0, clock=clock)
    sends = [(t, sp) for t, kind, sp in robot.log if kind == "setpoint"]
    assert robot.log[0][1:] == ("mode", "teleop")
    assert (100.503, (0.05, 0.0, 0.0)) in sends                    # at once on the key
    steady = [t for t, _ in sends[:-1]]
    gaps = [b - a for a, b in zip(steady, steady[1:], strict=False)]
    assert max(gaps) <= 0.05 + 1e-9                               # never a gap > 1/rate
    assert 38 <= len(steady) <= 42                                 # 2 s at 20 Hz (+ key)
    assert robot.log[-2:] == [(102.0, "setpoint", (0.0, 0.0, 0.0)), (102.0, "mode", "balance")]


def test_an_idle_robot_is_put_in_balance_before_teleop() -> None:
    clock = Clock()
    robot = RecordingRobot(clock, mode=P.Mode.IDLE)
    drive(robot, ScriptedKeys(clock, [(100.0, "q")]), LIM, clock=clock)
    assert [x[2] for x in robot.log if x[1] == "mode"] == ["balance", "teleop", "balance"]


def test_an_error_midway_still_stops_the_robot() -> None:
    clock = Clock()
    robot = RecordingRobot(clock)

    class Broken(ScriptedKeys):
        def poll(self, timeout: float) -> list[str]:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        drive(robot, Broken(clock, []), LIM, clock=clock)
    assert [x[1:] for x in robot.log[-2:]] == [("setpoint", (0.0, 0.0, 0.0)),
                                               ("mode", "balance")]


# --- end to end: the command, keys from stdin lines, the fake robot -----------------------
def test_teleop_command_drives_the_fake_robot_from_stdin_lines(monkeypatch, capsys) -> None:
    with FakeRobot() as fake:
        monkeypatch.setattr("sys.stdin", io.StringIO("up\nup\nleft\nu\nq\n"))
        assert main(["teleop", "--port", fake.port, "--rate", "50"]) == 0
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not any(
                isinstance(m, P.ModeMsg) and m.mode == P.Mode.BALANCE for m in fake.received):
            time.sleep(0.01)
    sent = [m for m in fake.received if isinstance(m, (P.SetpointMsg, P.ModeMsg))]
    modes = [m.mode for m in sent if isinstance(m, P.ModeMsg)]
    # consecutive repeats merged: an unanswered request is resent every 0.25 s wall time
    modes = [m for i, m in enumerate(modes) if i == 0 or modes[i - 1] != m]
    assert modes == [P.Mode.BALANCE, P.Mode.TELEOP, P.Mode.BALANCE]   # idle: balance first
    setpoints = [(round(m.v, 3), round(m.w, 3), round(m.knee_height, 4))
                 for m in sent if isinstance(m, P.SetpointMsg)]
    distinct = [s for i, s in enumerate(setpoints) if i == 0 or s != setpoints[i - 1]]
    assert distinct == [(0.05, 0.0, 0.0), (0.1, 0.0, 0.0), (0.1, 0.25, 0.0),
                        (0.1, 0.25, 0.005), (0.0, 0.0, 0.0)]
    assert isinstance(sent[-1], P.ModeMsg)           # stop, then balance, last
    assert "mode balance" in capsys.readouterr().out
