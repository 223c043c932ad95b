"""Firmware configuration from the robot description: the live parameter table and the
compile-time constants (IDs, rates, limits) the core and the OpenCR layer use.

    cfg = firmware_config(robot, blocks)   # a plain, JSON-able manifest
    cfg["params"][3]["name"]               # -> param id 3's name (robot.tunables() order)

Templates only ever see this manifest, never the Robot object.
"""

from __future__ import annotations

import math
import re
from typing import Any

import casadi as ca
from balbot.codegen.controllers import GAIN_SECTIONS
from balbot.codegen.model import reduced_model
from balbot.codegen.orientation import NAMES, ORIENTATIONS
from balbot.codegen.robot import Robot
from balbot.codegen.units import Units

__all__ = ["firmware_config", "ConfigError"]


# Safety margin on the balance SMC's r2/r1 (eq. 31): c_theta's denominator r1*B4 + r2*B2 of
# the reduced model (B4 < 0 < B2) crosses zero at r2/r1 = -B4/B2, and the sliding dynamics are
# unstable above it (tests/controllers/test_stability.py). The firmware refuses r1, r2 with
# r2 >= R2_OVER_R1_MARGIN * (-B4/B2) * r1.
R2_OVER_R1_MARGIN = 0.9

# Core constants taken from robot.toml as integers (name in the file -> C macro).
_INT_CONSTANTS = {
    "control_rate_hz": "CONTROL_RATE_HZ",
    "wheel_id_left": "DXL_ID_WHEEL_L",
    "wheel_id_right": "DXL_ID_WHEEL_R",
    "knee_id_left": "DXL_ID_KNEE_L",
    "knee_id_right": "DXL_ID_KNEE_R",
    "dxl_baud": "DXL_BAUD",
    "return_delay_time": "DXL_RETURN_DELAY",
    "velocity_p_gain": "DXL_VELOCITY_P_GAIN",
    "velocity_i_gain": "DXL_VELOCITY_I_GAIN",
    "velocity_limit_units": "WHEEL_GOAL_LIMIT",
    "knee_zero_ticks": "KNEE_ZERO_TICKS",
    "knee_profile_velocity": "DXL_KNEE_PROFILE_VELOCITY",
    "knee_profile_acceleration": "DXL_KNEE_PROFILE_ACCELERATION",
    "track_queue_points": "TRACK_QUEUE_POINTS",
    # the mounting signs baked into the generated blocks (the live wheel_dir_* default)
    "wheel_dir_left": "WHEEL_DIR_BAKED_L",
    "wheel_dir_right": "WHEEL_DIR_BAKED_R",
}


class ConfigError(ValueError):
    """The robot description does not fit what the firmware needs."""


def _c_float(v: float) -> str:
    if math.isinf(v):
        return "-FLT_MAX" if v < 0 else "FLT_MAX"
    s = repr(float(v))
    if "e" not in s and "." not in s:
        s += ".0"
    return s + "f"


def _int(robot: Robot, name: str) -> int:
    v = robot[name]
    if v != int(v):
        raise ConfigError(f"{name}: expected an integer, got {v}")
    return int(v)


def firmware_config(robot: Robot, blocks: dict[str, ca.Function]) -> dict[str, Any]:
    """Everything the templates render, validated against the blocks' gains sizes."""
    tunables = robot.tunables()
    if len(tunables) > 65535:
        raise ConfigError("more than 65535 parameters do not fit the protocol's u16 id")
    params = []
    for i, p in enumerate(tunables):
        if len(p.name) > 20:  # param_value.name is char[20]
            raise ConfigError(f"parameter name {p.name!r} is longer than 20 characters")
        params.append({
            "id": i, "name": p.name, "macro": "BALBOT_P_" + p.name.upper(),
            "value": _c_float(p.value), "min": _c_float(-math.inf if p.min is None else p.min),
            "max": _c_float(math.inf if p.max is None else p.max),
            "section": p.section, "unit": p.unit,
        })
    gains = []
    for section, block in GAIN_SECTIONS.items():
        ids = [i for i, p in enumerate(tunables) if p.section == section]
        if not ids or ids != list(range(ids[0], ids[0] + len(ids))):
            raise ConfigError(f"[{section}] must be one contiguous run of tunables")
        f = blocks[block]
        n = int(f.size1_in(f.index_in("gains")))
        if n != len(ids):
            raise ConfigError(f"block {block}: gains input has {n} entries, "
                              f"[{section}] has {len(ids)}")
        gains.append({"macro": "BALBOT_GAINS_" + section.split(".")[1].upper(),
                      "first": ids[0], "count": len(ids), "block": block})
    ints = []
    for name, macro in _INT_CONSTANTS.items():
        ints.append({"macro": "BALBOT_" + macro, "value": _int(robot, name), "name": name})
    for name in ("velocity_p_gain", "velocity_i_gain"):  # XM430 e-manual range 0 ~ 16,383
        if not 0 <= _int(robot, name) <= 16383:
            raise ConfigError(f"{name}={robot[name]:g} is outside the XM430's 0..16383")
    rate = _int(robot, "control_rate_hz")
    if 1_000_000 % rate:
        raise ConfigError(f"control_rate_hz={rate} does not divide 1 s into whole microseconds")
    knee_ticks = [Units(robot).knee_ticks(robot[k]) for k in ("knee_min", "knee_max")]
    lo, hi = sorted(knee_ticks)
    floats = [
        {"macro": "BALBOT_CONTROL_T", "value": _c_float(1.0 / rate), "doc": "control period T, s"},
        {"macro": "BALBOT_DXL_PROTOCOL", "value": _c_float(robot["dxl_protocol"]),
         "doc": "Dynamixel protocol version"},
    ]
    ints += [
        {"macro": "BALBOT_CONTROL_PERIOD_US", "value": 1_000_000 // rate, "name": "1/rate"},
        {"macro": "BALBOT_KNEE_GOAL_MIN", "value": math.ceil(lo), "name": "knee_min in ticks"},
        {"macro": "BALBOT_KNEE_GOAL_MAX", "value": math.floor(hi), "name": "knee_max in ticks"},
    ]
    rm = reduced_model(robot)
    if not (rm.B4 < 0.0 < rm.B2):
        raise ConfigError(f"reduced model B2={rm.B2:g}, B4={rm.B4:g}: expected B4 < 0 < B2")
    r2_over_r1_max = R2_OVER_R1_MARGIN * (-rm.B4 / rm.B2)
    r1, r2 = robot["r1"], robot["r2"]
    if not r2 < r2_over_r1_max * r1:
        raise ConfigError(f"r2/r1 = {r2 / r1:g} is not below {r2_over_r1_max:.4g} "
                          f"({R2_OVER_R1_MARGIN} * -B4/B2): the balance SMC would be unstable")
    floats.append({"macro": "BALBOT_R2_OVER_R1_MAX", "value": _c_float(r2_over_r1_max),
                   "doc": f"balance SMC needs r2 < this * r1 ({R2_OVER_R1_MARGIN} * -B4/B2, "
                          "codegen.model.reduced_model)"})
    digest = robot.digest()
    if not re.fullmatch(r"[0-9a-f]{16}", digest):
        raise ConfigError(f"robot digest {digest!r} is not 16 hex digits")
    for name in ("wheel_dir_left", "wheel_dir_right"):
        if robot[name] not in (-1.0, 1.0):
            raise ConfigError(f"{name}={robot[name]:g}: a mounting sign is +1 or -1")
    # imu_orientation k: body axis i = sign * board axis (the signed permutation's row i)
    orient = [{"index": k, "name": NAMES[k],
               "axis": [next(j for j in range(3) if m[i][j]) for i in range(3)],
               "sign": [sum(m[i]) for i in range(3)]} for k, m in enumerate(ORIENTATIONS)]
    return {"params": params, "gains": gains, "ints": ints, "floats": floats,
            "orientations": orient,
            "robot_digest": digest, "param_count": len(params),
            "r2_over_r1_max_text": f"{r2_over_r1_max:.3f}"}
