"""`balbot track`: pacing by robot time (pure, at any speed), then the whole run against a
fake robot whose clock advances only when it holds a reference point for the next instant
(lockstep: deterministic on any machine; a host that falls behind shows as starvation)."""

from __future__ import annotations

import json
import math
import threading
from typing import Any

import pytest
from balbot.cli.main import main
from balbot.common import metrics
from balbot.common import protocol as P
from balbot.common.pacing import Pacer, from_pose
from balbot.host.errors import NoAnswerError
from balbot.host.link import Robot
from balbot.host.robot_clock import RobotClock
from balbot.host.track import track

from tests.host.fake_robot import FakeRobot


class Line:
    """x = 0.25 t along +x (a stand-in for hil.trajectories: only ``.at`` is used)."""

    def at(self, t: float) -> tuple[float, float, float, float, float]:
        return 0.25 * t, 0.0, 0.0, 0.25, 0.0


# --- the robot clock and the pacer (pure) ----------------------------------------------------
def test_robot_clock_unwraps_the_u32_microseconds() -> None:
    c = RobotClock()
    assert c.update(4_294_000_000) == 4_294_000_000
    assert c.update(32_704) == 2**32 + 32_704
    assert c.update(1_000_000) == 2**32 + 1_000_000


def sent_by_time(pacer: Pacer, times: list[int]) -> list[tuple[int, int]]:
    """(robot_ms, newest point t_ms known to the robot) after each due() call."""
    newest, out = -1, []
    for now in times:
        for p in pacer.due(now):
            assert p[0] > newest, "points go out once, in time order"
            newest = p[0]
        out.append((now, newest))
    return out


def test_pacer_keeps_points_ahead_of_the_robot_clock_but_not_too_far() -> None:
    pacer = Pacer(Line().at, t0_ms=1000, duration=2.0, rate_hz=50, lookahead=0.15)
    history = sent_by_time(pacer, list(range(1000, 3200, 20)))       # telemetry at 50 Hz
    for now, newest in history:
        if now <= 3000:
            assert now <= newest <= now + 150
    assert pacer.finished(3000) and not pacer.finished(2999)
    assert pacer.sent == math.floor((2.0 + 0.15) * 50) + 1           # every point once


def test_pacer_points_carry_the_trajectory_at_their_own_time() -> None:
    pacer = Pacer(Line().at, t0_ms=500, duration=1.0, rate_hz=20, lookahead=0.2)
    pts = pacer.due(500)
    assert [p[0] for p in pts] == [500, 550, 600, 650, 700]
    assert pts[2][1:] == pytest.approx(Line().at(0.1))


def test_pacer_skips_points_already_past_when_the_robot_runs_ahead() -> None:
    pacer = Pacer(Line().at, t0_ms=0, duration=10.0, rate_hz=50, lookahead=0.1)
    pacer.due(0)
    pts = pacer.due(5010)                                             # a 5 s jump
    times = [p[0] for p in pts]
    assert times[0] == 5000                                           # the latest past point
    assert times[-1] == 5100 and len(times) == 6


def test_pacer_is_the_same_at_any_telemetry_rate() -> None:
    fast = Pacer(Line().at, t0_ms=0, duration=1.0, rate_hz=50, lookahead=0.15)
    slow = Pacer(Line().at, t0_ms=0, duration=1.0, rate_hz=50, lookahead=0.15)
    a = [p for now in range(0, 1200, 1) for p in fast.due(now)]       # 1 kHz telemetry
    b = [p for now in range(0, 1200, 20) for p in slow.due(now)]      # 50 Hz
    assert a == b


# --- a lockstep fake robot --------------------------------------------------------------------
class ClockedRobot(FakeRobot):
    """Sends telemetry every 20 ms of its own time. Once the host streams points, it
    advances only when it holds a point for the next instant (or after ``guard`` s of wall
    time: starvation), so the host's pacing, not this machine's speed, sets the pace."""

    STEP_US = 20_000

    def __init__(self, *, start_us: int = 4_294_000_000, y_offset: float = 0.05,
                 pitch: float = 0.02, fall_at: float | None = None, tick: bool = True,
                 guard: float = 3.0, pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 leave_at: float | None = None) -> None:
        super().__init__()
        self.t_us = start_us            # close to the u32 wrap: the host must unwrap
        # The odometry pose: follows the reference (plus y_offset) in mode track, held
        # otherwise, so it persists from one run to the next like the firmware's.
        self.pose = tuple(pose)
        self._run_from = 0
        self.y_offset, self.pitch, self.fall_at, self.tick = y_offset, pitch, fall_at, tick
        self.leave_at = leave_at        # s into mode track: back to balance by itself
        self.guard = guard
        self.points: list[tuple[int, float, float, float]] = []
        self.coverage: list[tuple[int, int]] = []        # (robot ms, newest point ms)
        self.track_since: int | None = None
        self._cv = threading.Condition()
        self._ticker = threading.Thread(target=self._tick_loop, daemon=True)

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        if self._ticker.is_alive():
            self._ticker.join(timeout=5)
        super().__exit__(*exc)

    def _answer(self, frame: P.Frame) -> None:
        before = self.mode
        super()._answer(frame)
        if before == P.Mode.TRACK and self.mode != P.Mode.TRACK:
            with self._cv:      # a later run follows only its own points
                self._run_from = len(self.points)
        if frame.name == "hello" and self.tick and not self._ticker.is_alive():
            self._ticker.start()
        elif frame.name == "traj_point":
            with self._cv:
                m = frame.msg
                self.points.append((m.t_ms, m.x, m.y, m.theta))
                self._cv.notify_all()

    def now_ms(self) -> int:
        return self.t_us // 1000     # unwrapped: t_us itself may pass 2**32

    def _newest(self) -> int:
        return self.points[-1][0] if self.points else -1

    def _tick_loop(self) -> None:
        while not self._stop.is_set():
            nxt = self.t_us + self.STEP_US
            with self._cv:
                if self.points:
                    self._cv.wait_for(lambda n=nxt: self._newest() >= n // 1000
                                      or self._stop.is_set(), timeout=self.guard)
                else:
                    self._cv.wait(0.002)
                if self._stop.is_set():
                    return
                self.t_us = nxt
                now = self.now_ms()
                if (self.mode == P.Mode.TRACK and self.leave_at is not None and
                        self.track_since is not None and
                        now - self.track_since >= 1000 * self.leave_at):
                    self.mode = P.Mode.BALANCE      # as its host timeout would, in its time
                if self.mode == P.Mode.TRACK:
                    self.track_since = self.track_since or now
                    self.coverage.append((now, self._newest()))
                    past = [p for p in self.points[self._run_from:] if p[0] <= now]
                    if past:
                        _, xr, yr, thr = past[-1]
                        self.pose = (xr, yr + self.y_offset, thr)
                    else:
                        xr, yr, thr = self.pose
                else:
                    xr, yr, thr = self.pose
            falling = (self.fall_at is not None and self.track_since is not None
                       and now - self.track_since >= 1000 * self.fall_at)
            self.tilted = self.tilted or falling
            x, y, theta = self.pose
            self.send(P.TelemetryMsg(
                t_us=self.t_us % 2**32, t_ms=(self.t_us // 1000) % 2**32, mode=self.mode,
                faults=P.Fault.TILT if self.tilted else 0,
                pitch=0.9 if self.tilted else self.pitch, roll=0.01, x=x, y=y, theta=theta,
                x_ref=xr, y_ref=yr, theta_ref=thr, v=0.25, battery_mv=12000))


def modes_sent(fake: FakeRobot) -> list[int]:
    """Modes requested, consecutive repeats merged: an unanswered request is resent every
    0.25 s of wall time, so how often one goes out depends on this machine's speed."""
    modes = [m.mode for m in fake.received if isinstance(m, P.ModeMsg)]
    return [m for i, m in enumerate(modes) if i == 0 or modes[i - 1] != m]


def test_track_streams_ahead_of_robot_time_and_computes_the_sim_metrics() -> None:
    with ClockedRobot() as fake, Robot.connect(fake.port, timeout=2.0) as robot:
        res = track(robot, Line(), duration=3.0, rate_hz=50, lookahead=0.15, timeout=5.0)
    assert modes_sent(fake) == [P.Mode.BALANCE, P.Mode.TRACK, P.Mode.BALANCE]
    assert res.stopped_early == ""
    in_run = [(now, newest) for now, newest in fake.coverage
              if now <= fake.track_since + 3000]
    assert len(in_run) >= 140
    assert all(newest >= now for now, newest in in_run), "the robot was starved"
    assert all(newest - now <= 150 + 20 + 20 for now, newest in in_run), "sent too far ahead"
    assert set(metrics.KEYS) <= set(res.metrics)
    assert res.metrics["fell"] is False
    assert res.metrics["final_position_error_m"] == pytest.approx(0.05, abs=1e-5)
    assert res.metrics["final_heading_error_deg"] == pytest.approx(0.0, abs=1e-6)
    assert res.metrics["final_pitch_deg"] == pytest.approx(math.degrees(0.02), rel=1e-5)
    assert res.metrics["max_roll_deg"] == pytest.approx(math.degrees(0.01), rel=1e-5)
    assert res.t[-1] == pytest.approx(3.0, abs=0.021)


def test_track_command_writes_the_metrics_json(tmp_path, capsys) -> None:
    out = tmp_path / "m" / "track.json"
    with ClockedRobot() as fake:
        code = main(["track", "--port", fake.port, "--trajectory", "circle",
                     "--duration", "2", "--json", str(out)])
    assert code == 0
    m = json.loads(out.read_text())
    assert set(metrics.KEYS) <= set(m) and m["fell"] is False
    assert m["starved_frames"] == 0 and m["samples"] >= 90
    assert json.loads(capsys.readouterr().out) == m
    assert modes_sent(fake)[-1] == P.Mode.BALANCE
    # circle: the points are the lead's hil.trajectories circle (v 0.25 m/s, w 0.5 rad/s)
    thetas = [p[3] for p in fake.points]
    assert max(thetas) == pytest.approx(0.5 * max(p[0] - fake.points[0][0]
                                                  for p in fake.points) / 1000, rel=0.05)


def test_a_fall_ends_the_run_early_in_mode_balance(tmp_path) -> None:
    out = tmp_path / "fall.json"
    with ClockedRobot(fall_at=1.0) as fake:
        code = main(["track", "--port", fake.port, "--trajectory", "line",
                     "--duration", "5", "--json", str(out)])
    assert code == 1
    m = json.loads(out.read_text())
    assert m["fell"] is True and m["max_pitch_deg"] == pytest.approx(math.degrees(0.9), 1e-5)
    assert m["samples"] < 100
    # the fallen robot refuses balance (not upright): the host switches it off instead
    assert modes_sent(fake)[-2:] == [P.Mode.BALANCE, P.Mode.IDLE]
    assert fake.mode == P.Mode.IDLE


def test_a_run_the_robot_left_without_falling_exits_1(tmp_path, capsys) -> None:
    """issue 17: a track that stopped early exited 0 with only "stopped early". The robot
    leaves mode track by itself 1 s (its time) into the run, as its host timeout would."""
    out = tmp_path / "left.json"
    with ClockedRobot(leave_at=1.0) as fake:
        code = main(["track", "--port", fake.port, "--trajectory", "line",
                     "--duration", "5", "--json", str(out)])
    err = capsys.readouterr().err
    assert code == 1, err
    assert "stopped early: the robot left mode track (now balance)" in err
    m = json.loads(out.read_text())
    assert m["fell"] is False and 40 <= m["samples"] <= 60      # 1 s at 50 Hz


def test_a_second_run_starts_where_the_first_one_left_the_robot() -> None:
    x0, y0, th0 = 1.0, 0.5, math.pi / 2
    with ClockedRobot(pose=(x0, y0, th0), y_offset=0.0) as fake, \
            Robot.connect(fake.port, timeout=2.0) as robot:
        first = track(robot, Line(), duration=1.0, timeout=5.0)
        n_first = len(fake.points)
        end = fake.pose
        second = track(robot, Line(), duration=1.0, timeout=5.0)
    assert modes_sent(fake) == [P.Mode.BALANCE, P.Mode.TRACK, P.Mode.BALANCE, P.Mode.TRACK,
                                P.Mode.BALANCE]
    # Line runs along +x from the origin; heading pi/2 turns it to +y from (x0, y0)
    t_ms0, x, y, theta = fake.points[0]
    assert (x, y, theta) == pytest.approx((x0, y0, th0), abs=1e-6)
    for t_ms, x, y, theta in fake.points[:n_first]:
        d = 0.25 * (t_ms - t_ms0) / 1000
        assert (x, y, theta) == pytest.approx((x0, y0 + d, th0), abs=1e-4)
    assert end[1] == pytest.approx(y0 + 0.25, abs=0.03)
    _, x, y, theta = fake.points[n_first]          # the second run starts from there
    assert (x, y, theta) == pytest.approx(end, abs=1e-6)
    for res in (first, second):
        assert res.stopped_early == "" and res.metrics["fell"] is False
        assert res.metrics["final_position_error_m"] == pytest.approx(0.0, abs=1e-4)


def test_from_pose_rotates_and_shifts_but_keeps_the_speeds() -> None:
    at = from_pose(lambda t: (1.0, 2.0, 0.3, 0.25, 0.5), (10.0, 20.0, math.pi / 2))
    assert at(0.0) == pytest.approx((10.0 - 2.0, 20.0 + 1.0, math.pi / 2 + 0.3, 0.25, 0.5))


@pytest.mark.parametrize("duration", ["nan", "-1", "0", "inf"])
def test_track_rejects_a_bad_duration(capsys: Any, duration: str) -> None:
    assert main(["track", "--port", "/dev/null", "--duration", duration]) == 2
    err = capsys.readouterr().err
    assert "--duration must be a positive finite" in err and "Traceback" not in err


def test_an_unwritable_json_path_is_one_clear_line(tmp_path: Any, capsys: Any) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with ClockedRobot() as fake:
        code = main(["track", "--port", fake.port, "--trajectory", "line",
                     "--duration", "0.5", "--json", str(blocker / "m.json")])
    err = capsys.readouterr().err
    assert code == 2 and f"cannot write {blocker / 'm.json'}" in err
    assert "Traceback" not in err


def test_a_silent_robot_is_reported() -> None:
    with ClockedRobot(tick=False) as fake, Robot.connect(fake.port, timeout=2.0) as robot:
        with pytest.raises(NoAnswerError, match="no telemetry"):
            track(robot, Line(), duration=1.0, timeout=0.3)


@pytest.mark.parametrize(("rate", "lookahead", "why"), [
    ("10", "0.05", "within 0.1..1.4 s"),            # shorter than a point period
    ("50", "0.5", "no more points than the robot queues (16)"),
])
def test_track_rejects_a_lookahead_the_robot_cannot_use(capsys: Any, rate: str,
                                                        lookahead: str, why: str) -> None:
    assert main(["track", "--port", "/dev/null", "--rate", rate, "--lookahead", lookahead]) == 2
    assert why in capsys.readouterr().err


class _ScriptedRobot:
    """A robot without threads: each wait for telemetry is 20 ms of its time; in mode
    track it reports the newest point due as its reference."""

    def __init__(self, t0_ms: int = 7_000) -> None:
        self.t_ms, self.mode, self.points, self.modes = t0_ms, P.Mode.IDLE, [], []
        self.first_point_at: int | None = None     # the newest frame's time when it came

    def current_controller(self, timeout: float = 1.0) -> int:
        return 0

    def set_mode(self, name: str, controller: str | None = None, timeout: float = 1.0) -> None:
        self.mode = getattr(P.Mode, name.upper())
        self.modes.append(name)

    def send_traj_point(self, t_ms: int, *rest: float) -> None:
        if self.first_point_at is None:
            self.first_point_at = self.t_ms
        self.points.append((t_ms, *rest))

    def send_heartbeat(self) -> None:
        pass

    def read_telemetry(self, timeout: float | None = 0.5, **_k: Any) -> dict[str, Any] | None:
        if not timeout:
            return None
        self.t_ms += 20
        due = [p for p in self.points if p[0] <= self.t_ms]
        x, y, th = due[-1][1:4] if due else (0.0, 0.0, 0.0)
        return {"t_ms": self.t_ms, "mode": self.mode, "faults": 0, "pitch": 0.0, "roll": 0.0,
                "x": x, "y": y, "theta": th, "x_ref": x, "y_ref": y, "theta_ref": th}


@pytest.mark.parametrize("lead", [0.1, 0.06])
def test_the_trajectory_starts_lead_seconds_after_the_robot_time_it_was_started_at(
        lead: float) -> None:
    """Time 0 of the trajectory is ``lead`` s = 1000 lead ms after the newest telemetry
    frame (module docstring): at 50 points/s the first point is stamped there, x = 0."""
    bot = _ScriptedRobot()
    track(bot, Line(), duration=0.2, rate_hz=50, lookahead=0.15, lead=lead, timeout=1.0)
    assert bot.points[0][0] == bot.first_point_at + round(1000 * lead)
    assert bot.points[0][1:3] == pytest.approx((0.0, 0.0), abs=1e-12)
    assert bot.points[1][0] - bot.points[0][0] == 20
    assert bot.modes == ["balance", "track", "balance"]


def test_robot_telemetry_counts_its_duration_in_robot_time() -> None:
    """Robot.telemetry(duration) ends after that much of the robot's own time (t_ms), not
    the host's: the clocked fake runs 20 ms of its time per ~2 ms of wall, so 1 s of robot
    time is 1000 / 20 = 50 frames (a wall-clock second would be about ten times that)."""
    with ClockedRobot() as fake, Robot.connect(fake.port, timeout=2.0) as robot:
        frames = list(robot.telemetry(duration=1.0, timeout=5.0))
    t = [f["t_ms"] for f in frames]
    assert len(frames) == 50, (len(frames), t[:3], t[-3:])
    assert t[-1] - t[0] == 980
