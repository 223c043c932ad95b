"""Robot dynamics in CasADi: the full nonlinear model (Lagrange) and the paper's reduced model.

Full model
----------
Generalised coordinates ``q = (x, y, psi, theta, phi_L, phi_R)``: axle-centre position, yaw,
body pitch (positive = leaning forward), absolute wheel angles. Rolling without slipping gives
three non-holonomic constraints, so the velocities are ``qdot = S(q) nu`` with the independent
velocities ``nu = (phi_L', phi_R', theta')``::

    v = R (phi_L' + phi_R') / 2,   psi' = R (phi_R' - phi_L') / (2 b)
    x' = v cos psi,  y' = v sin psi

Lagrange-d'Alembert: with ``E = d/dt dL/dqdot - dL/dq`` the constraint forces drop out of
``S^T (E - Q) = 0``, which is solved for ``nu'``. (Applying Lagrange's equations directly to
``(phi_L, phi_R, theta)`` would miss the centripetal term ``M_b L sin(theta) psi'^2`` in the
forward equation and the Coriolis coupling in yaw: the constraints are not integrable.)

Energies (body inertia diag(Ixx, Iyy, Izz) about its CoM, body frame = yaw then pitch)::

    T = 1/2 M_b |p_b'|^2 + 1/2 (Ixx sin^2 th psi'^2 + Iyy th'^2 + Izz cos^2 th psi'^2)
      + sum_wheels [1/2 M_w |p_w'|^2 + 1/2 I_wa phi'^2 + 1/2 I_wd psi'^2]
      + sum_wheels 1/2 J_r (phi' - th')^2          # rotor seen through the gearbox
    V = M_b g L cos th

Generalised forces: each motor torque ``tau`` acts between body and wheel, so it enters
``Q_phi = +tau, Q_theta = -tau``; friction (viscous + smoothed Coulomb) acts on the same
relative rotation; a push ``F`` at the CoM along the heading enters through ``dp_b/dq``.

Reduced model (eq. 1-9)
-----------------------
Linearising the torque-driven model at upright (theta = 0) and writing ``C_theta = C_L + C_R``
(common torque) and ``C_y = C_R - C_L`` (differential torque) gives eq. 8-9 with::

    M   = M_b + 2 M_w + 2 I_wa / R^2         (translating mass incl. wheel spin)
    J_p = I_yy + M_b L^2                     (body pitch inertia about the axle)
    D   = M J_p - (M_b L)^2
    A43 = M M_b g L / D                      B4 = -(M + M_b L / R) / D
    A23 = -(M_b L)^2 g / D                   B2 = (J_p / R + M_b L) / D
    I_psi = I_zz + 2 I_wd + 2 M_w b^2 + 2 I_wa b^2 / R^2
    B6  = (b / R) / I_psi
    A22 = -2 c_v B2 / R,  A66 = -2 c_v b B6 / R   (viscous c_v per wheel, on v and psi')

Where the paper differs: eq. 4 writes the yaw input as ``B6 (C_L - C_R)``; with eq. 19's
``theta`` counter-clockwise positive (right wheel forward turns left) the yaw input is
``B6 (C_R - C_L)``, which is what eq. 10-11 imply. We use that one convention everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
from balbot.codegen.robot import Robot

__all__ = ["ReducedModel", "reduced_model", "full_dynamics", "FullModel", "free_dynamics",
           "FreeModel"]


@dataclass(frozen=True)
class ReducedModel:
    """Coefficients of eq. 1-9 (per N m of C_theta = C_L + C_R and of C_y = C_R - C_L)."""

    A22: float
    A23: float
    A43: float
    A66: float
    B2: float
    B4: float
    B6: float
    I_psi: float

    def j_common(self, R: float) -> float:
        """Effective inertia for eq. 14-15 in the common (forward/pitch) mode.

        A velocity-controlled wheel turns the torque law into a relative wheel acceleration
        command. A common torque C_theta makes each wheel turn relative to the body at
        ``v'/R - theta'' = (B2/R - B4) C_theta`` while carrying C_theta/2, so the inertia
        that maps its torque to its acceleration is ``1 / (2 (B2/R - B4))``. (The wheel's
        own 0.003 kg m^2 would make the loop several times too stiff.)"""
        return 1.0 / (2.0 * (self.B2 / R - self.B4))

    def j_differential(self, R: float, b: float) -> float:
        """Effective inertia for eq. 14-15 in the differential (yaw) mode: a differential
        torque C_y gives psi'' = B6 C_y and relative wheel accelerations
        ``a_R - a_L = 2 b psi'' / R``, so ``J = R / (2 b B6) = R^2 I_psi / (2 b^2)``."""
        return R / (2.0 * b * self.B6)


def reduced_model(robot: Robot) -> ReducedModel:
    """The nominal reduced model, eq. 1-9, from the robot description (closed form)."""
    Mb, Mw = robot["body_mass"], robot["wheel_mass"]
    R, L = robot["wheel_radius"], robot["com_height"]
    b, g = robot["half_track"], robot["gravity"]
    Iyy, Izz = robot["body_iyy"], robot["body_izz"]
    Iwa, Iwd = robot["wheel_iaxle"], robot["wheel_idiam"]
    cv = robot["viscous_friction"]
    M = Mb + 2 * Mw + 2 * Iwa / R**2
    Jp = Iyy + Mb * L**2
    D = M * Jp - (Mb * L) ** 2
    B2 = (Jp / R + Mb * L) / D
    B4 = -(M + Mb * L / R) / D
    I_psi = Izz + 2 * Iwd + 2 * Mw * b**2 + 2 * Iwa * b**2 / R**2
    B6 = (b / R) / I_psi
    return ReducedModel(
        A22=-2 * cv * B2 / R,
        A23=-((Mb * L) ** 2) * g / D,
        A43=M * Mb * g * L / D,
        A66=-2 * cv * b * B6 / R,
        B2=B2,
        B4=B4,
        B6=B6,
        I_psi=I_psi,
    )


@dataclass(frozen=True)
class FullModel:
    """Symbolic full dynamics. ``nu_dot(q, nu, tau, F, L)`` and the energy, as CasADi
    functions; ``kinematics`` maps nu to qdot."""

    nu_dot: ca.Function  # (q[6], nu[3], tau[2], push[1], L[1]) -> nu_dot[3]
    qdot: ca.Function  # (q[6], nu[3]) -> qdot[6]
    energy: ca.Function  # (q[6], nu[3], L[1]) -> T + V


@dataclass(frozen=True)
class _Lagrangian:
    q: ca.SX
    qd: ca.SX
    tau: ca.SX
    push: ca.SX
    L: ca.SX
    H: ca.SX       # mass matrix d2T/dqd2 (6x6)
    bias: ca.SX    # (dp/dq) qd - dLag/dq
    Q: ca.SX       # generalised forces of motors, gear friction and push
    energy: ca.SX  # T + V


def _lagrangian(robot: Robot, friction: bool, rotor: bool) -> _Lagrangian:
    """Energies and generalised forces over q, qd (the module docstring's T, V, Q)."""
    Mb, Mw = robot["body_mass"], robot["wheel_mass"]
    b, g = robot["half_track"], robot["gravity"]
    Ixx, Iyy, Izz = robot["body_ixx"], robot["body_iyy"], robot["body_izz"]
    Iwa, Iwd = robot["wheel_iaxle"], robot["wheel_idiam"]
    Jr = robot["reflected_inertia"] if rotor else 0.0

    q = ca.SX.sym("q", 6)
    qd = ca.SX.sym("qd", 6)
    tau = ca.SX.sym("tau", 2)
    push = ca.SX.sym("push")
    L = ca.SX.sym("L")
    x, y, psi, th = q[0], q[1], q[2], q[3]
    psid, thd, phLd, phRd = (qd[i] for i in range(2, 6))

    # Body CoM and wheel centres (axle at constant height R: flat ground for the sagittal
    # dynamics; ground steps only roll the body, see hil.plant).
    p_b = ca.vertcat(x + L * ca.sin(th) * ca.cos(psi), y + L * ca.sin(th) * ca.sin(psi),
                     L * ca.cos(th))
    p_wl = ca.vertcat(x - b * ca.sin(psi), y + b * ca.cos(psi), 0)
    p_wr = ca.vertcat(x + b * ca.sin(psi), y - b * ca.cos(psi), 0)

    def vel(p: ca.SX) -> ca.SX:
        return ca.jtimes(p, q, qd)

    v_b, v_wl, v_wr = vel(p_b), vel(p_wl), vel(p_wr)
    T = (
        0.5 * Mb * ca.dot(v_b, v_b)
        + 0.5 * (Ixx * ca.sin(th) ** 2 * psid**2 + Iyy * thd**2 + Izz * ca.cos(th) ** 2 * psid**2)
        + 0.5 * Mw * (ca.dot(v_wl, v_wl) + ca.dot(v_wr, v_wr))
        + 0.5 * Iwa * (phLd**2 + phRd**2)
        + Iwd * psid**2
        + 0.5 * Jr * ((phLd - thd) ** 2 + (phRd - thd) ** 2)
    )
    V = Mb * g * L * ca.cos(th)
    Lag = T - V

    # E = H qdd + (dp/dq) qd - dL/dq, with p = dL/dqd.
    p = ca.gradient(Lag, qd)
    H = ca.jacobian(p, qd)
    bias = ca.mtimes(ca.jacobian(p, q), qd) - ca.gradient(Lag, q)

    # Generalised forces: motors and friction between body and wheel, push at the CoM.
    w_rel = ca.vertcat(phLd - thd, phRd - thd)
    t_wheel = tau
    if friction:
        cv, cc, ws = (robot["viscous_friction"], robot["coulomb_friction"],
                      robot["coulomb_smoothing"])
        t_wheel = t_wheel - cv * w_rel - cc * ca.tanh(w_rel / ws)
    Q = ca.vertcat(0, 0, 0, -(t_wheel[0] + t_wheel[1]), t_wheel[0], t_wheel[1])
    e_fwd = ca.vertcat(ca.cos(psi), ca.sin(psi), 0)
    Q = Q + push * ca.mtimes(ca.jacobian(p_b, q).T, e_fwd)
    return _Lagrangian(q, qd, tau, push, L, H, bias, Q, T + V)


def full_dynamics(
    robot: Robot, *, friction: bool = True, rotor: bool = True,
    radii: tuple[float, float] | None = None,
) -> FullModel:
    """Derive the full nonlinear model by Lagrange-d'Alembert (see module docstring).

    ``L`` (axle-to-CoM distance) is an input so the knees can change it; the caller passes
    ``com_height`` for the nominal leg length. ``friction``/``rotor`` switch the plant-only
    effects off (for the comparison with the reduced model and the energy test). ``radii``
    (left, right) gives the two wheels different radii (the real robot's, in the plant):
    ``v = (R_L phi_L' + R_R phi_R') / 2``, ``psi' = (R_R phi_R' - R_L phi_L') / (2 b)``."""
    R = robot["wheel_radius"]
    R_L, R_R = radii if radii is not None else (R, R)
    b = robot["half_track"]
    lg = _lagrangian(robot, friction, rotor)
    q, qd = lg.q, lg.qd
    psi = q[2]
    nu = ca.SX.sym("nu", 3)

    # Non-holonomic kinematics qdot = S(q) nu.
    v_fwd = (R_L * nu[0] + R_R * nu[1]) / 2
    S_nu = ca.vertcat(
        v_fwd * ca.cos(psi), v_fwd * ca.sin(psi), (R_R * nu[1] - R_L * nu[0]) / (2 * b), nu[2],
        nu[0], nu[1]
    )
    S = ca.jacobian(S_nu, nu)

    # qdd = S nu' + (dS nu/dq) qd: S^T (H qdd + bias - Q) = 0 solved for nu'.
    qd_nu = S_nu
    H_n = ca.substitute(lg.H, qd, qd_nu)
    bias_n = ca.substitute(lg.bias, qd, qd_nu)
    Q_n = ca.substitute(lg.Q, qd, qd_nu)
    Sdot_nu = ca.jtimes(S_nu, q, qd_nu)  # (d(S nu)/dq) qdot at fixed nu
    Mr = ca.mtimes([S.T, H_n, S])
    rhs = -ca.mtimes(S.T, ca.mtimes(H_n, Sdot_nu) + bias_n - Q_n)
    nu_dot = ca.solve(Mr, rhs)
    energy = ca.substitute(lg.energy, qd, qd_nu)
    tau, push, L = lg.tau, lg.push, lg.L

    # The robot's values may be CasADi symbols (the emulator's run-time plant parameters,
    # hil/plant/runtime.py): they stay free here and are bound by the caller's functions.
    free = {"allow_free": True}
    return FullModel(
        nu_dot=ca.Function("nu_dot", [q, nu, tau, push, L], [nu_dot],
                           ["q", "nu", "tau", "push", "L"], ["nu_dot"], free),
        qdot=ca.Function("qdot", [q, nu], [S_nu], ["q", "nu"], ["qdot"], free),
        energy=ca.Function("energy", [q, nu, L], [energy], ["q", "nu", "L"], ["E"], free),
    )


@dataclass(frozen=True)
class FreeModel:
    """Symbolic dynamics with free wheels (no rolling constraint): all six velocities are
    states and the ground acts through contact forces given as an input.

    ``f_contact`` = (F_long_L, F_lat_L, F_long_R, F_lat_R), N, the ground's force on each
    wheel at its contact point along the heading and along the axle (left positive);
    ``slip(q, qd)`` is the velocity of each wheel's material contact point in the same
    components, so the contact's generalised force is ``J_s^T f_contact`` with
    ``J_s = d slip / d qd`` (its power is ``slip . f_contact``)."""

    qdd: ca.Function  # (q[6], qd[6], tau[2], push[1], L[1], f_contact[4]) -> qdd[6]
    slip: ca.Function  # (q[6], qd[6]) -> slip[4]
    energy: ca.Function  # (q[6], qd[6], L[1]) -> T + V


def free_dynamics(
    robot: Robot, *, friction: bool = True, rotor: bool = True,
    radii: tuple[float, float] | None = None,
) -> FreeModel:
    """Lagrange's equations on the free coordinates ``q = (x, y, psi, theta, phi_L, phi_R)``
    (module docstring's T, V, Q), ``H(q) qdd = Q + J_s^T f_contact - bias``, for a plant whose
    tyres may slip. The slip velocities (contact point of wheel i, radius R_i)::

        v_f = x' cos psi + y' sin psi,   v_l = -x' sin psi + y' cos psi
        s_long_L = v_f - b psi' - R_L phi_L',  s_long_R = v_f + b psi' - R_R phi_R'
        s_lat_L = s_lat_R = v_l

    With the contact forces that hold all four at zero this is ``full_dynamics``.
    The Lagrangian does not depend on (x, y, psi) except through the heading rotation, so
    ``H(q) = P H|psi=0 P^T`` with ``P = diag(Rot(psi), 1, 1, 1, 1)``: the 6x6 solve is done on
    the sparser heading-frame matrix."""
    R = robot["wheel_radius"]
    R_L, R_R = radii if radii is not None else (R, R)
    b = robot["half_track"]
    lg = _lagrangian(robot, friction, rotor)
    q, qd = lg.q, lg.qd
    psi = q[2]
    c, s = ca.cos(psi), ca.sin(psi)
    xd, yd, psid, _thd, phLd, phRd = (qd[i] for i in range(6))
    v_f, v_l = xd * c + yd * s, -xd * s + yd * c
    slip = ca.vertcat(v_f - b * psid - R_L * phLd, v_l, v_f + b * psid - R_R * phRd, v_l)
    f_c = ca.SX.sym("f_contact", 4)
    rhs = lg.Q + ca.mtimes(ca.jacobian(slip, qd).T, f_c) - lg.bias
    H0 = ca.substitute(lg.H, psi, 0)
    P = ca.SX.eye(6)
    P[0, 0], P[0, 1], P[1, 0], P[1, 1] = c, -s, s, c
    qdd = ca.mtimes(P, ca.solve(H0, ca.mtimes(P.T, rhs)))
    tau, push, L = lg.tau, lg.push, lg.L
    free = {"allow_free": True}   # run-time plant parameters: see full_dynamics
    return FreeModel(
        qdd=ca.Function("qdd", [q, qd, tau, push, L, f_c], [qdd],
                        ["q", "qd", "tau", "push", "L", "f_contact"], ["qdd"], free),
        slip=ca.Function("slip", [q, qd], [slip], ["q", "qd"], ["slip"], free),
        energy=ca.Function("energy", [q, qd, L], [lg.energy], ["q", "qd", "L"], ["E"], free),
    )
