"""The simulated robot, in parts the way the real one has them, composed here into CasADi
functions (double precision) that `balbot sim` runs and hil/build.py generates to C for the
emulator:

- ``actuator``: XM430-W350 velocity PI -> PWM -> DC motor from the supply, 353.5:1 gear
  with backlash between the rotor and the output shaft (which the encoder reads);
- ``battery``: 3S LiPo with internal resistance (servos and the board's reading see the sag);
- ``imu``: attitude with the on-board filter's lag, gyro in raw LSB;
- ``ground``: the real wheel radii (left/right), the ground step under a wheel, the tyres'
  friction on the floor (smooth Coulomb on each contact's slip, ``ground_mu``) and the
  normal loads with their transfer;
- the body: Lagrange's equations on the free coordinates (codegen.model.free_dynamics: no
  rolling constraint, the tyres may slip and skid) with gear friction (the rotor's inertia
  is the actuator's, behind the play);
  knees in position mode (a critically damped second-order lag with a slew limit), leg length
  sets the CoM height.

Inputs: ``x`` (STATE), ``u`` = goal velocity L/R (0.229 rev/min units), knee goal ticks L/R;
``d`` = (step under left, step under right, push N, torque enable L, R, battery open-circuit
V). ``plant_step`` is one fixed RK4 step of 1/plant_rate_hz.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping

import casadi as ca
import numpy as np
from balbot.codegen.model import free_dynamics
from balbot.codegen.robot import Robot, RobotDescriptionError
from balbot.codegen.units import LegGeometry, Units
from balbot.common.truth_layout import TRUTH

from . import battery, ground, imu
from .actuator import PWM_FULL, XM430
from .runtime import SymbolicRobot

__all__ = ["build_plant", "initial_state", "validate_overrides", "plant_inputs", "STATE",
           "TRUTH", "NX", "ND", "PLANT_PARAMS", "SIM_ONLY", "COMPILE_TIME", "RUNTIME",
           "plant_params", "compiled_robot", "check_runtime_plant", "CONTACT_OMEGA_STEP_MAX",
           "payload_overrides"]

# The wheels may slip, so all six velocities are states; dx, dy, dyaw (world-frame axle
# velocity, yaw rate) come after the older ones so those keep their indices; then each
# gear's backlash state (motor minus output angle) and the motor's speed (actuator.py);
# then the tyres' bristle deflections (ground.py); the charge drawn from the battery since
# the start (battery.py); then the knees' angular rates.
STATE = ["x", "y", "yaw", "pitch", "phi_l", "phi_r", "dphi_l", "dphi_r", "dpitch",
         "pi_l", "pi_r", "west_l", "west_r", "pitch_f", "roll_f", "knee_l", "knee_r",
         "dx", "dy", "dyaw", "gap_l", "gap_r", "wm_l", "wm_r", *ground.BRISTLES, "charge_ah",
         "dknee_l", "dknee_r"]
NX = len(STATE)
ND = 6

# What `--plant-param` accepts: every name the plant or the run (sim / emulator start) reads.
# Anything else in robot.toml belongs to the controllers or the firmware and is refused.
PLANT_PARAMS = frozenset({
    "body_mass", "com_height", "body_ixx", "body_iyy", "body_izz", "gravity",
    "wheel_mass", "wheel_radius", "wheel_radius_left", "wheel_radius_right", "half_track",
    "wheel_iaxle", "wheel_idiam", "ground_mu", "ground_slip_stiffness", "ground_slope_deg",
    "ground_patch_mu", "ground_patch_x", "ground_patch_length",
    "ground_relaxation_length", "ground_tyre_damping",
    "viscous_friction", "coulomb_friction", "coulomb_smoothing",
    "reflected_inertia", "velocity_p_gain", "velocity_i_gain", "pwm_limit",
    "servo_loop_rate_hz", "motor_resistance", "motor_torque_constant", "gear_ratio",
    "gear_efficiency", "gear_efficiency_back", "servo_antiwindup_time", "gear_backlash_deg",
    "gear_stiffness", "gear_damping",
    "speed_estimate_lag",
    "knee_servo_speed", "knee_servo_tau",
    "imu_pitch_bias_deg", "imu_roll_bias_deg", "imu_gyro_noise_dps", "imu_acc_noise_ug",
    "imu_gyro_bias_x_dps", "imu_gyro_bias_y_dps", "imu_gyro_bias_z_dps",
    "imu_gyro_bias_walk_dps_rts", "imu_mount_x", "imu_chip",
    "imu_mount_z",
    "plant_rate_hz",
    "battery_voltage", "battery_resistance", "board_current", "battery_chemistry",
    "battery_capacity_ah",
    "actuation_latency", "init_lateral_offset", "init_pitch_deg", "trajectory_speed",
    "trajectory_rate", "step_height", "step_distance", "step_ramp",
})


# The tyre's stiffest mode (ground.tyre_mode: a rim on its bristle spring carrying the whole
# weight, its damping rate, the bristles' largest relaxation rate) times the plant step at
# most this (RK4 is stable to 2.8 on either axis; 1 keeps it accurate: within 1 cm/s of a
# 20x finer step at the bounds' corner, tests/model/test_ground.py).
CONTACT_OMEGA_STEP_MAX = 1.0

# Choices rather than quantities: only the integers of their bounds mean anything (the plant
# blends the alternatives by the value, so 0.5 would be half of each).
CHOICES = frozenset({"battery_chemistry", "imu_chip"})

# Read by `balbot sim` only (start pose, reference): the emulator starts upright at rest
# and its references come from the host, so `balbot emulate` refuses them.
SIM_ONLY = frozenset({"init_lateral_offset", "init_pitch_deg", "trajectory_speed",
                      "trajectory_rate"})

# The plant parameters that shape the generated code or the clocks: the plant step (RK4 of
# 1/plant_rate_hz) and the world's timing are fixed when the emulator library is built, so
# these key the library. Every other plant parameter is RUNTIME: the emulator's plant
# functions take them as the vector ``p`` (this order; ``plant_params(robot)``), so one
# library serves every robot of a sweep. A new plant parameter is run-time by default.
COMPILE_TIME = frozenset({"plant_rate_hz"})
RUNTIME = tuple(sorted(PLANT_PARAMS - COMPILE_TIME - SIM_ONLY))


def _resolved(robot: Robot) -> Robot:
    """The robot with the plant's derived defaults as values (see ground.derived_defaults)."""
    return robot.with_overrides(ground.derived_defaults(robot))


def plant_params(robot: Robot) -> np.ndarray:
    """The run-time vector ``p`` of this plant robot (RUNTIME order)."""
    r = _resolved(robot)
    return np.array([r[n] for n in RUNTIME], dtype=float)


def compiled_robot(plant_robot: Robot, base: Robot) -> Robot:
    """The robot a run-time plant library is generated from: ``plant_robot`` with its RUNTIME
    parameters put back to ``base``'s (the firmware's robot), so plants that differ only in
    run-time parameters share one library (same digest)."""
    return plant_robot.with_overrides({n: base[n] for n in RUNTIME
                                       if plant_robot[n] != base[n]})


def validate_overrides(nominal: Robot, overrides: Mapping[str, float], *,
                       emulator: bool = False) -> None:
    """Refuse, with one line naming the fix, a plant override that would not act on the run
    or could not make sense: unknown or non-plant names (with a did-you-mean), non-finite
    values, values outside the robot.toml bounds, a plant rate the clocks cannot use."""
    for name, value in overrides.items():
        if emulator and name in SIM_ONLY:
            raise RobotDescriptionError(f"--plant-param {name}: only `balbot sim` uses it (the "
                                        f"emulator starts upright at rest; references come "
                                        f"from the host)")
        if name not in PLANT_PARAMS:
            close = difflib.get_close_matches(name, sorted(PLANT_PARAMS), n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]}?" if close else ""
            what = ("is not a plant parameter (a controller/firmware setting: use --param or "
                    "robot.toml)" if name in nominal else "is not a plant parameter")
            raise RobotDescriptionError(f"--plant-param {name}: {what}{hint} "
                                        f"(see codegen/robot.toml, hil.plant.PLANT_PARAMS)")
        if not math.isfinite(value):
            raise RobotDescriptionError(f"--plant-param {name}={value}: must be a finite number")
        p = nominal.params[name]
        if name in CHOICES and value != int(value):
            raise RobotDescriptionError(f"--plant-param {name}={value:g}: a choice, one of the "
                                        f"integers {p.min:g}..{p.max:g} (see codegen/robot.toml)")
        if (p.min is not None and value < p.min) or (p.max is not None and value > p.max):
            raise RobotDescriptionError(f"--plant-param {name}={value:g}: outside "
                                        f"[{p.min:g}, {p.max:g}] {p.unit}".rstrip())
    rate = overrides.get("plant_rate_hz", nominal["plant_rate_hz"])
    ctl = nominal["control_rate_hz"]
    if 1e6 % rate or rate % ctl:
        raise RobotDescriptionError(f"--plant-param plant_rate_hz={rate:g}: must divide "
                                    f"1000000 and be a multiple of control_rate_hz ({ctl:g})")
    r = _resolved(nominal.with_overrides(dict(overrides)))
    omega, rate_v = ground.tyre_mode(r)
    worst = max(omega, rate_v, ground.BRISTLE_RATE_MAX) / rate
    if worst > CONTACT_OMEGA_STEP_MAX * (1 + 1e-9):
        raise RobotDescriptionError(
            f"--plant-param: the tyre (ground_slip_stiffness={r['ground_slip_stiffness']:g}, "
            f"ground_relaxation_length={r['ground_relaxation_length']:g} m, "
            f"ground_tyre_damping={r['ground_tyre_damping']:g} s/m) on this robot's "
            f"{r['body_mass'] + 2 * r['wheel_mass']:g} kg is too stiff for the plant step at "
            f"plant_rate_hz={rate:g}; needs plant_rate_hz >= "
            f"{math.ceil(max(omega, rate_v, ground.BRISTLE_RATE_MAX) / CONTACT_OMEGA_STEP_MAX):d}"
            f" or a "
            + ("longer ground_relaxation_length" if omega >= rate_v
               else "smaller ground_tyre_damping"))


def payload_overrides(robot: Robot, mass: float, height: float) -> dict[str, float]:
    """The body with a point payload of ``mass`` kg fixed ``height`` m above the axle (on the
    body's axis): mass, CoM height and the roll/pitch inertias about the new CoM (parallel
    axes: the body's own about its old CoM plus both masses' offsets; yaw unchanged, the
    point is on the axis). The same rule in the emulator's payload fault (emu_faults.c)."""
    if not (mass >= 0 and math.isfinite(height)):
        raise RobotDescriptionError(f"payload: mass {mass:g} must be >= 0, height finite")
    m_b, L = robot["body_mass"], robot["com_height"]
    m_n = m_b + mass
    L_n = (m_b * L + mass * height) / m_n
    extra = m_b * (L - L_n) ** 2 + mass * (height - L_n) ** 2
    return {"body_mass": m_n, "com_height": L_n, "body_iyy": robot["body_iyy"] + extra,
            "body_ixx": robot["body_ixx"] + extra}


def plant_inputs(robot: Robot, *, step_left: bool = False, step_right: bool = False,
                 push: float = 0.0, enable: tuple[float, float] = (1.0, 1.0)) -> np.ndarray:
    """The ``d`` vector of a run on this plant robot (the battery from battery_voltage)."""
    return np.array([float(step_left), float(step_right), push, enable[0], enable[1],
                     robot["battery_voltage"]])


def build_plant(robot: Robot, *, quantize: bool = True,
                runtime: bool = False) -> dict[str, ca.Function]:
    """``plant_step``, ``sensors`` and ``truth`` for this robot description.

    ``quantize=False`` leaves sensor readings unrounded and the gears without play (for
    linearisation only: a loop linearised in the play would be open).
    ``runtime=True``: the RUNTIME parameters are not folded in; every function takes
    them as a last input ``p`` (``plant_params(robot)`` gives the
    values that reproduce this robot; the emulator's one library per sweep)."""
    robot = _resolved(robot)
    psym: list[ca.SX] = []
    if runtime:
        sym = SymbolicRobot(robot, RUNTIME)
        psym = [sym.p]
        robot = sym  # type: ignore[assignment]  # the modules read it by name, like a Robot
    psym_names = ["p"] * len(psym)
    R_l, R_r = ground.wheel_radii(robot)
    model = free_dynamics(robot, rotor=False, radii=(R_l, R_r))  # rotor: behind the gear
    un = Units(robot)
    leg = LegGeometry(robot)
    motor = XM430(robot)
    # linearisation: at rest the gears sit in their play (or on its kink) and would pass
    # nothing; the loop is linearised with the mesh engaged
    motor.play = quantize
    b = robot["half_track"]
    dt = 1.0 / robot["plant_rate_hz"]
    t_est = robot["speed_estimate_lag"]
    k_tau, k_speed = robot["knee_servo_tau"], robot["knee_servo_speed"]

    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", 4)
    d = ca.SX.sym("d", ND)
    X = {n: x[i] for i, n in enumerate(STATE)}
    q = x[0:6]

    def velocities(xx):
        return ca.vertcat(*(xx[STATE.index(n)] for n in ("dx", "dy", "dyaw", "dpitch",
                                                          "dphi_l", "dphi_r")))

    qd = velocities(x)

    def roll_of(xx):
        h_l = ground.ground_height(robot, R_l * xx[4], d[0])
        h_r = ground.ground_height(robot, R_r * xx[5], d[1])
        z_l, z_r = h_l + leg.length(xx[15]), h_r + leg.length(xx[16])
        return ca.atan2(z_l - z_r, 2 * b)

    def roll_speeds(xx):
        return ca.vertcat(R_l * xx[STATE.index("dphi_l")], R_r * xx[STATE.index("dphi_r")])

    def servos(xx):
        """(gear torque on the output L/R, integrator rate L/R, supply voltage, output speed
        L/R, motor acceleration L/R, battery current) at state xx."""
        w_rel = [xx[6] - xx[8], xx[7] - xx[8]]  # output shaft vs case: what the encoder sees
        w_m = [xx[STATE.index("wm_l")], xx[STATE.index("wm_r")]]
        enable = [d[3], d[4]]
        raw, sat, idot = [], [], []
        for i in range(2):
            goal = ca.fmin(ca.fmax(un.wheel_rate(u[i], i), -un.vel_limit), un.vel_limit)
            err = (goal - xx[11 + i]) / un.vel_unit  # robot frame, 0.229 rev/min units
            r, s = motor.pwm(err, xx[9 + i])
            raw.append(r)
            sat.append(s)
            idot.append(motor.integ_dot(err, r, s, xx[9 + i], enable[i]))
        duty = [s / PWM_FULL for s in sat]
        v_oc = battery.open_circuit_voltage(robot, d[5], xx[STATE.index("charge_ah")])
        v = battery.supply_voltage(robot, motor, v_oc, duty, w_m, enable)
        i_pack = battery.pack_current(robot, motor, v, duty, w_m, enable)
        gaps = [xx[STATE.index("gap_l")], xx[STATE.index("gap_r")]]
        tau = ca.vertcat(*(motor.gear_torque(gaps[i], w_m[i] - w_rel[i]) for i in range(2)))
        t_motor = ca.vertcat(*(motor.torque(motor.current(duty[i], v, w_m[i], enable[i]),
                                            w_rel[i]) for i in range(2)))
        return tau, ca.vertcat(*idot), v, w_rel, (t_motor - tau) / motor.J, i_pack

    tau, integ_dot, _v, w_rel, wm_dot, i_pack = servos(x)
    gap_dot = ca.vertcat(X["wm_l"], X["wm_r"]) - ca.vertcat(*w_rel)
    w_est_dot = (ca.vertcat(*w_rel) - ca.vertcat(X["west_l"], X["west_r"])) / t_est

    # Knees: position mode; leg length moves the CoM. The position loop asks for the rate
    # (goal - q) / tau, at most the slew limit, and the motor reaches it with its own lag
    # tau / 4: q'' = (clamp((goal - q) / tau, +-speed) - q') / (tau / 4), poles (s + 2/tau)^2
    # (critically damped; mean delay 2 zeta / omega = tau, the first-order lag's). The rate
    # must be a state: a first-order lag jumps its rate at each new goal (every control
    # period), and the accelerometer, which reads the body's acceleration between those
    # jumps, saw only the decay -q'/tau, never the jumps: a one-signed 0.8 m/s2 lateral
    # force at the board (5 deg of false roll) while the knees levelled the 3 cm step.
    knee = ca.vertcat(X["knee_l"], X["knee_r"])
    knee_rate = ca.vertcat(X["dknee_l"], X["dknee_r"])
    knee_goal = ca.fmin(ca.fmax(ca.vertcat(un.knee_angle(u[2]), un.knee_angle(u[3])),
                                robot["knee_min"]), robot["knee_max"])
    knee_rate_goal = ca.fmin(ca.fmax((knee_goal - knee) / k_tau, -k_speed), k_speed)
    knee_dot = knee_rate
    knee_ddot = (knee_rate_goal - knee_rate) / (k_tau / 4)
    L = robot["com_height"] + (leg.length(knee[0]) + leg.length(knee[1])) / 2 - leg.nominal

    # Tyres: the floor's force on each wheel from its slip and its normal load.
    yaw = X["yaw"]
    v_fwd = X["dx"] * ca.cos(yaw) + X["dy"] * ca.sin(yaw)
    loads = ground.normal_loads(robot, X["pitch"], X["dpitch"], v_fwd, X["dyaw"], L,
                                (R_l + R_r) / 2)
    zb = ca.vertcat(*(X[n] for n in ground.BRISTLES))
    slip = model.slip(q, qd)
    # a patch of floor with other friction (ground_patch_*): each wheel's own contact point
    mu_w = tuple(ground.patch_mu(robot, X["x"] - side * b * ca.sin(yaw)) for side in (1, -1))
    f_contact = ground.contact_forces(robot, slip, loads, zb, roll_speeds(x), mu_w)
    # A ground tilted along world x by ground_slope_deg (rising toward +x): gravity's
    # component along the ground, M_b g sin(slope), pulls the body's CoM down the slope; it
    # enters as a push along the heading (cos yaw: all of it on a line along x). Left out:
    # its lateral part on a heading off x, the wheels' share (2 x wheel_mass) and the normal
    # load's cos(slope) (0.4 % at 5 deg).
    slope_push = (-robot["body_mass"] * robot["gravity"]
                  * ca.sin(robot["ground_slope_deg"] * (math.pi / 180.0)) * ca.cos(yaw))
    qdd = model.qdd(q, qd, tau, d[2] + slope_push, L, f_contact)
    qdot = qd
    roll = roll_of(x)
    imu_dot = imu.filter_dot(robot, X["pitch"], roll, X["pitch_f"], X["roll_f"])
    xdot = ca.vertcat(qdot, qdd[4], qdd[5], qdd[3], integ_dot, w_est_dot, imu_dot, knee_dot,
                      qdd[0:3], gap_dot, wm_dot,
                      ground.bristle_rates(robot, slip, zb, roll_speeds(x), mu_w),
                      i_pack / 3600.0,
                      knee_ddot)
    ode = ca.Function("ode", [x, u, d, *psym], [xdot])

    k1 = ode(x, u, d, *psym)
    k2 = ode(x + dt / 2 * k1, u, d, *psym)
    k3 = ode(x + dt / 2 * k2, u, d, *psym)
    k4 = ode(x + dt * k3, u, d, *psym)
    x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    out: dict[str, ca.Function] = {}
    out["plant_step"] = ca.Function("plant_step", [x, u, d, *psym], [x_next],
                                    ["x", "u", "d", *psym_names], ["x_next"])

    # Sensors, in the units the OpenCR sees them.
    noise = ca.SX.sym("noise", 5)
    roll_rate = ca.jtimes(roll, x, xdot)

    def rnd(v):
        return ca.floor(v + 0.5) if quantize else v

    imu_out = imu.readings(robot, X["pitch_f"], X["roll_f"], roll_rate, X["dpitch"], qdot[2],
                           noise, rnd)
    wheel_vel = ca.vertcat(rnd(un.wheel_units(X["west_l"], 0)), rnd(un.wheel_units(X["west_r"], 1)))
    wheel_ticks = ca.vertcat(rnd(un.wheel_ticks(X["phi_l"] - X["pitch"], 0)),
                             rnd(un.wheel_ticks(X["phi_r"] - X["pitch"], 1)))
    knee_ticks = rnd(un.knee_ticks(knee))
    out["sensors"] = ca.Function(
        "sensors", [x, u, d, noise, *psym], [imu_out, wheel_vel, wheel_ticks, knee_ticks],
        ["x", "u", "d", "noise", *psym_names], ["imu", "wheel_vel", "wheel_ticks", "knee_ticks"])
    out["supply"] = ca.Function("supply", [x, u, d, *psym], [_v], ["x", "u", "d", *psym_names],
                                ["supply_v"])

    # The raw IMU at its mounting point and OpenCR's IMU library on it (what cIMU reports).
    rnoise = ca.SX.sym("raw_noise", imu.NRAW_NOISE)
    acc_raw, gyro_raw = imu.raw_readings(
        robot, x, xdot, (X["x"], X["y"], X["yaw"], X["pitch"], roll),
        L - robot["com_height"], rnoise, rnd)
    out["imu_raw"] = ca.Function("imu_raw", [x, u, d, rnoise, *psym], [acc_raw, gyro_raw],
                                 ["x", "u", "d", "raw_noise", *psym_names], ["acc_raw", "gyro_raw"])
    cs = ca.SX.sym("cimu", imu.NCIMU)
    a_in, g_in, dt_in = ca.SX.sym("acc", 3), ca.SX.sym("gyro", 3), ca.SX.sym("dt")
    cs_n, rpy, gdata, words = imu.cimu_step(robot, cs, a_in, g_in, dt_in)
    p_in, r_in = ca.SX.sym("pitch"), ca.SX.sym("roll")
    # the filter holds what the tilted board reads (imu.raw_readings' mounting offset)
    mount = imu.mount_offset(robot)
    out["cimu_reseat"] = ca.Function("cimu_reseat", [cs, p_in, r_in, *psym],
                                     [imu.cimu_reseat(cs, p_in + mount[0], r_in + mount[1])],
                                     ["cimu", "pitch", "roll", *psym_names], ["cimu_next"])
    out["cimu_step"] = ca.Function("cimu_step", [cs, a_in, g_in, dt_in, *psym],
                                   [cs_n, rpy, gdata, words],  # mounting offset: in the words
                                   ["cimu", "acc", "gyro", "dt", *psym_names],
                                   ["cimu_next", "rpy", "gyro_data", "raw_words"])

    by_name = {"x": X["x"], "y": X["y"], "yaw": X["yaw"], "pitch": X["pitch"], "roll": roll,
               "v": v_fwd, "yaw_rate": X["dyaw"], "pitch_rate": X["dpitch"]}
    if set(by_name) != set(TRUTH):
        raise ValueError(f"truth: {sorted(set(by_name) ^ set(TRUTH))} differ from "
                         "common/truth_layout.py")
    truth = ca.vertcat(*(by_name[n] for n in TRUTH))
    out["truth"] = ca.Function("truth", [x, d, *psym], [truth], ["x", "d", *psym_names], ["truth"])
    return out


def check_runtime_plant(robot: Robot, runtime: dict[str, ca.Function]) -> None:
    """Raise ValueError unless the run-time plant ``runtime`` (build_plant(..., runtime=True))
    with ``plant_params(robot)`` gives what ``build_plant(robot)`` gives, at a moving, driven,
    tilted state: a plant module that turned a run-time parameter into a Python number
    (``float()``, ``math.*``: NaN for a CasADi symbol) would bake a wrong constant in."""
    baked, p = build_plant(robot), plant_params(robot)
    # every state off rest by a different amount (by position, not by name: whatever the
    # states are), wheels and body moving, integrators charged
    x = initial_state(robot, pitch=0.05) + 0.3 * np.sin(1.0 + np.arange(NX))
    u = np.array([80.0, -60.0, robot["knee_zero_ticks"] + 40, robot["knee_zero_ticks"] - 40])
    d = plant_inputs(robot, step_left=True)
    s = np.array(imu.cimu_settled_state(robot, pitch=0.05))
    args = {"plant_step": (x, u, d), "sensors": (x, u, d, np.ones(5)), "truth": (x, d),
            "supply": (x, u, d), "imu_raw": (x, u, d, np.ones(imu.NRAW_NOISE)),
            "cimu_step": (s, np.array([-800.0, 30.0, 16000.0]), np.array([20.0, -50, 9]),
                          0.0025),
            "cimu_reseat": (s, 0.05, -0.02)}
    def flat(out) -> np.ndarray:
        # DM.full() first: numpy functions on a casadi value warn (casadi issue #2959)
        return np.concatenate([np.ravel(v.full()) for v in (out if isinstance(out, tuple)
                                                            else (out,))])

    for name, a in args.items():
        want, got = flat(baked[name](*a)), flat(runtime[name](*a, p))
        if not np.allclose(got, want, rtol=1e-9, atol=1e-9) or not np.isfinite(got).all():
            raise ValueError(f"plant function {name} differs when its parameters are given at "
                             f"run time: a plant module uses a run-time parameter as a Python "
                             f"number (float(), math.*, if); use CasADi operations on it "
                             f"(hil/plant/runtime.py)")


def initial_state(robot: Robot, x: float = 0.0, y: float = 0.0, yaw: float = 0.0,
                  pitch: float = 0.0) -> np.ndarray:
    """At rest, knees at nominal, encoders at zero (wheel angle = pitch: no relative turn),
    the gears in the middle of their play."""
    s = np.zeros(NX)
    s[0], s[1], s[2], s[3] = x, y, yaw, pitch
    s[4] = s[5] = pitch
    s[STATE.index("pitch_f")] = pitch
    s[STATE.index("knee_l")] = s[STATE.index("knee_r")] = robot["knee_nominal"]
    return s
