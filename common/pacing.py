"""Reference pacing shared by the host's `track` and the HIL's lockstep runs: which
trajectory points to send when (robot time), and a trajectory moved to a start pose."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from balbot.codegen.robot import load as load_robot

__all__ = ["Pacer", "from_pose", "max_lookahead", "ROBOT_QUEUE_POINTS"]

#: Future points the firmware queues (robot.toml track_queue_points); a longer lookahead
#: would make it drop the oldest queued points, i.e. the ones due next.
ROBOT_QUEUE_POINTS = int(load_robot()["track_queue_points"])


def max_lookahead(rate_hz: float) -> float:
    """The longest lookahead whose points fit the robot's queue (one slot spare)."""
    return (ROBOT_QUEUE_POINTS - 2) / rate_hz


@dataclass
class Pacer:
    """Which reference points to send, given the robot's time (pure; robot-time ms).

    Point k is the trajectory at ``k / rate_hz`` s, due at ``t0_ms + 1000 k / rate_hz``.
    Points run to ``duration`` plus one lookahead, so the robot still has a reference
    while the final mode change travels. Points already in the past are skipped (all but
    the latest one: the robot needs a point at or before its present time)."""
    at: Callable[[float], tuple[float, float, float, float, float]]
    t0_ms: int
    duration: float
    rate_hz: float = 50.0
    lookahead: float = 0.15
    next_k: int = 0
    sent: int = 0

    def due(self, robot_ms: int) -> list[tuple[int, float, float, float, float, float]]:
        """Points (t_ms, x, y, theta, v, w) to send now; each is returned once."""
        horizon = robot_ms + 1000.0 * self.lookahead
        last_k = math.floor((self.duration + self.lookahead) * self.rate_hz)
        out = []
        while self.next_k <= last_k:
            t_ms = self.t_ms(self.next_k)
            if t_ms > horizon:
                break
            late = self.t_ms(self.next_k + 1) <= robot_ms and self.next_k + 1 <= last_k
            if not late:
                tau = self.next_k / self.rate_hz
                out.append((t_ms, *self.at(tau)))
            self.next_k += 1
        self.sent += len(out)
        return out

    def t_ms(self, k: int) -> int:
        return self.t0_ms + round(1000.0 * k / self.rate_hz)

    def finished(self, robot_ms: int) -> bool:
        return robot_ms >= self.t0_ms + 1000.0 * self.duration


def from_pose(at: Callable[[float], tuple[float, float, float, float, float]],
              pose: tuple[float, float, float]
              ) -> Callable[[float], tuple[float, float, float, float, float]]:
    """``at`` (a trajectory starting at the origin, heading +x) moved to start at ``pose``
    (x0, y0, theta0): rotated by theta0 and shifted; v and w are unchanged."""
    x0, y0, th0 = (float(p) for p in pose)
    c, s = math.cos(th0), math.sin(th0)

    def moved(t: float) -> tuple[float, float, float, float, float]:
        xr, yr, thr, v, w = at(t)
        return x0 + c * xr - s * yr, y0 + s * xr + c * yr, th0 + thr, v, w

    return moved
