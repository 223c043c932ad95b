"""The lockstep harness itself: drain() waits for the robot time it was asked for, however
slow this machine delivers the frames (not for a fixed wall time)."""

from __future__ import annotations

import time
from typing import Any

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
