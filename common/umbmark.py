"""Odometry calibration by UMBmark (Borenstein & Feng, "Measurement and correction of
systematic odometry errors in mobile robots", IEEE Trans. Robotics and Automation 12(6), 1996).

The robot drives an L x L square by its own odometry, clockwise and counter-clockwise (turning
in place at the corners), and ends where its odometry says it started. The true end points,
measured (a tape) or read from the emulator's truth socket, expressed in the start frame
(x along the first leg, y to the left), give the two systematic errors:

- ``alpha`` (type B, the wheelbase): every 90 deg turn is off by alpha. The x errors of the
  two directions have the same sign: alpha = (x_cw + x_ccw) / (-4 L).
- ``beta`` (type A, unequal wheel diameters): every straight leg curves by beta. The x errors
  have opposite signs: beta = (x_cw - x_ccw) / (-4 L).

and the corrections (the paper's section 5): the radius of curvature of a nominally straight
leg R = (L/2) / sin(beta/2), the diameter ratio E_d = D_R/D_L = (R + b)/(R - b) (b half the
wheelbase, the paper's b/2), the wheelbase ratio E_b = (pi/2) / (pi/2 - alpha); then
R_L' = R_L 2/(E_d + 1), R_R' = R_R 2/(1/E_d + 1) (mean radius kept), b' = E_b b.
UMBmark is first order in the errors: a second pass removes most of the rest. It finds the
geometry up to a common scale of (R_L, R_R, b) (a square closes whatever its size);
``scale`` (true over odometry length of the legs, from the truth socket or a tape along the
first leg) sets it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Geometry", "Result", "square_profile", "umbmark", "end_error", "write_params",
           "PARAM_NAMES", "REST_WINDOW_S", "REST_M", "REST_MAX_S", "at_rest"]

#: the live odometry parameters ([gains.odometry] in codegen/robot.toml)
PARAM_NAMES = ("odo_radius_left", "odo_radius_right", "odo_half_track")


#: End points are read once the balancing robot has come to rest (as a tape would be read):
#: the odometry moved less than REST_M over the last REST_WINDOW_S of robot time (2 mm/s),
#: waiting at most REST_MAX_S. Read at once, a robot still catching up with the end of its
#: profile (0.1-0.2 m/s with 13 ms actuation latency) made the odometry's and the truth's
#: end points differ by ~5 mm (20 ms of telemetry age, the attitude estimate's lag), a
#: 0.5 % scale error on the 1 m leg.
REST_WINDOW_S, REST_M, REST_MAX_S = 0.25, 0.0005, 5.0


def at_rest(before: Sequence[float], now: Sequence[float]) -> bool:
    """Odometry poses (x, y, ...) REST_WINDOW_S apart: the robot has stopped."""
    return math.hypot(now[0] - before[0], now[1] - before[1]) < REST_M


@dataclass(frozen=True)
class Geometry:
    radius_left: float
    radius_right: float
    half_track: float

    def as_params(self) -> dict[str, float]:
        return dict(zip(PARAM_NAMES, (self.radius_left, self.radius_right, self.half_track),
                        strict=True))


@dataclass(frozen=True)
class Result:
    geometry: Geometry  # corrected
    alpha: float  # rad, per-turn error (type B)
    beta: float  # rad, per-leg curvature error (type A)
    e_d: float
    e_b: float
    scale: float


def square_profile(side: float, speed: float, turn_rate: float, clockwise: bool,
                   settle: float = 1.0) -> list[tuple[float, float, float]]:
    """(t, v, w) rows: four legs of ``side`` at ``speed``, each followed by a 90 deg turn in
    place at ``turn_rate`` and a pause of ``settle`` s (the balancing robot catches up)."""
    rows: list[tuple[float, float, float]] = []
    t = 0.0
    w = -turn_rate if clockwise else turn_rate
    for _ in range(4):
        rows.append((t, speed, 0.0))
        t += side / speed
        rows.append((t, 0.0, w))
        t += (math.pi / 2) / turn_rate
        rows.append((t, 0.0, 0.0))
        t += settle
    rows.append((t, 0.0, 0.0))
    return rows


def end_error(start: Sequence[float], end: Sequence[float], odo_start: Sequence[float],
              odo_end: Sequence[float]) -> tuple[float, float]:
    """True minus odometry displacement over the run, in the start frame (x along the first
    leg). Poses are (x, y, heading); odometry's own frame may differ from the truth's."""
    def rel(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
        dx, dy = b[0] - a[0], b[1] - a[1]
        c, s = math.cos(a[2]), math.sin(a[2])
        return c * dx + s * dy, -s * dx + c * dy

    tx, ty = rel(start, end)
    ox, oy = rel(odo_start, odo_end)
    return tx - ox, ty - oy


def umbmark(cw: Sequence[tuple[float, float]], ccw: Sequence[tuple[float, float]], side: float,
            current: Geometry, scale: float = 1.0) -> Result:
    """Corrected geometry from the end errors (x, y) of the clockwise and counter-clockwise
    runs (each the start frame's true-minus-odometry error; several runs are averaged into
    their centre of gravity, as in the paper)."""
    if not cw or not ccw:
        raise ValueError("UMBmark needs at least one clockwise and one counter-clockwise run")
    if not side > 0 or not scale > 0:
        raise ValueError("the side length and the scale must be positive")
    x_cw = sum(e[0] for e in cw) / len(cw)
    x_ccw = sum(e[0] for e in ccw) / len(ccw)
    alpha = (x_cw + x_ccw) / (-4.0 * side)
    beta = (x_cw - x_ccw) / (-4.0 * side)
    b = current.half_track
    if abs(beta) < 1e-12:
        e_d = 1.0
    else:
        r = (side / 2.0) / math.sin(beta / 2.0)
        e_d = (r + b) / (r - b)
    e_b = (math.pi / 2) / (math.pi / 2 - alpha)
    if not (0.5 < e_d < 2.0 and 0.5 < e_b < 2.0):
        raise ValueError(f"implausible UMBmark result (E_d {e_d:.3f}, E_b {e_b:.3f}): check "
                         "the measured end points (metres, x along the first leg, y left)")
    # A common scale k of (R_L, R_R, b) changes distances only (headings are ratios):
    # it multiplies all three.
    geo = Geometry(current.radius_left * scale * 2.0 / (e_d + 1.0),
                   current.radius_right * scale * 2.0 / (1.0 / e_d + 1.0), b * e_b * scale)
    return Result(geo, alpha, beta, e_d, e_b, scale)


def write_params(path: Path | str, params: dict[str, float], comment: str = "") -> None:
    """The parameter-file shape `balbot gen --params` and `balbot param load` read: a flat
    ``[params]`` table of name = value."""
    lines = [f"# {line}" for line in comment.splitlines()] if comment else []
    lines.append("[params]")
    lines += [f"{k} = {v!r}" for k, v in params.items()]
    Path(path).write_text("\n".join(lines) + "\n")
