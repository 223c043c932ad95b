"""Stream a reference trajectory to the robot (mode ``track``), paced by the robot's clock.

    traj = hil.trajectories.make("circle", robot_description)
    result = track(robot, traj, duration=30.0)
    result.metrics            # the same keys as `balbot sim` (common.metrics.compute)

The host never looks at its own clock to pace: each telemetry frame says the robot's time
``t_us``, and :class:`Pacer` answers with the reference points due up to ``lookahead`` after
it (``rate_hz`` points per second of robot time). So the emulator may run at any speed, and
a slow host shows up as TRACK_STARVED on the robot, not as a distorted trajectory.

Time 0 of the trajectory is ``lead`` (<= ``lookahead``) after the robot time seen when
streaming starts; the first points go out before mode ``track`` is requested, so the robot
is never without one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from balbot.common import metrics as metrics_mod
from balbot.common import protocol as P
from balbot.common.pacing import Pacer, from_pose, max_lookahead
from balbot.host.errors import NoAnswerError
from balbot.host.link import CommandRefused, ControlLost
from balbot.host.robot_clock import RobotClock

__all__ = ["TrackResult", "track", "drain_telemetry"]


@dataclass
class TrackResult:
    metrics: dict[str, Any]
    t: np.ndarray                   # s since trajectory start, one per telemetry frame
    telemetry: list[dict[str, Any]] = field(repr=False, default_factory=list)
    points_sent: int = 0
    starved_frames: int = 0         # frames with the TRACK_STARVED fault set (if any)
    stopped_early: str = ""         # why, when the run ended before ``duration``


def _is_fallen(tel: dict[str, Any], fall_rad: float) -> bool:
    return bool(tel["faults"] & P.Fault.TILT) or abs(tel["pitch"]) > fall_rad


def track(robot: Any, traj: Any, duration: float, *, rate_hz: float = 50.0,
          lookahead: float = 0.15, lead: float = 0.1, controller: str | None = None,
          timeout: float = 2.0, fall_deg: float = metrics_mod.FALL_DEG,
          progress: Callable[[float, dict[str, Any]], None] | None = None,
          truth: Any = None) -> TrackResult:
    """Follow ``traj`` (``.at(t) -> (x, y, theta, v, w)``) for ``duration`` s of robot time;
    always ends in mode balance (idle when a fallen robot refuses balance). The trajectory
    is moved to start at the robot's pose (see :func:`from_pose`). Metrics come from the
    frames sent while in mode track.

    ``truth`` (a :class:`balbot.hil.truth.TruthClient` on the emulator's truth socket): the
    metrics' usual keys become the true errors (the plant's pose, moved into the odometry's
    frame at the start), and ``odometry_position_error_m`` / ``odometry_heading_error_deg``
    are what the odometry believes."""
    if duration <= 0 or rate_hz <= 0 or not 1.0 / rate_hz <= lookahead <= max_lookahead(rate_hz):
        raise ValueError(f"need duration > 0 and lookahead within {1.0 / rate_hz:g}.."
                         f"{max_lookahead(rate_hz):g} s at {rate_hz:g} points/s")
    if controller is None:      # keep the robot's own: never change what was not named
        controller = P.enum_name("controller", robot.current_controller(timeout))
    clock = RobotClock()
    batch = drain_telemetry(robot, timeout)              # drained: pace from the newest frame
    if batch[-1]["mode"] == P.Mode.IDLE:
        robot.set_mode("balance", controller=controller, timeout=timeout)
        # arming may have waited for the attitude estimate to settle: time has moved on
        batch = drain_telemetry(robot, timeout)
    now_ms = clock.update(batch[-1]["t_ms"])
    # The robot's odometry pose persists between runs: the trajectory starts where the
    # robot is, not at the origin (a reference metres away makes it lunge and fall).
    start = (batch[-1]["x"], batch[-1]["y"], batch[-1]["theta"])
    true_log: list[dict[str, Any]] = []
    to_odo = _frame_map(start, truth.snapshot()) if truth is not None else None
    # The first point must fall within the first batch: a robot in mode track with no
    # point ahead of it is starved.
    lead = min(lead, lookahead)
    pacer = Pacer(from_pose(traj.at, start), now_ms + round(1000 * lead), duration, rate_hz,
                  lookahead)
    log: list[dict[str, Any]] = []
    starved = 0
    why = ""
    fall_rad = math.radians(fall_deg)
    heartbeat_ms = -math.inf
    try:
        for point in pacer.due(now_ms):
            robot.send_traj_point(*point)
        robot.set_mode("track", controller=controller, timeout=timeout)
        while not why and not pacer.finished(now_ms):
            # Every frame is logged, but points are paced from the newest one: a host
            # that fell behind catches up at once instead of feeding stale times.
            batch = drain_telemetry(robot, timeout)
            for tel in batch:
                t_ms = clock.update(tel["t_ms"])
                if tel["mode"] == P.Mode.TRACK and t_ms >= pacer.t0_ms:
                    tel = dict(tel, t=(t_ms - pacer.t0_ms) / 1000.0)
                    log.append(tel)
                    starved += bool(tel["faults"] & P.Fault.TRACK_STARVED)
                    if progress is not None:
                        progress(tel["t"], tel)
                    if _is_fallen(tel, fall_rad):
                        why = f"fell at t = {tel['t']:.2f} s"
                elif log and tel["mode"] != P.Mode.TRACK:
                    why = f"the robot left mode track (now {P.enum_name('mode', tel['mode'])})"
                if why or pacer.finished(t_ms):
                    break
            now_ms = t_ms
            if truth is not None and log:
                true_log.append(truth.snapshot())
            if why or pacer.finished(now_ms):
                break
            if getattr(robot, "control_lost", ""):
                raise ControlLost(robot.control_lost)
            for point in pacer.due(now_ms):
                robot.send_traj_point(*point)
            if now_ms - heartbeat_ms >= 100:      # points may not count as a heartbeat
                robot.send_heartbeat()
                heartbeat_ms = now_ms
    except ControlLost:
        # Another client of `balbot serve` commands now: stopping the robot is its call
        # (and would be refused), the run ends here with what it has.
        if not log:
            raise
    except BaseException:
        _stop(robot, controller, quiet=True)   # the original error is the one to see
        raise
    if getattr(robot, "control_lost", ""):
        # the server's notice precedes the new driver's commands, so it is the cause even
        # when the mode change ended the loop first
        why = robot.control_lost
    # A fallen robot refuses mode balance (not upright): then it is switched off, and the
    # run still ends with its metrics (fell = true).
    if not getattr(robot, "control_lost", "") and \
            _stop(robot, controller, quiet=why.startswith("fell"), timeout=timeout) == "idle":
        why += "; mode balance refused, torque off (mode idle)"
    if not log:
        raise NoAnswerError("the robot never reported mode track within the run")
    m = metrics_mod.compute(*(np.array([r[k] for r in log]) for k in (
        "t", "pitch", "roll", "x", "y", "theta", "x_ref", "y_ref", "theta_ref")),
        fall_deg=fall_deg)
    if to_odo is not None:
        m = _true_metrics(m, log, true_log, to_odo, pacer.t0_ms, fall_deg)
    if why.startswith("fell"):
        m["fell"] = True                       # a tilt fault counts even below fall_deg
    return TrackResult(m, np.array([r["t"] for r in log]), log, pacer.sent, starved, why)


def _frame_map(odo: tuple[float, float, float], snap: dict[str, Any]
               ) -> Callable[[float, float, float], tuple[float, float, float]]:
    """The rigid map that puts the truth's pose ``snap`` onto the odometry pose ``odo``."""
    dth = odo[2] - snap["yaw"]
    c, s = math.cos(dth), math.sin(dth)

    def f(x: float, y: float, yaw: float) -> tuple[float, float, float]:
        dx, dy = x - snap["x"], y - snap["y"]
        return odo[0] + c * dx - s * dy, odo[1] + s * dx + c * dy, yaw + dth

    return f


def _true_metrics(odo_m: dict[str, Any], log: list[dict[str, Any]],
                  true_log: list[dict[str, Any]], to_odo: Callable[..., tuple[float, ...]],
                  t0_ms: int, fall_deg: float) -> dict[str, Any]:
    """Today's keys from the truth (reference interpolated to the truth's sample times),
    the odometry's errors under their own keys."""
    t_tel = np.array([r["t"] for r in log])
    samples = [r for r in true_log if t_tel[0] <= r["t_us"] / 1e6 - t0_ms / 1e3 <= t_tel[-1]]
    if not samples:
        raise NoAnswerError("no truth sample fell within the run")
    t = np.array([r["t_us"] / 1e6 - t0_ms / 1e3 for r in samples])
    ref = {k: np.interp(t, t_tel, np.unwrap([r[k] for r in log]) if k == "theta_ref" else
                        [r[k] for r in log]) for k in ("x_ref", "y_ref", "theta_ref")}
    pose = np.array([to_odo(r["x"], r["y"], r["yaw"]) for r in samples])
    m = metrics_mod.compute(t, [r["pitch"] for r in samples], [r["roll"] for r in samples],
                            pose[:, 0], pose[:, 1], pose[:, 2], ref["x_ref"], ref["y_ref"],
                            ref["theta_ref"], fall_deg=fall_deg)
    m["fell"] = bool(m["fell"] or odo_m["fell"])
    m["odometry_position_error_m"] = odo_m["final_position_error_m"]
    m["odometry_heading_error_deg"] = odo_m["final_heading_error_deg"]
    return m


def drain_telemetry(robot: Any, timeout: float) -> list[dict[str, Any]]:
    """The next telemetry frame (waiting up to ``timeout``) and all queued behind it."""
    tel = robot.read_telemetry(timeout=timeout)
    if tel is None:
        raise NoAnswerError(f"no telemetry from the robot for {timeout:g} s")
    batch = [tel]
    while (more := robot.read_telemetry(timeout=0)) is not None:
        batch.append(more)
    return batch


def _stop(robot: Any, controller: str, quiet: bool = False, timeout: float = 1.0) -> str:
    """Back to balancing in place (the robot stops where it is); the mode it ended in.

    A robot that refuses balance (fallen: not upright, or a latched fault) is switched to
    idle (torque off) instead; a refusal is never raised. Other errors (no answer, port
    lost) are raised unless ``quiet``."""
    try:
        robot.set_mode("balance", controller=controller, timeout=timeout)
        return "balance"
    except CommandRefused:
        pass
    except Exception:
        if not quiet:
            raise
    try:
        robot.set_mode("idle", controller=controller, timeout=timeout)
        return "idle"
    except Exception:
        if not quiet:
            raise
    return ""
