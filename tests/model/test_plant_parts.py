"""The plant's parts against their datasheets (not against our own formulas)."""

import math

import numpy as np
import pytest
from balbot.codegen.robot import load
from balbot.hil.plant import (
    PLANT_PARAMS,
    SIM_ONLY,
    STATE,
    build_plant,
    imu,
    initial_state,
    plant_inputs,
    validate_overrides,
)
from balbot.hil.plant.actuator import XM430
from balbot.hil.plant.battery import supply_voltage

RPM = 2 * math.pi / 60


@pytest.fixture(scope="module")
def robot():
    return load()


def _stall_torque(robot, volts):
    m = XM430(robot)
    # full duty, output held: a dynamometer approaches stall while motoring (w -> 0+), so
    # the gear's motoring efficiency applies
    return float(m.torque(m.current(1.0, volts, 0.0, 1.0), 1.0))


def _no_load_speed(robot, volts):
    """Full duty, no load: motor torque = the gear's friction (viscous + Coulomb), bisection."""
    m = XM430(robot)
    cv, cc, ws = (robot["viscous_friction"], robot["coulomb_friction"],
                  robot["coulomb_smoothing"])
    lo, hi = 0.0, 20.0
    for _ in range(100):
        w = (lo + hi) / 2
        net = (float(m.torque(m.current(1.0, volts, w, 1.0), w)) - cv * w
               - cc * math.tanh(w / ws))
        lo, hi = (w, hi) if net > 0 else (lo, w)
    return lo


@pytest.mark.parametrize("volts, stall_nm, no_load_rpm", [
    (12.0, 4.1, 46.0),   # XM430-W350 datasheet: 4.1 N m (12 V, 2.3 A), 46 rev/min at 12 V
    (11.1, 3.8, 43.0),   # and 3.8 N m (11.1 V, 2.1 A), 43 rev/min at 11.1 V
])
def test_xm430_stall_torque_and_no_load_speed_are_the_datasheets(robot, volts, stall_nm,
                                                                 no_load_rpm):
    assert _stall_torque(robot, volts) == pytest.approx(stall_nm, rel=0.03)
    assert _no_load_speed(robot, volts) / RPM == pytest.approx(no_load_rpm, rel=0.03)


def test_xm430_stall_current_is_the_datasheets(robot):
    m = XM430(robot)
    assert float(m.current(1.0, 12.0, 0.0, 1.0)) == pytest.approx(2.3, rel=0.03)  # 2.3 A


def test_xm430_velocity_gains_use_the_e_manuals_scaling(robot):
    """e-manual: KvP = P(TBL)/128, KvI = I(TBL)/65536; PWM Limit 885 = 100 %."""
    r = robot.with_overrides({"velocity_p_gain": 100, "velocity_i_gain": 1920})
    m = XM430(r)
    assert m.kvp == 100 / 128 and m.kvi == 1920 / 65536
    # 10 units of error, empty integrator: 7.8 PWM (0.88 % duty), far from the limit
    raw, sat = m.pwm(10.0, 0.0)
    assert float(raw) == pytest.approx(7.8125) and float(sat) == pytest.approx(7.8125)
    raw, sat = m.pwm(5000.0, 0.0)
    assert float(sat) == 885.0


def test_xm430_torque_off_draws_no_current(robot):
    assert float(XM430(robot).current(0.5, 12.0, 3.0, 0.0)) == 0.0


def test_battery_sags_by_its_internal_resistance_under_two_stalled_servos(robot):
    """Hand calculation: V = Voc - Rb (I0 + 2 i), i = V / Rm at full duty, stalled:
    V (1 + 2 Rb / Rm) = Voc - Rb I0 -> 12 - 0.06 * 0.3 = 11.982; / (1 + 0.12 / 5.2)
    = 11.982 / 1.0230769 = 11.7117 V."""
    m = XM430(robot)
    v = float(supply_voltage(robot, m, 12.0, [1.0, 1.0], [0.0, 0.0], [1.0, 1.0]))
    assert v == pytest.approx(11.7117, abs=1e-3)
    idle = float(supply_voltage(robot, m, 12.0, [0.0, 0.0], [0.0, 0.0], [1.0, 1.0]))
    assert idle == pytest.approx(12.0 - 0.06 * 0.3)


def test_the_composed_plant_reports_the_sagging_supply_at_full_duty(robot):
    """The composed plant at rest with both servos' integrators at the PWM limit (full
    duty, zero speed): its supply output is the two-stalled-servo sag above (11.71 V)."""
    r = robot.with_overrides({"battery_voltage": 12.0})
    f = build_plant(r)
    x = initial_state(r)
    x[9] = x[10] = 885.0  # integrators at the limit: full duty
    u = np.array([200.0, -200.0, 2048.0, 2048.0])  # forward on both (right mounted mirrored)
    v = float(f["supply"](x, u, plant_inputs(r)))
    assert v == pytest.approx(11.7117, abs=2e-3)


def test_plant_params_are_refused_unless_they_act(robot):
    for bad, match in [({"stall_torque": 2.0}, "not a plant parameter"),
                       ({"k1": 1.0}, "use --param"),
                       ({"ground_mux": 0.5}, "not a plant parameter"),
                       ({"body_mass": float("inf")}, "finite")]:
        with pytest.raises(ValueError, match=match):
            validate_overrides(robot, bad)
    with pytest.raises(ValueError, match="only `balbot sim`"):
        validate_overrides(robot, {"init_pitch_deg": 1.0}, emulator=True)
    assert SIM_ONLY <= PLANT_PARAMS
    for name in PLANT_PARAMS:  # every accepted name has bounds in robot.toml
        p = robot.params[name]
        assert p.min is not None and p.max is not None, name


# Run settings rather than plant equations: checked where they act (sim/emulator tests).
_RUN_SETTINGS = {"plant_rate_hz", "actuation_latency", "battery_voltage", "step_height",
                 "step_distance", "step_ramp"} | SIM_ONLY

# --- every parameter's effect: its sign and size by hand ---------------------------------
# Each parameter is changed (mostly by -10 %) in a state chosen so that it acts through one
# equation that the test writes out by hand; the plant's one-step rate of the state named
# (20 kHz: (x_next - x) / dt) or its sensor output must move by the hand-computed amount, so a
# wrong sign, a wrong factor or a parameter acting in the wrong place fails.
# Hand model (robot.toml values; free floor at t = 0: the bristles relaxed, no tyre force):
#   XM430: duty d = sat / 885, i = (d V - k N w_m) / R_m, T = N k i (x eta motoring, / eta_b
#   braking, x 1 at zero speed), w_m' = T / J_r with the gear in its play;
#   supply V = V_oc - R_b (I_0 + sum d i) (solved by iteration); wheel: I_wa phi'' = tau_gear
#   - c_v w - c_c tanh(w / w_s) - R F; tyre F = -N (sigma0 z + sigma1 z'), z' = phi(a)(s - a z).
# 1 MHz (beyond robot.toml's 20 kHz bound, which is for runs): one step's (x_next - x) / dt is
# then the rate at the state itself within 0.1 % (at 20 kHz the motors speed up within the
# step enough to take 4 % off their current)
F20K = 1e6
UNIT = 0.229 * 2 * math.pi / 60          # rad/s per velocity unit (e-manual)
LIPO = tuple(3 * v for v in (3.27, 3.69, 3.73, 3.77, 3.80, 3.84, 3.87, 3.95, 4.02, 4.11, 4.20))
SLA = (11.80, 11.88, 11.96, 12.04, 12.12, 12.20, 12.28, 12.36, 12.48, 12.59, 12.70)


def _interp(x, xs, ys):
    return float(np.interp(x, xs, ys))


def _voc(P, q_ah, v0=12.0):
    """Rest voltage after q_ah from a pack that rested at v0 (the chemistry's curve)."""
    table = SLA if P["battery_chemistry"] == 1 else LIPO
    soc = np.linspace(0, 1, 11)
    s0 = _interp(v0, table, soc)
    s = max(s0 - q_ah / P["battery_capacity_ah"], 0.0)
    return v0 + _interp(s, soc, table) - _interp(s0, soc, table)


def _supply(P, voc, duties, w_m):
    ke, R, Rb = P["motor_torque_constant"] * P["gear_ratio"], P["motor_resistance"], \
        P["battery_resistance"]
    v = voc
    for _ in range(100):
        v = voc - Rb * (P["board_current"] + sum(d * (d * v - ke * w) / R
                                                 for d, w in zip(duties, w_m, strict=True)))
    return v


def _motor_torque(P, d, v, w_m, w_out):
    kn = P["gear_ratio"] * P["motor_torque_constant"]      # N k, also the back-EMF k_e
    t = kn * (d * v - kn * w_m) / P["motor_resistance"]
    if w_out == 0:
        return t
    return t * P["gear_efficiency"] if t * w_out > 0 else t / P["gear_efficiency_back"]


def _duties(P, goal_units, west, integ):
    kvp = P["velocity_p_gain"] / 128
    out = []
    for g, w, i in zip(goal_units, west, integ, strict=True):
        raw = kvp * (g - w / UNIT) + i
        out.append(max(min(raw, P["pwm_limit"]), -P["pwm_limit"]) / 885)
    return out


def _servo(P):
    """u = (80, -30): left saturated (integrator 900 past the limit, estimate 0.5 rad/s),
    right at 30 x 2000/128 = 468.75 PWM; 0.5 A h drawn; motors still, gears in their play."""
    d = _duties(P, (80, 30), (0.5, 0.0), (900, 0.0))
    v = _supply(P, _voc(P, 0.5), d, (0, 0))
    J = P["reflected_inertia"]
    return {"supply": v, "wm_l": _motor_torque(P, d[0], v, 0, 0) / J,
            "wm_r": _motor_torque(P, d[1], v, 0, 0) / J,
            "pi_r": P["velocity_i_gain"] / 65536 * P["servo_loop_rate_hz"] * 30,
            "pi_l": -(900 - P["pwm_limit"]) / P["servo_antiwindup_time"],
            "west_l": -0.5 / P["speed_estimate_lag"]}


def _tyre_torque(P, R, z, w):
    """The floor's torque on a wheel turning at w (rad/s) on the still robot (slip -R w)
    with its bristles at z: R F with F = -N (sigma0 z + sigma1 z'), on the friction circle."""
    N = _load(P)
    C, ell, s1, mu = (P["ground_slip_stiffness"], P["ground_relaxation_length"],
                      P["ground_tyre_damping"], P["ground_mu"])
    s = -R * w
    a = C / ell * abs(s) / mu + R * abs(w) / ell
    zdot = (math.tanh(a / 1000) / (a / 1000) if a > 0 else 1.0) * (s - a * z)
    F = -N * (C / ell * z + s1 * zdot)
    F = max(min(F, mu * N), -mu * N)
    return -R * F


def _friction(P, w):
    return P["viscous_friction"] * w + P["coulomb_friction"] * math.tanh(w / P["coulomb_smoothing"])


def _eff(P):
    """u = (80, -30), left motoring at 2 rad/s (full duty), right braking: back-driven at
    6 rad/s against duty 0.53 (k N w = 14.7 V > d V)."""
    d = _duties(P, (80, 30), (0, 0), (0, 0))
    v = _supply(P, 12.0, d, (2.0, 6.0))
    J = P["reflected_inertia"]
    # the left wheel: its gear in the play, friction at 2 rad/s, the tyre slipping 0.2 m/s
    return {"wm_l": _motor_torque(P, d[0], v, 2.0, 2.0) / J,
            "wm_r": _motor_torque(P, d[1], v, 6.0, 6.0) / J,
            "dphi_l": (_tyre_torque(P, P["R_l"], 0.0, 2.0) - _friction(P, 2.0))
            / P["wheel_iaxle"]}


def _smooth(P):
    """Torque off, the left wheel turning at 0.05 rad/s: friction c_v w + c_c tanh(w/w_s)."""
    return {"dphi_l": (_tyre_torque(P, P["R_l"], 0.0, 0.05) - _friction(P, 0.05))
            / P["wheel_iaxle"]}


def _gear(P):
    """Torque off, the left gear 0.004 rad into its play's flank, the motor 1 rad/s ahead:
    tau = k_g (0.004 - h) + c_g x 1 on the wheel."""
    h = math.radians(P["gear_backlash_deg"]) / 2
    tau = P["gear_stiffness"] * (0.004 - h) + P["gear_damping"] * 1.0
    return {"dphi_l": tau / P["wheel_iaxle"]}


def _load(P):
    return (P["body_mass"] + 2 * P["wheel_mass"]) * P["gravity"] / 2


def _tyre(P):
    """Torque off, the left bristles 0.1 mm deflected, the wheel turning at 0.1 rad/s on the
    still robot (slip -R phi'): the tyre's torque on the wheel R F, less the friction."""
    return {"dphi_l": (_tyre_torque(P, P["R_l"], 1e-4, 0.1) - _friction(P, 0.1))
            / P["wheel_iaxle"]}


def _yaw(P):
    """Torque off, at rest, the left bristles +0.1 mm and the right -0.1 mm: the floor turns
    the robot, psi'' = 2 b N sigma0 z / (I_zz + 2 I_wd + 2 M_w b^2), and spins the right
    wheel, phi_R'' = -R_R N sigma0 z / I_wa."""
    b, N, s0 = P["half_track"], _load(P), P["ground_slip_stiffness"] / P["ground_relaxation_length"]
    Ipsi = P["body_izz"] + 2 * P["wheel_idiam"] + 2 * P["wheel_mass"] * b * b
    return {"dyaw": 2 * b * N * s0 * 1e-4 / Ipsi,
            "dphi_r": -P["R_r"] * N * s0 * 1e-4 / P["wheel_iaxle"]}


def _tilt(P, psid=0.0):
    """Torque off, at rest 0.05 rad forward (turning at psi' with the wheels rolling along):
    the wheeled pendulum on a free floor, by Lagrange on (x, theta) (CoM at L, I_yy about it):
    m x'' + M L c th'' - M L s psi'^2 = F,
    (I_yy + M L^2) th'' + M L c x'' - psi'^2 s c (I_xx - I_zz + M L^2) = M g L s + F L c,
    F = -M g sin(slope): a ramp's gravity along the ground, at the CoM (heading along x)."""
    M, L, g = P["body_mass"], P["com_height"], P["gravity"]
    m = M + 2 * P["wheel_mass"]
    s, c = math.sin(0.05), math.cos(0.05)
    F = -M * g * math.sin(math.radians(P["ground_slope_deg"]))
    num = M * g * L * s + psid**2 * s * c * (P["body_ixx"] - P["body_izz"] + M * L * L) \
        - (M * L) ** 2 * s * c * psid**2 / m + F * L * c * (1 - M / m)
    return {"dpitch": num / (P["body_iyy"] + M * L * L - (M * L * c) ** 2 / m)}


# (parameter, new value, scenario, hand model, state or output, relative tolerance)
_EFFECTS = [
    ("battery_resistance", 0.054, "servo", _servo, "supply", 0.02),
    ("board_current", 0.27, "servo", _servo, "supply", 0.02),
    ("battery_capacity_ah", 1.62, "servo", _servo, "supply", 0.02),
    ("battery_chemistry", 1, "servo", _servo, "supply", 0.02),
    ("pwm_limit", 796.5, "servo", _servo, "wm_l", 0.03),
    ("motor_resistance", 4.68, "servo", _servo, "wm_l", 0.03),
    ("motor_torque_constant", 0.006237, "servo", _servo, "wm_l", 0.03),
    ("gear_ratio", 318.15, "servo", _servo, "wm_l", 0.03),
    ("reflected_inertia", 0.00135, "servo", _servo, "wm_l", 0.03),
    ("velocity_p_gain", 1800, "servo", _servo, "wm_r", 0.03),
    ("velocity_i_gain", 7200, "servo", _servo, "pi_r", 0.03),
    ("servo_loop_rate_hz", 900, "servo", _servo, "pi_r", 0.03),
    ("servo_antiwindup_time", 0.0009, "servo", _servo, "pi_l", 0.03),
    ("speed_estimate_lag", 0.0036, "servo", _servo, "west_l", 0.03),
    ("gear_efficiency", 0.657, "eff", _eff, "wm_l", 0.03),
    ("gear_efficiency_back", 0.657, "eff", _eff, "wm_r", 0.03),
    ("viscous_friction", 0.009, "eff", _eff, "dphi_l", 0.05),
    ("coulomb_friction", 0.018, "smooth", _smooth, "dphi_l", 0.05),
    ("coulomb_smoothing", 0.045, "smooth", _smooth, "dphi_l", 0.05),
    ("gear_stiffness", 720.0, "gear", _gear, "dphi_l", 0.03),
    ("gear_damping", 0.45, "gear", _gear, "dphi_l", 0.03),
    ("gear_backlash_deg", 0.225, "gear", _gear, "dphi_l", 0.03),
    ("wheel_iaxle", 0.0027, "gear", _gear, "dphi_l", 0.03),
    ("ground_slip_stiffness", 13.5, "tyre", _tyre, "dphi_l", 0.05),
    ("ground_relaxation_length", 0.0045, "tyre", _tyre, "dphi_l", 0.05),
    ("ground_tyre_damping", 3.6, "tyre", _tyre, "dphi_l", 0.05),
    ("ground_mu", 0.72, "tyre", _tyre, "dphi_l", 0.05),
    ("wheel_radius", 0.09, "tyre", _tyre, "dphi_l", 0.05),
    ("wheel_radius_left", 0.09, "tyre", _tyre, "dphi_l", 0.05),
    ("wheel_radius_right", 0.09, "yaw", _yaw, "dphi_r", 0.05),
    ("half_track", 0.09, "yaw", _yaw, "dyaw", 0.05),
    ("body_izz", 0.01215, "yaw", _yaw, "dyaw", 0.05),
    ("wheel_idiam", 0.00108, "yaw", _yaw, "dyaw", 0.05),
    ("gravity", 8.829, "tilt", _tilt, "dpitch", 0.03),
    ("body_mass", 2.34, "tilt", _tilt, "dpitch", 0.03),
    ("com_height", 0.21726, "tilt", _tilt, "dpitch", 0.03),
    ("body_iyy", 0.14274, "tilt", _tilt, "dpitch", 0.03),
    ("wheel_mass", 0.0207, "tilt", _tilt, "dpitch", 0.1),
    ("body_ixx", 0.14274, "turn", lambda P: _tilt(P, 2.0), "dpitch", 0.1),
    ("ground_slope_deg", 8.0, "tilt", _tilt, "dpitch", 0.03),
]


def _state(robot, scenario):
    """(x, u, d) of a scenario (the hand models' docstrings)."""
    S = STATE.index
    x = initial_state(robot, pitch=0.05 if scenario in ("tilt", "turn") else 0.0)
    u = [0.0, 0.0, 2048.0, 2048.0]
    on = (1.0, 1.0)
    if scenario in ("servo", "eff"):
        u = [80.0, -30.0, 2048.0, 2048.0]      # the right servo mounted mirrored
    if scenario == "servo":
        x[S("pi_l")], x[S("west_l")], x[S("charge_ah")] = 900.0, 0.5, 0.5
    elif scenario == "eff":
        x[S("wm_l")] = x[S("dphi_l")] = 2.0
        x[S("wm_r")] = x[S("dphi_r")] = 6.0
    else:
        on = (0.0, 0.0)
    if scenario == "smooth":
        x[S("wm_l")] = x[S("dphi_l")] = 0.05
    elif scenario == "gear":
        x[S("gap_l")], x[S("wm_l")] = 0.004, 1.0
    elif scenario == "tyre":
        x[S("tyre_lon_l")], x[S("wm_l")], x[S("dphi_l")] = 1e-4, 0.1, 0.1
    elif scenario == "yaw":
        x[S("tyre_lon_l")], x[S("tyre_lon_r")] = 1e-4, -1e-4
    elif scenario == "turn":   # turning at 2 rad/s, the wheels rolling with it (no slip)
        x[S("dyaw")] = 2.0
        b, R = robot["half_track"], robot["wheel_radius"]
        x[S("dphi_l")], x[S("dphi_r")] = -b * 2.0 / R, b * 2.0 / R
        x[S("wm_l")], x[S("wm_r")] = x[S("dphi_l")], x[S("dphi_r")]
    return x, np.array(u), plant_inputs(robot, enable=on)


def _measure(robot, scenario, what):
    f = build_plant(robot)
    x, u, d = _state(robot, scenario)
    if what == "supply":
        return float(f["supply"](x, u, d))
    x1 = np.ravel(f["plant_step"](x, u, d))
    return (x1[STATE.index(what)] - x[STATE.index(what)]) * robot["plant_rate_hz"]


def _hand_params(robot, name=None, value=None):
    P = {n: robot[n] for n in PLANT_PARAMS}
    if name is not None:
        P[name] = value
    P["R_l"] = P["wheel_radius"] if name == "wheel_radius" else P["wheel_radius_left"]
    P["R_r"] = P["wheel_radius"] if name == "wheel_radius" else P["wheel_radius_right"]
    return P


@pytest.mark.parametrize("name, value, scenario, model, what, rtol", _EFFECTS,
                         ids=[e[0] for e in _EFFECTS])
def test_each_plant_parameter_moves_the_plant_by_the_hand_computed_amount(
        robot, name, value, scenario, model, what, rtol):
    r = robot.with_overrides({"plant_rate_hz": F20K})
    base, moved = _measure(r, scenario, what), _measure(r.with_overrides({name: value}),
                                                        scenario, what)
    hand0, hand1 = (model(_hand_params(r))[what], model(_hand_params(r, name, value))[what])
    # the base state itself by hand, then the change
    assert base == pytest.approx(hand0, rel=rtol), (name, base, hand0)
    want = hand1 - hand0
    assert abs(want) > 1e-9
    assert moved - base == pytest.approx(want, rel=rtol, abs=0), (name, moved - base, want)


def _butterworth_noise_scale(f3db, fs=400.0):
    """1 / the noise gain of a 2nd-order Butterworth low-pass, by its equivalent noise
    bandwidth: ENBW = f3db (pi / 4) / sin(pi / 4) = 1.1107 f3db, white samples come out with
    variance 2 ENBW / fs."""
    return math.sqrt(fs / (2 * 1.1107 * f3db))


def _imu_effects(robot):
    """(parameter, new value, raw word index (acc x y z, gyro x y z), hand change in LSB,
    relative tolerance). The turning, tilted state of _tilt(psi' = 2), every standard
    normal of the white noise at +100, the bias walk's Wiener processes at 1e6 sqrt(s).
    16384 LSB/g, 16.4 LSB/(deg/s); the noise drawn before the chip's DLPF is larger by
    _butterworth_noise_scale (MPU-9250: gyro 41 Hz, accel 44.8 Hz; ICM-20648 51.2, 50.4)."""
    g, acc_lsb = robot["gravity"], 16384 / robot["gravity"]     # LSB per m/s^2
    s, c, psid = math.sin(0.05), math.cos(0.05), 2.0
    th_dd = _tilt(_hand_params(robot), psid)["dpitch"]
    f_z = g * c                      # the body z specific force, less than 0.1 % of motion
    deg = math.radians(1.0)
    na, ng = 2300e-6 * 16384 * 100, 0.15 * 16.4 * 100    # LSB: 100 sigma before the DLPF
    return [
        ("imu_acc_noise_ug", 2070.0, 0, -0.1 * na * _butterworth_noise_scale(44.8), 0.05),
        ("imu_gyro_noise_dps", 0.135, 3, -0.1 * ng * _butterworth_noise_scale(41.0), 0.05),
        ("imu_chip", 1, 3, ng * (_butterworth_noise_scale(51.2)
                                 - _butterworth_noise_scale(41.0)), 0.1),
        ("imu_chip", 1, 2, na * (_butterworth_noise_scale(50.4)
                                 - _butterworth_noise_scale(44.8)), 0.1),
        ("imu_gyro_bias_x_dps", 2.0, 3, 16.4, 0.07),
        ("imu_gyro_bias_y_dps", -1.0, 4, 16.4, 0.07),
        ("imu_gyro_bias_z_dps", 1.5, 5, 16.4, 0.07),
        # 5.7e-5 x 1e6 = 57 deg/s of walk on each axis
        ("imu_gyro_bias_walk_dps_rts", 5.13e-5, 4, -0.1 * 57 * 16.4, 0.02),
        # the board pitched 1 deg further forward: f_x' = f_x - sin(1 deg) f_z
        ("imu_pitch_bias_deg", 1.0, 0, -math.sin(deg) * f_z * acc_lsb, 0.02),
        # rolled 1 deg: f_y' = f_y + sin(1 deg) f_z (roll = atan2(f_y, f_z))
        ("imu_roll_bias_deg", 1.0, 1, math.sin(deg) * f_z * acc_lsb, 0.02),
        # 5 cm ahead of the axle, turning at 2 rad/s: centripetal -psi'^2 x cos^2(pitch)
        ("imu_mount_x", 0.05, 0, -psid**2 * c * c * 0.05 * acc_lsb, 0.02),
        # 5 cm lower: the pitch acceleration's h th'' and the turn's -psi'^2 h s c along x
        ("imu_mount_z", 0.05, 0, -0.05 * (th_dd - psid**2 * s * c) * acc_lsb, 0.03),
    ]


def test_each_imu_parameter_moves_the_raw_words_by_the_hand_computed_amount(robot):
    r = robot.with_overrides({"plant_rate_hz": F20K})
    noise = np.r_[np.full(imu.NWHITE, 100.0), np.full(imu.NWALK, 1e6)]

    def words(rr):
        x, u, d = _state(rr, "turn")
        acc, gyro = build_plant(rr)["imu_raw"](x, u, d, noise)
        return np.r_[np.ravel(acc), np.ravel(gyro)]

    base = words(r)
    for name, value, k, want, rtol in _imu_effects(r):
        got = words(r.with_overrides({name: value}))[k] - base[k]
        # the words are rounded to whole LSB: 1 LSB besides the tolerance
        assert got == pytest.approx(want, rel=rtol, abs=1.0), (name, k, got, want)


def test_the_knee_servo_follows_its_lag_then_its_slew_limit(robot):
    """Position mode as a critically damped second-order lag: the knee's rate goal is
    (goal - knee) / tau within +-speed, and the rate follows it with tau / 4, so from rest
    knee'' = 4 rate_goal / tau. 10 ticks ahead (10 x 2 pi / 4096 = 0.01534 rad): 1.0227 rad/s
    of rate goal at tau 15 ms, knee'' 272.7 rad/s^2 (373.9 at 13.5 ms with its 1.1363 rad/s);
    200 ticks ahead: the slew limit, 4.8 rad/s, knee'' 1280 (1152 at 90 % of the speed)."""
    r = robot.with_overrides({"plant_rate_hz": F20K})

    def accel(rr, ahead):
        f = build_plant(rr)["plant_step"]
        x, _u, d = _state(rr, "rest")
        x1 = np.ravel(f(x, [0.0, 0.0, 2048.0 + ahead, 2048.0], d))
        assert x[STATE.index("dknee_l")] == 0.0
        return (x1[STATE.index("dknee_l")] - x[STATE.index("dknee_l")]) * F20K

    step = 10 * 2 * math.pi / 4096
    assert accel(r, 10) == pytest.approx(4 * step / 0.015**2, rel=0.01)
    assert accel(r.with_overrides({"knee_servo_tau": 0.0135}), 10) == pytest.approx(
        4 * step / 0.0135**2, rel=0.01)
    assert accel(r, 200) == pytest.approx(4 * 4.8 / 0.015, rel=0.01)
    assert accel(r.with_overrides({"knee_servo_speed": 4.32}), 200) == pytest.approx(
        4 * 4.32 / 0.015, rel=0.01)


@pytest.mark.parametrize("x0, length", [(-0.15, 0.3), (0.0, 0.3), (0.05, 0.3), (-1.0, 0.0)])
def test_a_patch_of_floor_is_its_own_friction_under_the_wheel_on_it(robot, x0, length):
    """The tyre scenario (left wheel at world x = 0) with ground_patch_mu 0.1 on x in [x0,
    x0 + length], edges smoothed over 1 cm (robot.toml's doc): mu = ground_mu + (0.1 -
    ground_mu) on, on = (tanh(-x0 / 1 cm) - tanh(-(x0 + length) / 1 cm)) / 2: inside 0.1,
    on the edge halfway, 5 cm off and with no length ground_mu."""
    r = robot.with_overrides({"plant_rate_hz": F20K, "ground_patch_mu": 0.1,
                              "ground_patch_x": x0, "ground_patch_length": length})
    P = _hand_params(r)
    on = 0.5 * (math.tanh(-x0 / 0.01) - math.tanh(-(x0 + length) / 0.01))
    P["ground_mu"] = r["ground_mu"] + (0.1 - r["ground_mu"]) * on
    got = _measure(r, "tyre", "dphi_l")
    assert got == pytest.approx(_tyre(P)["dphi_l"], rel=0.05), (got, P["ground_mu"])
    if on > 0.9:    # and the patch does matter here
        assert abs(got - _measure(r.with_overrides({"ground_patch_length": 0.0}), "tyre",
                                  "dphi_l")) > 0.1 * abs(got)


def test_every_plant_equation_parameter_has_its_hand_checked_effect(robot):
    covered = ({e[0] for e in _EFFECTS} | {e[0] for e in _imu_effects(robot)}
               | {"knee_servo_tau", "knee_servo_speed"}     # their own tests above
               | {"ground_patch_mu", "ground_patch_x", "ground_patch_length"})
    assert covered == PLANT_PARAMS - _RUN_SETTINGS


# --- IMU: the raw sensor and the IMU library -------------------------------------------
def test_raw_accelerometer_reads_one_g_in_the_library_s_2g_range_at_rest(robot):
    """begin() sets ICM20648_ACCEL_FULLSCALE_2G (MPU9250_FSR_2G): the datasheets' sensitivity
    at +-2 g is 16384 LSB/g (32768 / 2); the library's aRes = 8/32768 does not match it."""
    r = robot.with_overrides({"imu_acc_noise_ug": 0.0})
    f = build_plant(r)
    acc, gyro = f["imu_raw"](initial_state(r), [0, 0, 2048, 2048], plant_inputs(r),
                             np.zeros(imu.NRAW_NOISE))
    assert np.ravel(acc).tolist() == [0.0, 0.0, 16384.0]
    # the gyro at rest reads its zero-rate offset: 1, -2, 0.5 deg/s x 16.4 LSB/(deg/s)
    assert np.ravel(gyro).tolist() == [16.0, -33.0, 8.0]


def test_a_tilted_board_reads_its_mounting_offset_in_the_raw_words(robot):
    """Board pitched 2 deg forward on a level, resting robot: accData = 16384 (-sin 2 deg, 0,
    cos 2 deg) = (-571.8, 0, 16374.0) -> (-572, 0, 16374); rolled 3 deg left: (0, 16384 sin 3
    deg, 16384 cos 3 deg) = (0, 857.5, 16361.5) -> y 857 or 858, z 16361 or 16362. So the
    attitude block (raw words) sees the offset, not only cIMU's rpy."""
    quiet = {"imu_acc_noise_ug": 0.0}
    for over, want in [({"imu_pitch_bias_deg": 2.0}, (-571.8, 0.0, 16374.0)),
                       ({"imu_roll_bias_deg": 3.0}, (0.0, 857.5, 16361.5))]:
        r = robot.with_overrides({**quiet, **over})
        acc, _ = build_plant(r)["imu_raw"](initial_state(r), [0, 0, 2048, 2048],
                                           plant_inputs(r), np.zeros(imu.NRAW_NOISE))
        assert np.ravel(acc) == pytest.approx(want, abs=0.6)


def test_raw_gyro_reads_the_pitch_rate_at_16_4_lsb_per_deg_s(robot):
    r = robot.with_overrides({"imu_gyro_noise_dps": 0.0, "imu_gyro_bias_y_dps": 0.0})
    f = build_plant(r)
    x = initial_state(r)
    x[8] = 1.0   # body pitching at 1 rad/s (wheels with it: no relative turn)
    x[6] = x[7] = 1.0
    _acc, gyro = f["imu_raw"](x, [0, 0, 2048, 2048], plant_inputs(r), np.zeros(imu.NRAW_NOISE))
    assert float(np.ravel(gyro)[1]) == round(57.29578 * 16.4)   # 939.7 -> 940


def test_raw_gyro_bias_walks_by_its_sigma_times_the_wiener_process(robot):
    """The raw_noise input ends with the walk's Wiener processes W (sqrt(s)); the bias moves
    by imu_gyro_bias_walk_dps_rts * W. At 0.1 dps/sqrt(s), W = (2, -1, 0.5) at rest:
    x (1 + 0.2) * 16.4 = 19.68 -> 20; y (-2 - 0.1) * 16.4 = -34.44 -> -34;
    z (0.5 + 0.05) * 16.4 = 9.02 -> 9 (LSB)."""
    r = robot.with_overrides({"imu_gyro_noise_dps": 0.0, "imu_gyro_bias_walk_dps_rts": 0.1})
    f = build_plant(r)
    noise = np.r_[np.zeros(imu.NWHITE), 2.0, -1.0, 0.5]
    _acc, gyro = f["imu_raw"](initial_state(r), [0, 0, 2048, 2048], plant_inputs(r), noise)
    assert np.ravel(gyro).tolist() == [20.0, -34.0, 9.0]


def _cimu(robot):
    """The IMU library alone on the register words (the chip's DLPF before it: test_imu_dlpf)."""
    import casadi as ca
    st, a, g, dt = ca.SX.sym("s", imu.NCIMU), ca.SX.sym("a", 3), ca.SX.sym("g", 3), ca.SX.sym("dt")
    return ca.Function("library", [st, a, g, dt], list(imu.library_step(st, a, g, dt)))


def test_imu_library_calibrates_the_gyro_over_512_samples_then_zeroes_and_dead_bands(robot):
    step = _cimu(robot)
    s = np.array(imu.cimu_boot_state())
    level = np.array([0.0, 0.0, 16384.0])
    for _ in range(511):
        s, rpy, gd = (np.ravel(v) for v in step(s, level, [16.0, -33.0, 8.0], 0.0025))
        assert np.ravel(rpy)[1] == 0.0    # the filter waits for the calibration
    # the sample that ends it (calibratingG 1 -> 0 in gyro_common) is fed to Madgwick,
    # uncalibrated: computeIMU tests calibratingG == 0 after gyro_get_adc. Averaged gyro y
    # (-33 x 3) / 3 = -33 LSB x 2000/32768 deg/s for 2.5 ms; level accel, no correction:
    s, rpy, gd = (np.ravel(v) for v in step(s, level, [16.0, -33.0, 8.0], 0.0025))
    assert np.ravel(rpy)[1] == pytest.approx(-33 * 2000 / 32768 * 0.0025, rel=1e-4)
    assert s[imu.CIMU.index("cal")] == 0
    # zero = (512 x 16) >> 9 = 16, (512 x -33) >> 9 = -33, 8
    assert [s[imu.CIMU.index(f"gzero_{a}")] for a in "xyz"] == [16.0, -33.0, 8.0]
    # 3-sample average (FILTER_NUM 3, C integer division): its history still holds the two
    # last calibration samples, uncalibrated (16): (30 + 16 + 16) / 3 = 20, (30 + 30 + 16) / 3
    # = 25, then 30
    def feed(raws):
        nonlocal s
        out = []
        for raw in raws:
            s, _rpy, gd = (np.ravel(v) for v in step(s, level, [16.0 + raw, -33.0, 8.0], 0.0025))
            out.append(float(gd[0]))
        return out

    assert feed([30, 30, 30]) == [20.0, 25.0, 30.0]
    assert feed([0, 0, 0]) == [20.0, 10.0, 0.0]
    # dead band: |average| <= 3 reads 0: (9 + 0 + 0) / 3 = 3 -> 0, (9 + 9 + 0) / 3 = 6
    assert feed([9, 9]) == [0.0, 6.0]


def test_madgwick_turns_from_level_toward_a_20_deg_tilt_at_no_more_than_11_5_deg_per_s(robot):
    """beta = 0.1: the gradient step is normalised, so the correction is at most beta in
    quaternion rate, 2 beta = 0.2 rad/s = 11.46 deg/s in angle."""
    step = _cimu(robot)
    s = np.array(imu.cimu_boot_state())
    s[imu.CIMU.index("cal")] = 0
    th = math.radians(20)
    acc = [-16384 * math.sin(th), 0.0, 16384 * math.cos(th)]   # a still body pitched 20 deg
    pitch = []
    for _ in range(400):                                      # 1 s at 400 Hz
        s, rpy, _gd = (np.ravel(v) for v in step(s, acc, [0.0, 0.0, 0.0], 0.0025))
        pitch.append(float(rpy[1]))
    assert 10.0 < pitch[-1] <= 11.46 + 0.01
    for _ in range(800):
        s, rpy, _gd = (np.ravel(v) for v in step(s, acc, [0.0, 0.0, 0.0], 0.0025))
    assert float(rpy[1]) == pytest.approx(20.0, abs=0.2)


def test_imu_library_reports_the_filter_s_yaw(robot):
    """IMU.cpp: rpy[2] = getYaw() - 180, and MadgwickAHRS.h's getYaw() = yaw deg + 180: the
    filter's own yaw. Level, turning at 100 LSB (gyroData, history primed) = 100 x 2000 /
    32768 = 6.1035 deg/s for 400 samples of 2.5 ms: 6.1035 deg (the accelerometer's gradient
    has no yaw component), not 6.1 - 180."""
    step = _cimu(robot)
    s = np.array(imu.cimu_boot_state())
    s[imu.CIMU.index("cal")] = 0
    s[imu.CIMU.index("h1_z")] = s[imu.CIMU.index("h2_z")] = 100.0
    for _ in range(400):
        s, rpy, _gd = (np.ravel(v) for v in step(s, [0.0, 0.0, 16384.0], [0.0, 0.0, 100.0],
                                                 0.0025))
    assert float(rpy[2]) == pytest.approx(100 * 2000 / 32768, rel=1e-3)
