"""control_step's output vectors carry each entry under its own name: every STATE entry (and
the simple TELEMETRY ones) equals a hand calculation from the sensor words, so two swapped
entries fail here, and an entry missing from or foreign to a layout is refused by name.

The case: cIMU attitude (attitude_source 0), SMC, setpoint mode, no reset, accelerometer
reading zero (implausible: the attitude block predicts from the gyro alone), unequal odometry
radii so that left and right differ."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from balbot.codegen import controllers
from balbot.codegen import robot as robot_description
from balbot.codegen.controllers import CMD, GOAL, REF, SENSORS, STATE, TELEMETRY
from balbot.codegen.fbfn import WEIGHTS as FBFN_WEIGHTS

T = 1 / 200  # control_rate_hz
VEL_UNIT = 0.229 * 2 * math.pi / 60  # XM430 e-manual: 0.229 rev/min per LSB
TICK = 2 * math.pi / 4096
GYRO_LSB = 16.4 * 180 / math.pi  # 16.4 LSB per deg/s (+-2000 dps range), per rad/s
DIR = (1, -1)  # the right wheel servo is mounted mirrored
HALF_TRACK = 0.1  # Table 1's b (the knee law's; the odometry's is the live gain below)
R_L, R_R, B_O = 0.098, 0.103, 0.105  # [gains.odometry], unequal on purpose
K_ROLL, K_RATE, DL_MAX = 20.0, 1.0, 0.06  # [gains.knee] defaults
MAX_ACCEL, MAX_YAW_ACCEL = 1.0, 6.0
SETTLE_DPS, SETTLE_S = 1.0, 0.25
ALPHA, ALPHA_V_EPS = 2.0, 0.02  # [gains.motion]
K_ALPHA, R1, R2, K_I = 5.0, 1.0, 1.5, 0.6  # [gains.balance]

SENS = {"roll_deg": 1.5, "pitch_deg": 2.0, "gyro_x_raw": 30.0, "gyro_y_raw": -50.0,
        "gyro_z_raw": 20.0, "wheel_vel_l": 40.0, "wheel_vel_r": -45.0, "wheel_dticks_l": 7.0,
        "wheel_dticks_r": -9.0, "knee_ticks_l": 2060.0, "knee_ticks_r": 2030.0,
        "battery_v": 12.0, "acc_x_raw": 0.0, "acc_y_raw": 0.0, "acc_z_raw": 0.0}
REFS = {"x_r": 0.4, "y_r": -0.2, "theta_r": 0.3, "v_r": 0.15, "w_r": 0.0, "dt": T}


def hand_case() -> tuple[dict, dict, dict, dict]:
    """(state in, cmd, expected state_next by name, expected telemetry by name)."""
    pitch = math.radians(SENS["pitch_deg"])
    prate = SENS["gyro_y_raw"] / GYRO_LSB
    roll = math.radians(SENS["roll_deg"])
    roll_gyro = SENS["gyro_x_raw"] / GYRO_LSB
    wrel = [SENS[f"wheel_vel_{s}"] * VEL_UNIT * DIR[i] for i, s in enumerate("lr")]
    dphi = [SENS[f"wheel_dticks_{s}"] * TICK * DIR[i] for i, s in enumerate("lr")]
    gl, gr = R_L * (wrel[0] + prate), R_R * (wrel[1] + prate)
    v, yaw_rate = (gl + gr) / 2, (gr - gl) / (2 * B_O)
    # previous pitch: 0.01 deg more than the gyro explains -> drift input 2 deg/s
    pitch_prev = pitch - T * prate - math.radians(0.01)
    st = {"x": 1.0, "y": -0.5, "theta": 0.7, "z": 0.1, "w_prev_l": 0.3, "w_prev_r": -0.2,
          "dl": 0.01, "pitch_prev": pitch_prev, "v_ref_prev": 0.05, "w_ref_prev": -0.1,
          "att_drift": 0.5, "att_settle": 0.1, "pitch_hat": 0.04, "v_prev": v,
          "pitch_rate_prev": prate, "roll_hat": -0.02}
    # FBFN weights, all different; controller 0 (SMC) does not adapt them: held
    fb = {n: (-1) ** i * (0.0123 + 0.0371 * i) for i, n in enumerate(FBFN_WEIGHTS)}
    st |= fb
    # setpoints inside the rate limits (and far inside the speed limits): reached at once
    cmd = {"track": 0.0, "v_sp": st["v_ref_prev"] + 0.3 * MAX_ACCEL * T,
           "w_sp": st["w_ref_prev"] + 0.2 * MAX_YAW_ACCEL * T, "knee_height": 0.0, "reset": 0.0}
    dpitch = pitch - pitch_prev
    ds_l, ds_r = R_L * (dphi[0] + dpitch), R_R * (dphi[1] + dpitch)
    ds, dth = (ds_l + ds_r) / 2, (ds_r - ds_l) / (2 * B_O)
    heading = st["theta"] + dth / 2
    drift = st["att_drift"] + T / (0.5 + T) * (2.0 - st["att_drift"])
    assert abs(drift) < SETTLE_DPS
    nxt = {"x": st["x"] + ds * math.cos(heading), "y": st["y"] + ds * math.sin(heading),
           "theta": st["theta"] + dth, "z": st["z"] + T * (v - cmd["v_sp"]),
           "dl": st["dl"] - 2 * HALF_TRACK * T * (K_ROLL * roll + K_RATE * roll_gyro),
           "pitch_prev": pitch, "v_ref_prev": cmd["v_sp"], "w_ref_prev": cmd["w_sp"],
           "att_drift": drift, "att_settle": min(st["att_settle"] + T, SETTLE_S),
           "pitch_hat": st["pitch_hat"] + T * prate,
           "roll_hat": st["roll_hat"] + T * (roll_gyro + yaw_rate * math.sin(st["pitch_hat"])),
           "v_prev": v, "pitch_rate_prev": prate, **fb}
    step = REFS["v_r"] * REFS["dt"]  # w_r = 0: a straight step
    tel = {"pitch": pitch, "pitch_rate": prate, "roll": roll, "roll_rate": roll_gyro, "v": v,
           "yaw_rate": yaw_rate, "x": nxt["x"], "y": nxt["y"], "theta": nxt["theta"],
           "x_ref": REFS["x_r"] + step * math.cos(REFS["theta_r"]),
           "y_ref": REFS["y_r"] + step * math.sin(REFS["theta_r"]),
           "theta_ref": REFS["theta_r"], "v_ref": cmd["v_sp"], "w_ref": cmd["w_sp"],
           "knee_l": 1.5708 + 12 * TICK, "knee_r": 1.5708 - 18 * TICK}
    # tracking errors of the new pose against the new reference (eq. 39-40, 44)
    dx, dy = tel["x_ref"] - nxt["x"], tel["y_ref"] - nxt["y"]
    th = nxt["theta"]
    e1, e2 = math.cos(th) * dx + math.sin(th) * dy, -math.sin(th) * dx + math.cos(th) * dy
    e3 = math.remainder(tel["theta_ref"] - th, 2 * math.pi)
    e3b = e3 + ALPHA * math.tanh(REFS["v_r"] / ALPHA_V_EPS) * e2
    tel |= {"fbfn_w": max(abs(w) for w in fb.values()),
            "e1": e1, "e2": e2, "e3": e3, "lyap": 0.5 * (e1**2 + e2**2 + e3b**2),
            # the sliding surfaces, eq. 23 and 29-31 (z: the state's, no reset)
            "s_eta": yaw_rate - cmd["w_sp"],
            "s1": R1 * (prate + K_ALPHA * pitch) + R2 * (v - cmd["v_sp"] + K_I * st["z"])}
    return st, cmd, nxt, tel


@pytest.fixture(scope="module")
def robot() -> robot_description.Robot:
    return robot_description.load()


@pytest.fixture(scope="module")
def step_out(robot: robot_description.Robot) -> tuple[dict, dict, dict]:
    f = controllers.build_blocks(robot)["control_step"]
    names = [p.name for p in robot.tunables()]
    par = controllers.default_params(robot)
    for n, val in {"attitude_source": 0, "controller": 0, "odo_radius_left": R_L,
                   "odo_radius_right": R_R, "odo_half_track": B_O}.items():
        par[names.index(n)] = val
    st, cmd, _, _ = hand_case()
    goal, st_next, tel = f([SENS[n] for n in SENSORS], [st[n] for n in STATE],
                           [REFS[n] for n in REF], [cmd[n] for n in CMD], par)

    def as_dict(v: ca.DM, layout: list[str]) -> dict[str, float]:
        return dict(zip(layout, np.array(v).ravel().tolist(), strict=True))
    return as_dict(goal, GOAL), as_dict(st_next, STATE), as_dict(tel, TELEMETRY)


def test_the_hand_values_tell_every_state_entry_apart() -> None:
    """Precondition of the next test: a swap of any two checked entries changes a value."""
    _, _, nxt, _ = hand_case()
    vals = sorted(nxt.values())
    assert min(b - a for a, b in zip(vals[:-1], vals[1:], strict=True)) > 1e-6


def test_each_state_next_entry_is_the_update_of_its_own_name(step_out) -> None:
    goal, got, _ = step_out
    _, _, want, _ = hand_case()
    bad = [f"{n}: {got[n]!r}, by hand {want[n]!r}" for n in want
           if not math.isclose(got[n], want[n], rel_tol=1e-9, abs_tol=1e-12)]
    assert not bad, "\n".join(bad)
    # the wheel commands (their SMC is tested elsewhere) are what the wheel goals round
    assert abs(got["w_prev_l"] - got["w_prev_r"]) > 5 * VEL_UNIT
    for i, s in enumerate("lr"):
        units = got[f"w_prev_{s}"] * DIR[i] / VEL_UNIT
        assert goal[f"wheel_goal_{s}"] == math.floor(units + 0.5), s


def test_the_knee_goals_are_the_legs_of_their_own_side(step_out) -> None:
    """Law of cosines, 0.1 m thigh and shin: the left leg is dl/2 longer than nominal."""
    goal, _, _ = step_out
    _, _, nxt, _ = hand_case()
    a = c = 0.1
    q_nom = 1.5708
    nominal = math.sqrt(a * a + c * c - 2 * a * c * math.cos(q_nom))
    for s, sign in (("l", 1), ("r", -1)):
        length = nominal + sign * nxt["dl"] / 2
        q = math.acos((a * a + c * c - length**2) / (2 * a * c))
        assert goal[f"knee_goal_{s}"] == math.floor(2048 + (q - q_nom) / TICK + 0.5), s
    assert goal["knee_goal_l"] != goal["knee_goal_r"]


def test_telemetry_entries_carry_their_own_names(step_out) -> None:
    """All but c_theta and c_y (the SMC laws themselves, tested in tests/controllers)."""
    _, _, got = step_out
    _, _, _, want = hand_case()
    bad = [f"{n}: {got[n]!r}, by hand {want[n]!r}" for n in want
           if not math.isclose(got[n], want[n], rel_tol=1e-9, abs_tol=1e-12)]
    assert not bad, "\n".join(bad)


def test_a_layout_refuses_a_missing_or_a_foreign_entry_by_name() -> None:
    x = ca.SX.sym("x")
    entries = {n: x for n in STATE}
    assert controllers._by_name("state_next", STATE, entries).numel() == len(STATE)
    with pytest.raises(ValueError, match="no entry for \\['roll_hat'\\]"):
        controllers._by_name("state_next", STATE, {n: x for n in STATE if n != "roll_hat"})
    with pytest.raises(ValueError, match="not in its layout \\['roll_estimate'\\]"):
        controllers._by_name("state_next", STATE, entries | {"roll_estimate": x})
    with pytest.raises(ValueError, match="not scalar: \\['z'\\]"):
        controllers._by_name("state_next", STATE, entries | {"z": ca.SX.sym("z", 2)})
