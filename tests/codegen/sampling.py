"""Random, physically plausible inputs for the controller blocks (docs/design.md's table).

Gains are drawn around their robot.toml defaults (x0.5 .. x1.5, clipped to their bounds):
the bounds alone admit singular combinations (e.g. r1 B4 + r2 B2 = 0 in eq. 33) where no
precision is meaningful."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
from balbot.codegen.robot import Robot

__all__ = ["sample_inputs", "ROUNDED_OUTPUTS"]

PI = math.pi
# (block or "*", input) -> per-entry (lo, hi)
RANGES: dict[tuple[str, str], list[tuple[float, float]]] = {
    ("*", "imu"): [(-45, 45), (-45, 45), (-4000, 4000), (-4000, 4000), (-4000, 4000)],
    ("*", "wheel_vel"): [(-250, 250)] * 2,
    ("*", "wheel_dticks"): [(-200, 200)] * 2,
    ("*", "knee_ticks"): [(1500, 2800)] * 2,
    ("*", "pose"): [(-10, 10), (-10, 10), (-PI, PI)],
    ("*", "q"): [(-10, 10), (-10, 10), (-PI, PI)],
    ("*", "qr"): [(-10, 10), (-10, 10), (-PI, PI)],
    ("*", "dphi"): [(-0.5, 0.5)] * 2,
    ("*", "dpitch"): [(-0.05, 0.05)],
    ("*", "wrel"): [(-5, 5)] * 2,
    ("*", "pitch_rate"): [(-3, 3)],
    ("*", "mur"): [(-0.5, 0.5), (-2, 2)],
    ("*", "dt"): [(0, 1)],
    ("*", "limits"): [(0.1, 0.48), (0.5, 6)],
    ("speed_limits", "limits"): [(0.1, 0.48), (0.5, 6), (0.0, 0.2)],
    ("*", "battery_v"): [(9.0, 13.0)],
    ("*", "pitch"): [(-0.6, 0.6)],
    ("*", "acc"): [(-8000, 8000), (-3000, 3000), (12000, 17000)],
    ("attitude", "hat"): [(-0.6, 0.6), (-0.3, 0.3)],
    ("attitude", "v"): [(-0.5, 0.5)],
    ("attitude", "yaw_rate"): [(-3, 3)],
    ("attitude", "knee_speed"): [(0.0, 0.1)],  # the leg difference's speed, m/s
    ("*", "a_fwd"): [(-3, 3)],
    ("*", "pitch_rate_dot"): [(-20, 20)],
    ("*", "reset"): [(0, 1)],
    ("*", "x"): [(-0.6, 0.6), (-3, 3), (-0.5, 0.5)],
    ("balance_smc", "ref"): [(-0.5, 0.5), (-2, 2)],
    ("yaw_smc", "ref"): [(-3, 3), (-10, 10)],
    ("lqr", "ref"): [(-0.5, 0.5), (-3, 3)],
    ("*", "z"): [(-0.5, 0.5)],
    ("lqr", "z_max"): [(0.0, 5.0)],
    ("*", "w"): [(-3, 3)],
    ("*", "c"): [(-2, 2)] * 2,
    ("*", "w_prev"): [(-6, 6)] * 2,
    ("*", "att"): [(-0.6, 0.6), (-3, 3), (-0.3, 0.3), (-2, 2)],
    ("*", "dl"): [(-0.06, 0.06)],
    ("*", "height"): [(-0.03, 0.03)],
    ("fbfn", "x"): [(-0.3, 0.3), (-0.5, 0.5), (-3, 3)],
    ("fbfn", "s"): [(-2, 2), (-3, 3)],
    ("fbfn", "w"): [(-6, 6)] * 9 + [(-4, 4)] * 3,
    ("fbfn", "enable"): [(0, 1)],
    ("fbfn", "wheel"): [(-6, 6)] * 2,
    ("fbfn", "smc"): [(0.5, 1.5), (0.75, 2.25), (0.25, 0.75), (0.25, 0.75), (0.25, 0.75),
                      (0.25, 0.75)],  # r1, r2, k_s1, phi_s1, k_eta1, phi_eta around defaults
    ("control_step", "sensors"): [(-45, 45), (-45, 45), (-4000, 4000), (-4000, 4000),
                                  (-4000, 4000), (-250, 250), (-250, 250), (-200, 200),
                                  (-200, 200), (1500, 2800), (1500, 2800), (9.0, 13.0),
                                  (-8000, 8000), (-3000, 3000), (12000, 17000)],
    ("control_step", "state"): [(-10, 10), (-10, 10), (-PI, PI), (-0.5, 0.5), (-5, 5), (-5, 5),
                                (-0.05, 0.05), (-0.6, 0.6), (-0.5, 0.5), (-2, 2), (-20, 20),
                                (0, 0.3), (-0.6, 0.6), (-0.5, 0.5), (-3, 3), (-0.3, 0.3),
                                *[(-6, 6)] * 9, *[(-4, 4)] * 3],  # the FBFN weights
    ("control_step", "ref"): [(-10, 10), (-10, 10), (-PI, PI), (-0.5, 0.5), (-2, 2), (0, 0.5)],
    ("control_step", "cmd"): [(0, 1), (-0.6, 0.6), (-3, 3), (-0.03, 0.03), (0, 1)],
}
# entries that are 0/1 flags
BINARY = {("control_step", "cmd"): (0, 4), ("attitude", "reset"): (0,), ("fbfn", "enable"): (0,)}
# Outputs that are rounded to integers (Dynamixel goals): float may round a .5 the other way.
ROUNDED_OUTPUTS = {("torque_to_speed", "goal"), ("knee_level", "goal"), ("control_step", "goal")}


def _gain_bounds(robot: Robot, names: list[str]) -> list[tuple[float, float, float]]:
    out = []
    for n in names:
        p = robot.params[n]
        lo = -math.inf if p.min is None else p.min
        hi = math.inf if p.max is None else p.max
        out.append((p.value, lo, hi))
    return out


def _gains(robot: Robot, block: str, inp: str) -> list[str] | None:
    from balbot.codegen.controllers import GAIN_SECTIONS

    sections = {blk: sec for sec, blk in GAIN_SECTIONS.items()}
    if inp == "gains" and block in sections:
        return [p.name for p in robot.section(sections[block])]
    if inp == "params":
        return [p.name for p in robot.tunables()]
    return None


def sample_inputs(f: ca.Function, robot: Robot, n: int, rng: np.random.Generator
                  ) -> list[np.ndarray]:
    """``n`` samples of every input of ``f``: a list (one per input) of (n, size) arrays,
    already rounded to float32 (what the C code will see)."""
    block = f.name()
    out = []
    for i in range(f.n_in()):
        name, size = f.name_in(i), f.size1_in(i)
        gnames = _gains(robot, block, name)
        if gnames is not None:
            cols = []
            for gname, (v, lo, hi) in zip(gnames, _gain_bounds(robot, gnames), strict=True):
                if gname == "controller":  # a choice: one of its integers
                    cols.append(rng.integers(0, int(hi) + 1, n).astype(float))
                    continue
                a, b = (v * 0.5, v * 1.5) if v != 0 else (lo, min(hi, lo + 1.0))
                a, b = max(min(a, b), lo), min(max(a, b), hi)
                cols.append(rng.uniform(a, b, n))
            x = np.stack(cols, axis=1)
        else:
            rngs = RANGES.get((block, name)) or RANGES.get(("*", name))
            if rngs is None or len(rngs) != size:
                raise KeyError(f"no sampling range for {block}.{name}[{size}]")
            x = np.stack([rng.uniform(lo, hi, n) for lo, hi in rngs], axis=1)
            for idx in BINARY.get((block, name), ()):
                x[:, idx] = np.round(x[:, idx])
        out.append(x.astype(np.float32))
    return out
