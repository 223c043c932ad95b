"""The controllers of the paper's Fig. 2 as CasADi functions, built from the robot description.

Every block is designed on the nominal reduced model (``codegen.model.reduced_model``) only.
Physical constants and the control period are baked in; the ``gains`` input of a block is
its ``[gains.*]`` section of robot.toml in file order (live-tunable on the robot).
``control_step`` composes the blocks into the one function the firmware runs each period,
so the firmware and the offline simulation execute the same graph.

Conventions: yaw counter-clockwise positive, ``C_theta = C_L + C_R``, ``C_y = C_R - C_L``
(eq. 10-11 as printed; eq. 6 maps left/right the other way). Wheel rates are relative to the
body (what a body-mounted servo measures and commands), forward positive.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg
from balbot.codegen.fbfn import WEIGHTS as FBFN_WEIGHTS
from balbot.codegen.fbfn import build_fbfn
from balbot.codegen.model import ReducedModel, reduced_model
from balbot.codegen.robot import Robot
from balbot.codegen.units import LegGeometry, Units

__all__ = ["build_blocks", "lqr_gains", "default_params", "STATE", "TELEMETRY", "SENSORS", "CMD",
           "REF", "GOAL", "GAIN_SECTIONS", "CONTROLLER_IDS"]

# Layout of control_step's vectors (names in order; the firmware gets them as #defines).
SENSORS = ["roll_deg", "pitch_deg", "gyro_x_raw", "gyro_y_raw", "gyro_z_raw",
           "wheel_vel_l", "wheel_vel_r", "wheel_dticks_l", "wheel_dticks_r",
           "knee_ticks_l", "knee_ticks_r", "battery_v", "acc_x_raw", "acc_y_raw", "acc_z_raw"]
STATE = ["x", "y", "theta", "z", "w_prev_l", "w_prev_r", "dl", "pitch_prev",
         "v_ref_prev", "w_ref_prev", "att_drift", "att_settle", "pitch_hat", "v_prev",
         "pitch_rate_prev", "roll_hat", *FBFN_WEIGHTS]
REF = ["x_r", "y_r", "theta_r", "v_r", "w_r", "dt"]
CMD = ["track", "v_sp", "w_sp", "knee_height", "reset"]
TELEMETRY = ["pitch", "pitch_rate", "roll", "roll_rate", "v", "yaw_rate", "x", "y", "theta",
             "x_ref", "y_ref", "theta_ref", "v_ref", "w_ref", "e1", "e2", "e3",
             "c_theta", "c_y", "knee_l", "knee_r", "s1", "s_eta", "lyap", "fbfn_w"]
GOAL = ["wheel_goal_l", "wheel_goal_r", "knee_goal_l", "knee_goal_r"]
# [gains.*] section -> the block whose `gains` input takes that slice of the parameter table.
GAIN_SECTIONS = {
    "gains.odometry": "odometry",
    "gains.balance": "balance_smc",
    "gains.yaw": "yaw_smc",
    "gains.motion": "motion_command",
    "gains.knee": "knee_level",
    "gains.attitude": "attitude",
    "gains.fbfn": "fbfn",
}
#: param `controller`: 0 SMC, 1 LQR, 2 SMC + FBFN
CONTROLLER_IDS = {"smc": 0, "lqr": 1, "fbfn": 2}


def sat(x: ca.SX) -> ca.SX:
    """Boundary-layer replacement of sgn (section III.A: avoids chattering)."""
    return ca.fmin(ca.fmax(x, -1.0), 1.0)


def clamp(x: ca.SX, lo, hi) -> ca.SX:
    return ca.fmin(ca.fmax(x, lo), hi)


def wrap(a: ca.SX) -> ca.SX:
    return ca.atan2(ca.sin(a), ca.cos(a))


def sinc(a: ca.SX) -> ca.SX:
    """sin(a)/a without the 0/0 (the guarded division keeps the unused branch finite)."""
    small = ca.fabs(a) < 1e-4
    return ca.if_else(small, 1 - a * a / 6, ca.sin(a) / ca.if_else(small, 1, a))


def gains(robot: Robot, section: str) -> list[str]:
    return [p.name for p in robot.section(f"gains.{section}")]


def lqr_gains(robot: Robot, m: ReducedModel | None = None) -> tuple[np.ndarray, float]:
    """Discrete LQR on the nominal reduced model at the control period (the baseline).

    Balance/speed states ``[pitch, pitch_rate, v - v_ref, z]`` with input C_theta (A22 left
    out, as in the SMC: the servo's velocity loop absorbs friction); yaw-rate error with C_y.
    Returns ``(K[4], k_yaw)`` for ``C_theta = -K x`` and ``C_y = -k_yaw (w - w_ref)``."""
    m = m or reduced_model(robot)
    T = 1.0 / robot["control_rate_hz"]
    A = np.array([[0, 1, 0, 0], [m.A43, 0, 0, 0], [m.A23, 0, 0, 0], [0, 0, 1, 0]], float)
    B = np.array([[0], [m.B4], [m.B2], [0]], float)
    n = A.shape[0]
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, n + 1))]]) * T)
    Ad, Bd = E[:n, :n], E[:n, n:]
    Q = np.diag([robot["lqr_q_pitch"], robot["lqr_q_rate"], robot["lqr_q_speed"],
                 robot["lqr_q_int"]])
    Rm = np.array([[robot["lqr_r"]]])
    P = scipy.linalg.solve_discrete_are(Ad, Bd, Q, Rm)
    K = np.linalg.solve(Rm + Bd.T @ P @ Bd, Bd.T @ P @ Ad).ravel()
    # yaw: w' = B6 C_y -> w+ = w + T B6 C_y
    a, bb, q, r = 1.0, T * m.B6, robot["lqr_q_yaw"], robot["lqr_r_yaw"]
    p = scipy.linalg.solve_discrete_are(np.array([[a]]), np.array([[bb]]), np.array([[q]]),
                                        np.array([[r]]))[0, 0]
    k_yaw = bb * p * a / (r + bb * p * bb)
    return K, float(k_yaw)


@dataclass(frozen=True)
class _Design:
    """What the block builders share: the description, its nominal model and conversions."""
    robot: Robot
    m: ReducedModel
    u: Units
    leg: LegGeometry
    R: float  # wheel radius
    b: float  # half track
    T: float  # control period
    rnd: Callable[[ca.SX], ca.SX]  # rounding of the servo goals (identity for stability)

    @staticmethod
    def of(robot: Robot, quantize: bool) -> _Design:
        return _Design(robot, reduced_model(robot), Units(robot), LegGeometry(robot),
                       robot["wheel_radius"], robot["half_track"], 1.0 / robot["control_rate_hz"],
                       (lambda v: ca.floor(v + 0.5)) if quantize else (lambda v: v))


def _measure(d: _Design) -> ca.Function:
    """measure: OpenCR units -> robot frame (IMU library: rpy deg, gyro LSB)."""
    u = d.u
    sym = ca.SX.sym
    imu, wv, wdt, kt = sym("imu", 5), sym("wheel_vel", 2), sym("wheel_dticks", 2), sym(
        "knee_ticks", 2)
    att = ca.vertcat(u.deg_to_rad(imu[1]), u.gyro_rate(imu[3]), u.deg_to_rad(imu[0]),
                     u.gyro_rate(imu[2]))
    wrel = ca.vertcat(u.wheel_rate(wv[0], 0), u.wheel_rate(wv[1], 1))
    dphi = ca.vertcat(u.wheel_angle(wdt[0], 0), u.wheel_angle(wdt[1], 1))
    knee = ca.vertcat(u.knee_angle(kt[0]), u.knee_angle(kt[1]))
    return ca.Function("measure", [imu, wv, wdt, kt], [att, wrel, dphi, knee],
                       ["imu", "wheel_vel", "wheel_dticks", "knee_ticks"],
                       ["att", "wrel", "dphi", "knee"])


def _attitude(d: _Design) -> ca.Function:
    """attitude: pitch and roll from the raw accelerometer and gyro (our block; the paper
    takes pitch as measured)."""
    robot, T = d.robot, d.T
    sym = ca.SX.sym
    # The accelerometer (IMU library accData, body frame: x forward, y left, z up the body;
    # at rest ax = -g sin(pitch), ay = g sin(roll) cos(pitch), az = g cos(roll) cos(pitch), as
    # Madgwick's getPitch()/getRoll() read them) sits h above the axle, so it also feels the
    # motion: with forward axle acceleration a and pitch alpha, the specific force in the
    # body frame is
    #   f_x = a cos(alpha) + h alpha'' - g sin(alpha)
    #   f_z = a sin(alpha) - h alpha'^2 + g cos(alpha)
    # (point h (sin, cos) above the axle, differentiated twice), and on a turn the axle's
    # centripetal acceleration v psi' points left: f_y = v psi' + g sin(roll) (the mount
    # point's own -h roll'' averages out over a knee motion, its transients do not: see
    # knee_speed below). The block removes the
    # predicted motion terms, takes the tilt of what is left, and fuses it with the gyro
    # (complementary filter, time constant att_tau, longer for roll while the knees move;
    # 0.1 s while reset). Without the turn term a
    # 0.25 m/s, 0.5 m circle reads 0.73 deg of roll that the knees would then "level".
    # The roll gyro is the body x axis: pitched by alpha while turning at psi' it reads
    # roll' - psi' sin(alpha) (w_body = R^T w), 1.5 deg/s at 3 deg and 0.5 rad/s.
    acc, at_in, hat, a_fwd, pr_dot, v_in, wz_in, rst, g_a = (
        sym("acc", 3), sym("att", 4), sym("hat", 2), sym("a_fwd"), sym("pitch_rate_dot"),
        sym("v"), sym("yaw_rate"), sym("reset"), sym("gains", 3))
    knee_speed = sym("knee_speed")
    h = robot["imu_mount_z"]  # board height above the axle (imu_mount_x, forward, taken as 0)
    fx, fy, fz = (acc[i] * (robot["gravity"] / robot["accel_lsb_per_g"]) for i in range(3))
    roll_rate = at_in[3] + wz_in * ca.sin(hat[0])
    pred = ca.vertcat(hat[0] + T * at_in[1], hat[1] + T * roll_rate)
    gx = fx - a_fwd * ca.cos(pred[0]) - h * pr_dot
    gz = fz - a_fwd * ca.sin(pred[0]) + h * at_in[1] ** 2
    gy = fy - v_in * wz_in
    # roll from (gy, gz): gz = g cos(roll) cos(pitch), so tan(roll) = gy / gz at any pitch
    tilt_acc = ca.vertcat(ca.atan2(-gx, gz), ca.atan2(gy, gz))
    k = T / (ca.fmax(g_a[1], T) + T)
    # While the knees move the leg difference at speed s, their servos' transients shake
    # the board sideways (h roll'' at 0.1 m: 1-2 m/s2 for a few ms after each new goal), and
    # the samples, taken at fixed phases of the control period, do not average them out:
    # the 3 cm step read up to -2 deg of false roll. Roll then leans on its gyro: the pull
    # is scaled by v_g^2 / (v_g^2 + s^2), v_g = att_roll_knee_speed (1 at rest and on a
    # steady turn, ~0.02 while levelling the step at 0.03-0.04 m/s).
    # (A roll time constant of 10 s instead did as well on the step but kept the start of
    # the circle's turn, a pitch estimate 1 deg off times the yaw rate in the roll gyro's
    # correction, for 10 s: 0.48 deg of roll.)
    v_g2 = ca.fmax(g_a[2] ** 2, 1e-12)
    k_cf = [k, k * v_g2 / (v_g2 + knee_speed ** 2)]
    # What is left must look like gravity (|g| within 30 %, pointing up the body): a bad
    # motion estimate (the first wheel-tick difference after a reset, a bump) or a missing
    # sample would otherwise turn atan2 to +-180 deg; then the gyro carries the estimate.
    g_len = ca.sqrt(gx**2 + gy**2 + gz**2)
    plausible = ca.logic_and(ca.fabs(g_len - robot["gravity"]) < 0.3 * robot["gravity"],
                             gz > 0)
    # While reset (idle, arming) it jumps to the accelerometer's tilt when that is more than
    # 1 deg away (boot, a robot stood up again) and otherwise filters fast (tau 0.1 s) rather
    # than taking each noisy sample: the arming check's att_settle needs an estimate that
    # moves as the gyro says (a single jump counts for one period only there).
    k_rst = T / (0.1 + T)
    hat_next = []
    for i in range(2):
        innov = wrap(tilt_acc[i] - pred[i])
        p_rst = ca.if_else(ca.fabs(innov) > np.radians(1.0), tilt_acc[i], pred[i] + k_rst * innov)
        hat_next.append(ca.if_else(plausible,
                                   ca.if_else(rst > 0.5, p_rst, pred[i] + k_cf[i] * innov),
                                   pred[i]))
    return ca.Function("attitude", [acc, at_in, hat, a_fwd, pr_dot, v_in, wz_in, rst,
                                    g_a, knee_speed],
                       [ca.vertcat(*hat_next), tilt_acc, roll_rate],
                       ["acc", "att", "hat", "a_fwd", "pitch_rate_dot", "v", "yaw_rate",
                        "reset", "gains", "knee_speed"],
                       ["hat_next", "tilt_acc", "roll_rate"])


def _odometry(_d: _Design) -> ca.Function:
    """odometry: pose and measured speeds from the wheels, eq. 16-22."""
    sym = ca.SX.sym
    # The encoders turn with the body, so a wheel's ground travel is R (dphi_rel + dpitch).
    # Eq. 19 divides by b as the full track; Table 1's b is the half track: 2 b here.
    # The geometry (R_L, R_R, b) is live ([gains.odometry]): `balbot calibrate` (UMBmark)
    # measures the real robot's radii and effective half-track and writes them here.
    pose, dph, dpitch, wr, prate = sym("pose", 3), sym("dphi", 2), sym("dpitch"), sym(
        "wrel", 2), sym("pitch_rate")
    g_o = sym("gains", 3)
    r_l, r_r, b_o = g_o[0], g_o[1], g_o[2]
    ds_l, ds_r = r_l * (dph[0] + dpitch), r_r * (dph[1] + dpitch)
    ds = (ds_r + ds_l) / 2  # eq. 20
    dth = (ds_r - ds_l) / (2 * b_o)  # eq. 19
    pose_next = pose + ca.vertcat(ds * ca.cos(pose[2] + dth / 2), ds * ca.sin(pose[2] + dth / 2),
                                  dth)  # eq. 21
    gl, gr = r_l * (wr[0] + prate), r_r * (wr[1] + prate)  # ground speed of each wheel
    v_meas = (gl + gr) / 2
    yaw_rate = (gr - gl) / (2 * b_o)
    return ca.Function("odometry", [pose, dph, dpitch, wr, prate, g_o],
                       [pose_next, v_meas, yaw_rate],
                       ["pose", "dphi", "dpitch", "wrel", "pitch_rate", "gains"],
                       ["pose_next", "v", "yaw_rate"])


def _reference(_d: _Design) -> ca.Function:
    """reference: propagation of the reference pose, eq. 36 (exact along an arc)."""
    sym = ca.SX.sym
    qr, mur, dt = sym("qr", 3), sym("mur", 2), sym("dt")
    half = mur[1] * dt / 2
    step = mur[0] * dt * sinc(half)
    qr_next = ca.vertcat(qr[0] + step * ca.cos(qr[2] + half), qr[1] + step * ca.sin(qr[2] + half),
                         qr[2] + mur[1] * dt)
    return ca.Function("reference", [qr, mur, dt], [qr_next], ["qr", "mur", "dt"],
                       ["qr_next"])


def _motion_command(_d: _Design) -> ca.Function:
    """motion_command: the motion command generator (tracking law), eq. 37-45."""
    sym = ca.SX.sym
    # Eq. 37 prints x~ = x - x_r; eq. 39 holds for the error r(theta) (q_r - q): we use that.
    # The 1/e3bar of eq. 42 is regularised as e3bar / (e3bar^2 + eps^2): exact away from
    # e3bar = 0, and where e3bar ~ 0 we have v_r sin(e3) e2 ~ -alpha v_r e2^2 <= 0, so the
    # residual it adds to eq. 45 is non-positive there. 1 + alpha e1 is kept >= 0.25 (eq. 42
    # is singular at e1 = -1/alpha).
    # Backward references: on e3 = 0 the lateral error obeys e2' = -alpha v_r e2, stable only
    # for alpha v_r > 0. The paper's constant alpha > 0 assumes v_r > 0; here alpha takes the
    # sign of v_r as alpha tanh(v_r / v_eps): continuous through v_r = 0 (where e2 cannot be
    # steered by a non-holonomic robot anyway), equal to +-alpha within 1 % for
    # |v_r| > 2.6 v_eps, and alpha v_r >= 0 always, so eq. 43-45 hold for either sign at
    # constant v_r (alpha is constant there; a change of v_r's sign is a transient).
    q, qr, mur = sym("q", 3), sym("qr", 3), sym("mur", 2)
    g_m, lim = sym("gains", 5), sym("limits", 2)
    k1, k2, alpha_g, eps, v_eps = g_m[0], g_m[1], g_m[2], g_m[3], g_m[4]
    v_r, w_r = mur[0], mur[1]
    alpha = alpha_g * ca.tanh(v_r / v_eps)
    dx, dy = qr[0] - q[0], qr[1] - q[1]
    e1 = ca.cos(q[2]) * dx + ca.sin(q[2]) * dy
    e2 = -ca.sin(q[2]) * dx + ca.cos(q[2]) * dy
    e3 = wrap(qr[2] - q[2])
    e3b = e3 + alpha * e2  # eq. 40
    v_ref = k1 * e1 + v_r * ca.cos(e3)  # eq. 42
    w_ref = (k2 * e3b + v_r * ca.sin(e3) * e2 * e3b / (e3b**2 + eps**2)
             + alpha * v_r * ca.sin(e3) + w_r) / ca.fmax(1 + alpha * e1, 0.25)
    mu_ref = ca.vertcat(clamp(v_ref, -lim[0], lim[0]), clamp(w_ref, -lim[1], lim[1]))
    lyap = 0.5 * (e1**2 + e2**2 + e3b**2)  # eq. 44
    return ca.Function(
        "motion_command", [q, qr, mur, g_m, lim], [mu_ref, ca.vertcat(e1, e2, e3), lyap],
        ["q", "qr", "mur", "gains", "limits"], ["mu_ref", "e", "lyap"])


def _speed_limits(d: _Design) -> ca.Function:
    """speed_limits: the live speed limits scaled down with the battery voltage."""
    robot, R, b = d.robot, d.R, d.b
    sym = ca.SX.sym
    # The no-load speed of a DC servo scales with its supply: w_nl(V) = w_nl V / V_rated.
    # A wheel must reach |v|/R + b |w|/R plus what balancing needs on top (the relative wheel
    # rate v/R - pitch' swings while correcting the tilt), so the live limits are scaled down
    # together, when needed, until max_speed + b max_yaw_rate <= R w_nl(V) - speed_reserve.
    # battery_v is the firmware's filtered supply reading (hal_battery_voltage()).
    bv, g_l = sym("battery_v"), sym("limits", 3)
    v_avail = ca.fmax(R * robot["no_load_speed"] * bv / robot["rated_voltage"] - g_l[2], 0.0)
    demand = g_l[0] + b * g_l[1]
    scale = ca.fmin(1.0, v_avail / ca.fmax(demand, 1e-6))
    return ca.Function("speed_limits", [bv, g_l], [ca.vertcat(scale * g_l[0], scale * g_l[1])],
                       ["battery_v", "limits"], ["lim"])


def _balance_smc(d: _Design) -> ca.Function:
    """balance_smc: the aggregated hierarchical sliding-mode balance/speed control,
    eq. 28-33."""
    m, T = d.m, d.T
    sym = ca.SX.sym
    # First layer: S_alpha = w_alpha + K_alpha alpha (eq. 29), S_v = v - v_ref + K_i z
    # (eq. 30 plus a small speed integral z' = v - v_ref against pitch bias).
    # Second layer S1 = r1 S_alpha + r2 S_v (eq. 31). Differentiating (eq. 32 swaps r1/r2):
    #   S1' = r1 (f21 + g21 C + K_a w_a) + r2 (f22 + g22 C - v_ref' + K_i (v - v_ref))
    # with f21 = A43 sin(alpha), g21 = B4, f22 = A23 sin(alpha), g22 = B2. Choosing
    # S1' = -K_s1 sat(S1/phi) - K_s2 S1 gives C_theta below; the whole bracket is divided by
    # (r1 g21 + r2 g22) (eq. 33 leaves r1 phi2' - K sgn - K S1 outside it).
    # A22 v is not fed forward: the servo's velocity loop already cancels the friction.
    # Sliding dynamics (on S1 = 0) are stable for K_alpha > 0 and
    # 0 < r2/r1 < -B4/B2 (see tests/controllers/test_balance_smc.py).
    xb, rb, zb, g_b = sym("x", 3), sym("ref", 2), sym("z"), sym("gains", 8)
    k_a, r1, r2, ks1, ks2, phi, ki, zmax = (g_b[i] for i in range(8))
    al, wa, vv = xb[0], xb[1], xb[2]
    ev = vv - rb[0]
    s_a = wa + k_a * al
    s_v = ev + ki * zb
    s1 = r1 * s_a + r2 * s_v
    f21, f22 = m.A43 * ca.sin(al), m.A23 * ca.sin(al)
    c_theta = -(r1 * (f21 + k_a * wa) + r2 * (f22 - rb[1] + ki * ev) + ks1 * sat(s1 / phi)
                + ks2 * s1) / (r1 * m.B4 + r2 * m.B2)
    z_next = clamp(zb + T * ev, -zmax, zmax)
    return ca.Function("balance_smc", [xb, rb, zb, g_b], [c_theta, z_next, s1],
                       ["x", "ref", "z", "gains"], ["c_theta", "z_next", "s"])


def _yaw_smc(d: _Design) -> ca.Function:
    """yaw_smc: sliding-mode yaw-rate control, eq. 23-27."""
    m = d.m
    sym = ca.SX.sym
    # Yaw model w' = A66 w + B6 C_y (eq. 9, the paper's R b / G_alpha); f23 = A66 w is not
    # fed forward, for the same reason as A22.
    wy, ry, g_y = sym("w"), sym("ref", 2), sym("gains", 3)
    s_eta = wy - ry[0]  # eq. 23
    c_y = (ry[1] - g_y[0] * sat(s_eta / g_y[2]) - g_y[1] * s_eta) / m.B6  # eq. 25
    return ca.Function("yaw_smc", [wy, ry, g_y], [c_y, s_eta], ["w", "ref", "gains"],
                       ["c_y", "s"])


def _torque_to_speed(d: _Design) -> ca.Function:
    """torque_to_speed: torques -> wheel velocity commands and goals, eq. 10-15."""
    m, u, R, T, rnd = d.m, d.u, d.R, d.T, d.rnd
    J_c, J_d = m.j_common(R), m.j_differential(R, d.b)
    sym = ca.SX.sym
    # tau_R = (C_theta + C_y)/2, tau_L = (C_theta - C_y)/2 (eq. 10-11). Eq. 14-15 integrate
    # tau/J into the velocity command; J is the effective inertia of each mode (common and
    # differential, see ReducedModel.j_common / j_differential), not the wheel's own.
    # Gravity coupling: on the reduced model a common torque C gives each wheel the relative
    # acceleration v'/R - alpha'' = (B2/R - B4) C + (A23/R - A43) sin(alpha) (eq. 8 minus
    # eq. 7), about 76.4 C - 95.7 sin(alpha) for Table 1. A velocity-servoed wheel imposes
    # that acceleration, so the command includes the gravity term; without it the servoed
    # loop acts as if A43 = 13.2 (not 32.6) and A23 = +1.3 (not -6.3), and the balance poles
    # move from the design's {-11, -2.84 +- 3.36j, -0.73} at k_alpha 3 (tests/controllers/
    # test_poles.py; the default k_alpha 5 gives {-11, -8.77, -1.25 +- 0.22j}).
    c, w_prev, pitch_t = sym("c", 2), sym("w_prev", 2), sym("pitch")
    a_c = c[0] / (2 * J_c) + (m.A23 / R - m.A43) * ca.sin(pitch_t)
    a_d = c[1] / (2 * J_d)
    w_cmd = ca.vertcat(clamp(w_prev[0] + T * (a_c - a_d), -u.vel_limit, u.vel_limit),
                       clamp(w_prev[1] + T * (a_c + a_d), -u.vel_limit, u.vel_limit))
    goal = ca.vertcat(rnd(u.wheel_units(w_cmd[0], 0)), rnd(u.wheel_units(w_cmd[1], 1)))
    return ca.Function("torque_to_speed", [c, w_prev, pitch_t], [w_cmd, goal],
                       ["c", "w_prev", "pitch"], ["w_cmd", "goal"])


def _knee_level(d: _Design) -> ca.Function:
    """knee_level: knee levelling on roll (our law; the paper names only the goal)."""
    u, leg, b, T, rnd = d.u, d.leg, d.b, d.T, d.rnd
    sym = ca.SX.sym
    # Roll = atan((z_L - z_R) / 2b) with z = ground + leg length. A PI law on roll, written
    # as an integrator of the leg-length difference: dl' = -2b (k_roll roll + k_rate roll'),
    # so a ground ramp h' leaves roll ~ h' / (2 b k_roll). Both legs move symmetrically
    # about the commanded height; dl is clamped (anti-windup) to what the knees can reach.
    at, dl, height, g_k = sym("att", 4), sym("dl"), sym("height"), sym("gains", 3)
    dl_next = clamp(dl - 2 * b * T * (g_k[0] * at[2] + g_k[1] * at[3]), -g_k[2], g_k[2])
    l_l, l_r = leg.nominal + height + dl_next / 2, leg.nominal + height - dl_next / 2
    kn = ca.vertcat(clamp(leg.angle(l_l), leg.q_min, leg.q_max),
                    clamp(leg.angle(l_r), leg.q_min, leg.q_max))
    kgoal = rnd(u.knee_ticks(kn))
    return ca.Function("knee_level", [at, dl, height, g_k], [dl_next, kn, kgoal],
                       ["att", "dl", "height", "gains"], ["dl_next", "knee", "goal"])


def _lqr(d: _Design) -> ca.Function:
    """lqr: the LQR baseline (same nominal model, same conversion; ``lqr_gains``)."""
    robot, m, T = d.robot, d.m, d.T
    sym = ca.SX.sym
    K, k_yaw = lqr_gains(robot, m)
    xl, rl, wl, zl, zl_max = sym("x", 3), sym("ref", 2), sym("w"), sym("z"), sym("z_max")
    evl = xl[2] - rl[0]
    c_l = ca.vertcat(-(K[0] * xl[0] + K[1] * xl[1] + K[2] * evl + K[3] * zl),
                     -k_yaw * (wl - rl[1]))
    zl_next = clamp(zl + T * evl, -zl_max, zl_max)  # the live z_max of [gains.balance]
    return ca.Function("lqr", [xl, rl, wl, zl, zl_max], [c_l, zl_next],
                       ["x", "ref", "w", "z", "z_max"], ["c", "z_next"])


def _fbfn(d: _Design) -> ca.Function:
    """fbfn: FBFN adaptive compensation of both sliding subsystems (codegen/fbfn.py)."""
    return build_fbfn(d.robot, d.m, d.T, d.u.vel_limit)


# The blocks in the order build_blocks has always returned them (firmware and C follow it).
_BLOCKS = (_measure, _attitude, _odometry, _reference, _motion_command, _speed_limits,
           _balance_smc, _yaw_smc, _torque_to_speed, _knee_level, _lqr, _fbfn)


def build_blocks(robot: Robot, *, quantize: bool = True) -> dict[str, ca.Function]:
    """All controller blocks plus ``control_step``, as CasADi functions (SX, inlined).

    ``quantize=False`` leaves the goal positions/velocities unrounded: only for the
    linearisation in codegen.stability (rounding has zero derivative)."""
    d = _Design.of(robot, quantize)
    f = {fn.name(): fn for fn in (block(d) for block in _BLOCKS)}
    f["control_step"] = _control_step(robot, f)
    return f


def _control_step(robot: Robot, f: dict[str, ca.Function]) -> ca.Function:
    """One period of Fig. 2: measure -> odometry -> (reference + motion command | setpoint)
    -> balance/speed + yaw (SMC or LQR) -> torque-to-speed -> knee levelling."""
    sym = ca.SX.sym
    T = 1.0 / robot["control_rate_hz"]
    names = [p.name for p in robot.tunables()]
    sens, st, ref, cmd = sym("sensors", len(SENSORS)), sym("state", len(STATE)), sym(
        "ref", len(REF)), sym("cmd", len(CMD))
    par = sym("params", len(names))

    def param(name: str) -> ca.SX:
        return par[names.index(name)]

    def G(section: str) -> ca.SX:
        return ca.vertcat(*[param(n) for n in gains(robot, section)])

    S = {n: sens[i] for i, n in enumerate(SENSORS)}
    X = {n: st[i] for i, n in enumerate(STATE)}
    Rf = {n: ref[i] for i, n in enumerate(REF)}
    Cm = {n: cmd[i] for i, n in enumerate(CMD)}
    reset = Cm["reset"]

    imu = ca.vertcat(S["roll_deg"], S["pitch_deg"], S["gyro_x_raw"], S["gyro_y_raw"],
                     S["gyro_z_raw"])
    att, wrel, dphi, knee = f["measure"](
        imu, ca.vertcat(S["wheel_vel_l"], S["wheel_vel_r"]),
        ca.vertcat(S["wheel_dticks_l"], S["wheel_dticks_r"]),
        ca.vertcat(S["knee_ticks_l"], S["knee_ticks_r"]))
    prate = att[1]
    pose = ca.vertcat(X["x"], X["y"], X["theta"])
    # v does not depend on dpitch: the attitude block's motion prediction takes it first
    _, v_now, wy_now = f["odometry"](pose, dphi, 0.0, wrel, prate, G("odometry"))
    a_fwd = ca.if_else(reset > 0.5, 0.0, (v_now - X["v_prev"]) / T)
    pr_dot = ca.if_else(reset > 0.5, 0.0, (prate - X["pitch_rate_prev"]) / T)
    # the leg difference's speed this period, from the knee law on the last roll estimate and
    # the roll gyro (knee_level below; its clamp included): what shakes the roll accelerometer
    g_k = G("knee")
    rr_now = att[3] + wy_now * ca.sin(X["pitch_hat"])
    dl_pred = clamp(X["dl"] - 2 * robot["half_track"] * T * (g_k[0] * X["roll_hat"]
                                                             + g_k[1] * rr_now),
                    -g_k[2], g_k[2])
    hat, _, roll_rate = f["attitude"](
        ca.vertcat(S["acc_x_raw"], S["acc_y_raw"], S["acc_z_raw"]), att,
        ca.vertcat(X["pitch_hat"], X["roll_hat"]), a_fwd, pr_dot, v_now, wy_now, reset,
        G("attitude"), ca.fabs(dl_pred - X["dl"]) / T)
    # attitude_source 0: the IMU library's rpy (cIMU); 1: the block above
    fused = param("attitude_source") > 0.5
    pitch = ca.if_else(fused, hat[0], att[0])
    att = ca.vertcat(pitch, att[1], ca.if_else(fused, hat[1], att[2]),
                     ca.if_else(fused, roll_rate, att[3]))
    dpitch = ca.if_else(reset > 0.5, 0, pitch - X["pitch_prev"])
    pose_n, v, wy = f["odometry"](pose, dphi, dpitch, wrel, prate, G("odometry"))

    qr = f["reference"](ca.vertcat(Rf["x_r"], Rf["y_r"], Rf["theta_r"]),
                        ca.vertcat(Rf["v_r"], Rf["w_r"]), Rf["dt"])
    mur = ca.vertcat(Rf["v_r"], Rf["w_r"])
    lim = f["speed_limits"](S["battery_v"], ca.vertcat(param("max_speed"), param("max_yaw_rate"),
                                                       param("speed_reserve")))
    mu, e, lyap = f["motion_command"](pose_n, qr, mur, G("motion"), lim)
    track = Cm["track"] > 0.5
    v_target = ca.if_else(track, mu[0], clamp(Cm["v_sp"], -lim[0], lim[0]))
    w_target = ca.if_else(track, mu[1], clamp(Cm["w_sp"], -lim[1], lim[1]))
    # Rate-limit the references so that their backward-difference derivatives (the
    # phi2'' of eq. 32 and phi3' of eq. 24) stay bounded.
    dv_max, dw_max = param("max_accel") * T, param("max_yaw_accel") * T
    v_prev = ca.if_else(reset > 0.5, v, X["v_ref_prev"])
    w_prev_ref = ca.if_else(reset > 0.5, wy, X["w_ref_prev"])
    v_ref = v_prev + clamp(v_target - v_prev, -dv_max, dv_max)
    w_ref = w_prev_ref + clamp(w_target - w_prev_ref, -dw_max, dw_max)
    v_ref_dot, w_ref_dot = (v_ref - v_prev) / T, (w_ref - w_prev_ref) / T

    z = ca.if_else(reset > 0.5, 0, X["z"])
    xb = ca.vertcat(pitch, prate, v)
    c_th, z_smc, s1 = f["balance_smc"](xb, ca.vertcat(v_ref, v_ref_dot), z, G("balance"))
    c_y, s_eta = f["yaw_smc"](wy, ca.vertcat(w_ref, w_ref_dot), G("yaw"))
    c_lqr, z_lqr = f["lqr"](xb, ca.vertcat(v_ref, w_ref), wy, z, param("z_max"))
    use_lqr = ca.fabs(param("controller") - 1) < 0.5
    use_fbfn = param("controller") > 1.5
    # After a reset (start, re-arm) the velocity integrator of eq. 14-15 starts from the
    # wheels' measured speed, so the first command is continuous.
    w_prev = ca.if_else(reset > 0.5, wrel, ca.vertcat(X["w_prev_l"], X["w_prev_r"]))
    # SMC + FBFN: the weights restart from 0 on every reset and adapt only while it balances
    # (the last wheel commands tell whether the wheels were saturated)
    w_fb = ca.if_else(reset > 0.5, 0, ca.vertcat(*(X[n] for n in FBFN_WEIGHTS)))
    dc, w_fb_next, w_fb_norm = f["fbfn"](
        ca.vertcat(pitch, v, wy), ca.vertcat(s1, s_eta), w_fb,
        ca.logic_and(use_fbfn, reset < 0.5), w_prev, G("fbfn"),
        ca.vertcat(param("r1"), param("r2"), param("k_s1"), param("phi_s1"), param("k_eta1"),
                   param("phi_eta")))
    c_smc = ca.vertcat(c_th, c_y) + ca.if_else(use_fbfn, dc, ca.DM.zeros(2))
    c = ca.vertcat(ca.if_else(use_lqr, c_lqr[0], c_smc[0]), ca.if_else(use_lqr, c_lqr[1], c_smc[1]))
    z_next = ca.if_else(use_lqr, z_lqr, z_smc)

    w_cmd, goal = f["torque_to_speed"](c, w_prev, pitch)
    dl_next, _, kgoal = f["knee_level"](att, X["dl"], Cm["knee_height"], G("knee"))

    # Attitude settled (the arming check reads att_settle): OpenCR's IMU library starts its
    # Madgwick filter level after begin() and moves it toward the true tilt at <= 2 beta =
    # 0.2 rad/s (11.5 deg/s), with the gyro near zero; a converged estimate moves as the
    # gyro says. att_drift low-passes (tau 0.5 s) d(pitch)/dt - gyro in deg/s, clipped at
    # +-20 deg/s (a single jump, e.g. a re-seeded estimate, counts for one period only);
    # signed, so sample noise averages out while a converging filter's steady pull does not.
    # att_settle counts the seconds |att_drift| has stayed below att_settle_dps (zero at boot).
    drift_in = clamp(np.degrees(1.0) * ((pitch - X["pitch_prev"]) / T - prate), -20.0, 20.0)
    drift = X["att_drift"] + T / (0.5 + T) * (drift_in - X["att_drift"])
    settle = ca.if_else(ca.fabs(drift) < param("att_settle_dps"),
                        ca.fmin(X["att_settle"] + T, param("att_settle_s")), 0.0)
    # Every output entry is given by its name; _by_name lays them out in the order of the lists.
    nxt = {"x": pose_n[0], "y": pose_n[1], "theta": pose_n[2], "z": z_next,
           "w_prev_l": w_cmd[0], "w_prev_r": w_cmd[1], "dl": dl_next, "pitch_prev": pitch,
           "v_ref_prev": v_ref, "w_ref_prev": w_ref, "att_drift": drift, "att_settle": settle,
           "pitch_hat": hat[0], "v_prev": v, "pitch_rate_prev": prate, "roll_hat": hat[1],
           **{n: w_fb_next[i] for i, n in enumerate(FBFN_WEIGHTS)}}
    tel = {"pitch": pitch, "pitch_rate": prate, "roll": att[2], "roll_rate": att[3], "v": v,
           "yaw_rate": wy, "x": pose_n[0], "y": pose_n[1], "theta": pose_n[2],
           "x_ref": qr[0], "y_ref": qr[1], "theta_ref": qr[2], "v_ref": v_ref, "w_ref": w_ref,
           "e1": e[0], "e2": e[1], "e3": e[2], "c_theta": c[0], "c_y": c[1],
           "knee_l": knee[0], "knee_r": knee[1], "s1": s1, "s_eta": s_eta, "lyap": lyap,
           "fbfn_w": w_fb_norm}
    out = {"wheel_goal_l": goal[0], "wheel_goal_r": goal[1],
           "knee_goal_l": kgoal[0], "knee_goal_r": kgoal[1]}
    return ca.Function(
        "control_step", [sens, st, ref, cmd, par],
        [_by_name("goal", GOAL, out), _by_name("state_next", STATE, nxt),
         _by_name("telemetry", TELEMETRY, tel)],
        ["sensors", "state", "ref", "cmd", "params"], ["goal", "state_next", "telemetry"])


def _by_name(what: str, names: list[str], entries: dict[str, ca.SX]) -> ca.SX:
    """The column vector of ``entries`` in the order of ``names``, which they must match
    exactly (one scalar each): a positional vertcat would let two swapped entries pass."""
    missing = [n for n in names if n not in entries]
    extra = [n for n in entries if n not in names]
    if missing or extra:
        raise ValueError(f"control_step {what}: no entry for {missing}, entries not in its "
                         f"layout {extra}")
    wide = [n for n in names if entries[n].numel() != 1]
    if wide:
        raise ValueError(f"control_step {what}: not scalar: {wide}")
    return ca.vertcat(*(entries[n] for n in names))


def default_params(robot: Robot) -> np.ndarray:
    """The tunable parameter vector in robot.tunables() order (control_step's ``params``)."""
    return np.array([p.value for p in robot.tunables()], float)


