"""Stand-in controller blocks with the exact names and I/O of docs/design.md's table.

Used only while (and if) ``codegen/controllers.py`` is absent: the C backend, the firmware
core and the equivalence tests then still exercise every operation kind the real blocks use
(trig, tanh, sign, clamps, if_else, divisions). The equations are simplified on purpose.
"""

from __future__ import annotations

import casadi as ca

from codegen.robot import Robot

__all__ = ["build_blocks"]


def _sat(x: ca.SX) -> ca.SX:
    return ca.fmin(ca.fmax(x, -1), 1)


def build_blocks(robot: Robot) -> dict[str, ca.Function]:
    sx = ca.SX.sym
    T = 1.0 / robot["control_rate_hz"]
    R, b = robot["wheel_radius"], robot["half_track"]
    unit = robot["velocity_unit_rpm"] * 2 * ca.pi / 60
    tpr = robot["position_ticks_per_rev"]
    dps = ca.pi / 180
    blocks: dict[str, ca.Function] = {}

    imu, wv, dt_, kt = sx("imu", 5), sx("wheel_vel", 2), sx("wheel_dticks", 2), sx("knee_ticks", 2)
    dirs = ca.DM([robot["wheel_dir_left"], robot["wheel_dir_right"]])
    att = ca.vertcat(imu[1] * dps, imu[4] / robot["gyro_lsb_per_dps"] * dps, imu[0] * dps,
                     imu[3] / robot["gyro_lsb_per_dps"] * dps)
    blocks["measure"] = ca.Function(
        "measure", [imu, wv, dt_, kt],
        [att, dirs * wv * unit, dirs * dt_ * 2 * ca.pi / tpr,
         robot["knee_nominal"] + (kt - robot["knee_zero_ticks"]) * 2 * ca.pi / tpr],
        ["imu", "wheel_vel", "wheel_dticks", "knee_ticks"], ["att", "wrel", "dphi", "knee"])

    pose, dphi, dpitch, wrel, prate = sx("pose", 3), sx("dphi", 2), sx("dpitch"), sx("wrel", 2), \
        sx("pitch_rate")
    dsl, dsr = R * (dphi[0] + dpitch), R * (dphi[1] + dpitch)
    ds, dth = (dsr + dsl) / 2, (dsr - dsl) / (2 * b)
    blocks["odometry"] = ca.Function(
        "odometry", [pose, dphi, dpitch, wrel, prate],
        [pose + ca.vertcat(ds * ca.cos(pose[2] + dth / 2), ds * ca.sin(pose[2] + dth / 2), dth),
         R * ((wrel[0] + wrel[1]) / 2 + prate), R * (wrel[1] - wrel[0]) / (2 * b)],
        ["pose", "dphi", "dpitch", "wrel", "pitch_rate"], ["pose_next", "v", "yaw_rate"])

    qr, mur, dt = sx("qr", 3), sx("mur", 2), sx("dt")
    blocks["reference"] = ca.Function(
        "reference", [qr, mur, dt],
        [qr + dt * ca.vertcat(mur[0] * ca.cos(qr[2]), mur[0] * ca.sin(qr[2]), mur[1])],
        ["qr", "mur", "dt"], ["qr_next"])

    q, g = sx("q", 3), sx("gains", 4)
    k1, k2, alpha, eps = g[0], g[1], g[2], g[3]
    dx, dy, dth3 = q[0] - qr[0], q[1] - qr[1], q[2] - qr[2]
    e1 = ca.cos(q[2]) * dx + ca.sin(q[2]) * dy
    e2 = -ca.sin(q[2]) * dx + ca.cos(q[2]) * dy
    e3 = ca.atan2(ca.sin(dth3), ca.cos(dth3))
    e3b = e3 + alpha * e2
    e3r = ca.if_else(ca.fabs(e3b) < eps, ca.if_else(e3b < 0, -eps, eps), e3b)
    vref = k1 * e1 + mur[0] * ca.cos(e3)
    wref = (k2 * e3b + mur[0] * ca.sin(e3) / e3r * e2 + alpha * mur[0] * ca.sin(e3) + mur[1]) / (
        1 + alpha * ca.fmax(e1, -0.5 / alpha))
    blocks["motion_command"] = ca.Function(
        "motion_command", [q, qr, mur, g],
        [ca.vertcat(vref, wref), ca.vertcat(e1, e2, e3), (e1**2 + e2**2 + e3b**2) / 2],
        ["q", "qr", "mur", "gains"], ["mu_ref", "e", "lyap"])

    x, ref, z, gb = sx("x", 3), sx("ref", 2), sx("z"), sx("gains", 8)
    ka, r1, r2, ks1, ks2, phi, ki, zmax = (gb[i] for i in range(8))
    z_next = ca.fmin(ca.fmax(z + T * ki * (x[2] - ref[0]), -zmax), zmax)
    s1 = r1 * (x[1] + ka * x[0]) + r2 * (x[2] - ref[0] + z_next)
    c_th = -(ks1 * ca.sign(s1) * 0.1 + ks1 * _sat(s1 / phi) + ks2 * s1 * 0.05) + 0.2 * ref[1] \
        + 0.5 * ca.sin(x[0])
    blocks["balance_smc"] = ca.Function(
        "balance_smc", [x, ref, z, gb], [c_th, z_next, s1],
        ["x", "ref", "z", "gains"], ["c_theta", "z_next", "s"])

    w, gy = sx("w"), sx("gains", 3)
    s_eta = w - ref[0]
    blocks["yaw_smc"] = ca.Function(
        "yaw_smc", [w, ref, gy],
        [0.01 * (ref[1] - gy[0] * _sat(s_eta / gy[2]) - gy[1] * s_eta), s_eta],
        ["w", "ref", "gains"], ["c_y", "s"])

    c, wp = sx("c", 2), sx("w_prev", 2)
    J = robot["wheel_iaxle"] + robot["reflected_inertia"]
    wmax = robot["velocity_limit_units"] * unit
    tau = ca.vertcat(0.5 * (c[0] - c[1]), 0.5 * (c[0] + c[1]))
    w_cmd = ca.fmin(ca.fmax(wp + T * tau / J, -wmax), wmax)
    blocks["torque_to_speed"] = ca.Function(
        "torque_to_speed", [c, wp], [w_cmd, ca.floor(dirs * w_cmd / unit + 0.5)],
        ["c", "w_prev"], ["w_cmd", "goal"])

    a4, dl, height, gk = sx("att", 4), sx("dl"), sx("height"), sx("gains", 3)
    dl_next = ca.fmin(ca.fmax(dl + T * (gk[0] * a4[2] + gk[1] * a4[3]) * 0.01, -gk[2]), gk[2])
    knee_cmd = ca.fmin(ca.fmax(robot["knee_nominal"] + ca.vertcat(1, -1) * dl_next * 10
                               - height * 5, robot["knee_min"]), robot["knee_max"])
    blocks["knee_level"] = ca.Function(
        "knee_level", [a4, dl, height, gk],
        [dl_next, knee_cmd,
         ca.floor(robot["knee_zero_ticks"] + (knee_cmd - robot["knee_nominal"]) * tpr
                  / (2 * ca.pi) + 0.5)],
        ["att", "dl", "height", "gains"], ["dl_next", "knee", "goal"])
    xl, rl, wl, zl = sx("x", 3), sx("ref", 2), sx("w"), sx("z")
    zn = zl + T * (xl[2] - rl[0])
    blocks["lqr"] = ca.Function(
        "lqr", [xl, rl, wl, zl],
        [ca.vertcat(-(20 * xl[0] + 2 * xl[1] + 3 * (xl[2] - rl[0]) + 1 * zn), -0.3 * (wl - rl[1])),
         zn], ["x", "ref", "w", "z"], ["c", "z_next"])
    return blocks
