"""The lockstep harness itself: drain() waits for the robot time it was asked for, however
slow this machine delivers the frames (not for a fixed wall time); lockstep() holds robot time
to what a streaming host has seen."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import pytest
from balbot.common import protocol as P

from tests.hil.harness import Session


class LateRobot:
    """Frames of robot time 0, 20, ... 100 ms that reach the host only 0.3 s (wall) after
    the test asked, like a loaded machine's pty."""

    def __init__(self) -> None:
        self.ready_at = time.monotonic() + 0.3
        self.frames = [{"t_us": t} for t in range(0, 120_000, 20_000)]

    def read_telemetry(self, timeout: float | None = 0.5) -> dict[str, Any] | None:
        while not (time.monotonic() >= self.ready_at and self.frames):
            if timeout is not None and timeout <= 0:
                return None
            time.sleep(0.005)
            if timeout is not None:
                timeout -= 0.005
        return self.frames.pop(0)


def _session(robot: Any, t_us: int) -> Session:
    s = Session.__new__(Session)            # no emulator: drain() only needs these
    s.robot, s.t_us, s.telemetry = robot, t_us, []
    return s


def test_drain_waits_for_the_frame_of_the_present_robot_time() -> None:
    s = _session(LateRobot(), t_us=100_000)
    tel = s.drain()
    assert [t["t_us"] for t in tel][-1] == 100_000


def test_drain_gives_up_after_its_guard_when_the_frame_never_comes() -> None:
    s = _session(LateRobot(), t_us=500_000)           # frames end at 100 ms
    t0 = time.monotonic()
    tel = s.drain(guard_s=0.6)
    assert len(tel) == 6 and time.monotonic() - t0 < 3.0


def _stalled(s: Session) -> Callable[[], bool]:
    """done() for lockstep: True once robot time has not moved for 50 turns (a turn that
    passes the gate steps the robot, so 50 still turns mean the gate is shut)."""
    last = [s.t_us, 0]

    def done() -> bool:
        last[1] = last[1] + 1 if s.t_us == last[0] else 0
        last[0] = s.t_us
        return last[1] > 50
    return done


@pytest.mark.hil
def test_lockstep_keeps_robot_time_behind_what_a_streaming_host_has_seen(session) -> None:
    s: Session = session(seed=1)
    robot = s.connect()
    t0 = s.t_us
    # a host that has read the frame of t0 sends the point due 150 ms later (as track does)
    robot.send_traj_point(t0 // 1000 + 150, 0.0, 0.0, 0.0, 0.0, 0.0)
    s.lockstep(_stalled(s), margin_s=0.06, lookahead_s=0.15, step_s=0.005)
    assert t0 + 60_000 <= s.t_us < t0 + 65_000          # the margin, plus at most one step
    # its heartbeats alone do not move the robot on: it has not seen a newer frame
    t1 = s.t_us
    robot.send_heartbeat()
    s.lockstep(_stalled(s), margin_s=0.06, lookahead_s=0.15, step_s=0.005)
    assert s.t_us == t1
    # a mode request ends the stream (track's last words): then the last byte counts, and
    # robot time runs 60 ms past it, so the robot can answer (here: idle in idle, an ack)
    with open(s.emu.port, "wb", buffering=0) as port:
        port.write(P.encode(P.ModeMsg(mode=P.Mode.IDLE, controller=0), 200))
    s.lockstep(_stalled(s), margin_s=0.06, lookahead_s=0.15, step_s=0.005)
    assert t1 + 60_000 <= s.t_us < t1 + 65_000
