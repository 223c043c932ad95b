"""`balbot experiment`: a short, bounded identification sequence driven while the robot
balances (mode teleop), for `balbot identify` (hil/identify.py) to fit the plant to.

The sequence (``schedule``, robot seconds from its start, 26 s; ``scale`` stretches it):

- still (the speed integrator settles on the IMU's pitch bias);
- speed steps +-0.15 m/s: the lean needed to accelerate gives the pendulum's effective
  length (com_height and body_iyy together), the wheels' load the mass and friction;
- a speed chirp 0.3 -> 2.5 Hz, 0.06 m/s: the phase of the loop (actuation latency, the
  servo's velocity response);
- yaw-rate steps +-0.6 rad/s: the servos' response without the pendulum;
- the knees raised 3 cm and the speed steps again: a second pendulum length, known from
  the leg geometry, separates com_height from body_iyy;
- still again.

Telemetry runs at the control rate meanwhile (``telemetry_rate_hz`` raised, put back at the
end), so every control period's wheel goals and references are recorded. The run stops at
once on a fault, a tilt beyond ``max_tilt_deg``, or a robot that left teleop; whatever ends
it (Ctrl-C included), the setpoint is zeroed and the robot put back to balancing in place
(idle, torque off, if it refuses: fallen, or a latched fault): it is never left driving.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from balbot.common import protocol as P

__all__ = ["SEGMENTS", "schedule", "duration", "ExperimentResult", "run_experiment"]

#: (length s, v m/s, w rad/s, knee m, chirp): the sequence at scale 1 (26 s).
SEGMENTS: tuple[tuple[float, float, float, float, bool], ...] = (
    (1.5, 0.0, 0.0, 0.0, False),
    (1.5, 0.15, 0.0, 0.0, False), (1.5, 0.0, 0.0, 0.0, False),
    (1.5, -0.15, 0.0, 0.0, False), (1.5, 0.0, 0.0, 0.0, False),
    (5.0, 0.06, 0.0, 0.0, True),
    (1.5, 0.0, 0.6, 0.0, False), (1.0, 0.0, 0.0, 0.0, False),
    (1.5, 0.0, -0.6, 0.0, False), (1.0, 0.0, 0.0, 0.0, False),
    (1.5, 0.0, 0.0, 0.03, False),
    (1.5, 0.15, 0.0, 0.03, False), (1.5, 0.0, 0.0, 0.03, False),
    (1.5, -0.15, 0.0, 0.03, False), (1.0, 0.0, 0.0, 0.03, False),
    (1.5, 0.0, 0.0, 0.0, False),
)
CHIRP_HZ = (0.3, 2.5)


def duration(scale: float = 1.0) -> float:
    return scale * sum(s[0] for s in SEGMENTS)


def schedule(t: float, scale: float = 1.0) -> tuple[float, float, float]:
    """(v, w, knee_height) of the sequence at ``t`` s from its start (0 after its end)."""
    start = 0.0
    for length, v, w, knee, chirp in SEGMENTS:
        length *= scale
        if t < start + length:
            if chirp:       # linear chirp: phase 2 pi (f0 tau + (f1 - f0) tau^2 / 2T)
                tau = t - start
                f0, f1 = CHIRP_HZ
                v = v * math.sin(2 * math.pi * (f0 * tau + (f1 - f0) * tau * tau
                                                / (2 * length)))
            return v, w, knee
        start += length
    return 0.0, 0.0, 0.0


@dataclass
class ExperimentResult:
    frames: int = 0
    t0_us: int = 0
    seconds: float = 0.0
    stopped: str = ""               # why it ended early ("" = completed)
    ended_in: str = ""              # the mode it was left in
    sent: list[tuple[int, float, float, float]] = field(default_factory=list)

    def metadata(self, scale: float, max_tilt_deg: float) -> dict[str, str]:
        """What identify / replay read back: when it started, the setpoints sent (each
        with the robot time of the frame it answered)."""
        return {"t0_us": str(self.t0_us), "seconds": f"{self.seconds:.4f}",
                "scale": repr(scale), "max_tilt_deg": repr(max_tilt_deg),
                "stopped": self.stopped, "ended_in": self.ended_in,
                "setpoints": json.dumps([[t, round(v, 6), round(w, 6), round(k, 6)]
                                         for t, v, w, k in self.sent],
                                        separators=(",", ":"))}


def run_experiment(robot: Any, *, scale: float = 1.0, max_tilt_deg: float = 20.0,
                   timeout: float = 2.0,
                   progress: Callable[[str], None] = lambda _: None,
                   result: ExperimentResult | None = None) -> ExperimentResult:
    """Drive the sequence on a connected robot (see the module docstring); ``result`` is
    filled as it goes (what was done is there when an interrupt ends it)."""
    from balbot.host.track import _stop, drain_telemetry

    res = result if result is not None else ExperimentResult()
    rate_was = robot.param_get("telemetry_rate_hz", timeout=timeout).value
    controller = P.enum_name("controller", robot.current_controller(timeout))
    control_hz = float(robot.info.control_rate_hz) if robot.info is not None else 200.0
    total = duration(scale)
    tilt = math.radians(max_tilt_deg)
    try:
        robot.param_set("telemetry_rate_hz", control_hz, timeout=timeout)
        tel = drain_telemetry(robot, timeout)[-1]
        if tel["mode"] == P.Mode.IDLE:
            robot.set_mode("balance", timeout=timeout)
        robot.set_mode("teleop", timeout=timeout)
        robot.send_setpoint(0.0, 0.0, 0.0)
        res.t0_us = None  # type: ignore[assignment]  # the first frame in teleop
        last_note = -1
        while True:
            tel = robot.read_telemetry(timeout=timeout)
            if tel is None:
                res.stopped = f"no telemetry for {timeout:g} s"
                break
            res.frames += 1
            if tel["mode"] != P.Mode.TELEOP:
                if res.t0_us is None and res.frames < 2 * control_hz:
                    continue                    # frames from before the switch
                res.stopped = f"the robot left teleop (mode {P.enum_name('mode', tel['mode'])})"
                break
            if res.t0_us is None:
                res.t0_us = int(tel["t_us"])
            t = ((int(tel["t_us"]) - res.t0_us) % (1 << 32)) * 1e-6
            res.seconds = t
            if tel["faults"]:
                res.stopped = f"fault {', '.join(P.fault_names(int(tel['faults'])))}"
                break
            if abs(tel["pitch"]) > tilt or abs(tel["roll"]) > tilt:
                res.stopped = (f"tilt {math.degrees(max(abs(tel['pitch']), abs(tel['roll']))):.1f}"
                               f" deg > {max_tilt_deg:g}")
                break
            if t >= total:
                break
            v, w, knee = schedule(t, scale)
            robot.send_setpoint(v, w, knee)
            res.sent.append((int(tel["t_us"]), v, w, knee))
            if int(t) != last_note:
                last_note = int(t)
                progress(f"{t:4.0f} / {total:.0f} s  v {v:+.2f} m/s  w {w:+.2f} rad/s  "
                         f"knee {100 * knee:+.1f} cm")
    finally:
        try:
            robot.send_setpoint(0.0, 0.0, 0.0)
        except Exception:  # noqa: BLE001 - the stop below matters more
            pass
        res.ended_in = _stop(robot, controller, quiet=True, timeout=timeout)
        try:
            robot.param_set("telemetry_rate_hz", rate_was, timeout=timeout)
        except Exception:  # noqa: BLE001 - the robot is stopped; the rate is cosmetic
            pass
    if res.t0_us is None:
        res.t0_us = 0
    return res
