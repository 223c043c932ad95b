"""Wheels and ground (plant only): the real robot's wheel radii, left and right; the ground
under each wheel (a ``step_height`` ramp met after ``step_distance`` of that wheel's travel,
rising over ``step_ramp`` with a cosine profile), which rolls the body; and the tyres'
friction on the floor, through which every horizontal force reaches the robot.

Tyre contact (``codegen.model.free_dynamics`` takes the forces as an input)
---------------------------------------------------------------------------
Slip velocity of wheel i's contact point, ``s_i = (s_long, s_lat)``: longitudinal = wheel
centre velocity along the heading minus ``R_i phi_i'``, lateral = velocity along the axle.
Each tyre is a brush: the tread's bristles in the contact patch deflect by ``z_i`` (a
state, m, both components) as the patch slips, relax as the tread rolls through the patch,
and slide at Coulomb's limit. The LuGre tyre model (Canudas de Wit & Tsiotras, "Dynamic
tire friction models for vehicle traction control", CDC 1999: its lumped form, eq. 8 there)
with an isotropic bristle, one friction circle for both directions (``a`` limited, see
Integration)::

    z_i' = s_i - a_i z_i,     a_i = sigma0 |s_i| / mu + R_i |phi_i'| / l
    F_i  = -N_i (sigma0 z_i + sigma1 z_i'),     sigma0 = C / l,    |F_i| <= mu N_i

``mu`` = ``ground_mu``, ``C`` = ``ground_slip_stiffness``, ``l`` =
``ground_relaxation_length``, ``sigma1`` = ``ground_tyre_damping``. What it gives:

- rolling at speed v with a small slip, steady state: ``F = N C s / v``, i.e. C units of
  force per unit of load per unit slip ratio (Pacejka's normalised slip stiffness
  ``C_Fkappa / F_z``). Rubber: ~15 (the brush model's ``C = 2 c_p a^2 / F_z``; passenger
  tyres measure 15-20, Pacejka, Tire and Vehicle Dynamics, 3rd ed., ch. 1 and 3; issue 16's
  figure: 3.7 x the old 208 N/(m/s) at the robot's 0.25 m/s on 13 N, 779 N/(m/s) =
  15 x 13 / 0.25). The isotropic brush has the same cornering stiffness (C_Falpha = C_Fkappa),
  so a side force F on a rolling wheel needs a slip angle F / (C N): the wheel creeps
  sideways at v F / (C N), in proportion to its rolling speed, as real tyres do;
- at rest (no rolling) and below the limit the bristles hold: a force |F| < mu N leaves
  ``z = F / (sigma0 N)`` and no slip at all (stiction); at the limit they slide,
  ``|F| -> mu N`` (kinetic = static coefficient: rubber on a dry floor shows little
  difference; one ``ground_mu`` for both);
- ``l``, the relaxation length (the rolled distance over which the force settles after a
  change of slip), sets the patch's tangential stiffness ``sigma0 N``. For the brush with a
  stiff carcass it is about the contact patch's half-length (Pacejka, ch. 7): Hertz for a
  cylinder on a flat, 13 N on the 0.1 m radius, a 20 mm wide rubber tread (E ~ 5 MPa,
  E* = E / (1 - 0.5^2)): ``sqrt(4 F R / (pi w E*))`` = 3.5 mm, taken as 5 mm (an estimate:
  no datasheet gives it for this wheel). ``sigma1`` damps the wheel's tangential mode on
  that stiffness (rubber's hysteresis, assumed: damping ratio ~0.25 on the nominal wheel,
  ``2 zeta sqrt(sigma0 m_eff / N)`` with m_eff = I_wa / R^2).

Integration: ``a`` reaches sigma0 |s| / mu ~ 1e5 /s for a wheel spinning on ice, far
beyond an explicit step, yet there the bristles just sit at their steady state ``s / a``.
So the rate at which they approach it is limited smoothly,
``z' = phi(a) (s - a z)``, ``phi = tanh(a / a_max) / (a / a_max)`` with ``a_max`` =
``BRISTLE_RATE_MAX`` = 1000 /s: the steady state (every figure above) is unchanged and
below ~a_max the law is LuGre's; above it a sliding wheel's force settles within 1 ms
instead of microseconds. The model is then non-stiff up to its tyre mode (a rim on its
bristle spring): the plant's one RK4 step integrates it, the same CasADi plant_step in
`balbot sim` and the emulator's generated C. ``validate_overrides`` keeps the stiffest
mode (all the weight on one wheel, ``tyre_mode``) and ``a_max`` inside the step
(``CONTACT_OMEGA_STEP_MAX``).

Normal loads: the weight of body and wheels plus the velocity-dependent inertial terms,
    N_L + N_R = (M_b + 2 M_w) g - M_b L cos(th) th'^2           (CoM's vertical accel.)
    b (N_R - N_L) = (M_b (R + L cos th) + 2 M_w R) a_lat         (roll moment balance)
    a_lat ~ psi' (v_f + 2 L cos(th) th')                        (CoM's centripetal accel.)
The acceleration-dependent parts (``M_b L sin(th) th''`` vertically, ``v_l'`` and
``L sin(th) psi''`` laterally) would make the loads depend on the accelerations they
produce; at this robot's |th| < 0.1 rad they are below 1 % of the weight and are left out.
A wheel that would need a negative load carries none.
"""

from __future__ import annotations

import math

import casadi as ca
from balbot.codegen.robot import Robot

__all__ = ["wheel_radii", "ground_height", "derived_defaults", "normal_loads", "contact_forces",
           "bristle_rates", "tyre_mode", "BRISTLES", "BRISTLE_RATE_MAX"]

WHEELS = ("wheel_radius_left", "wheel_radius_right")
# the bristle deflection states (m), in f_contact's order
BRISTLES = ("tyre_lon_l", "tyre_lat_l", "tyre_lon_r", "tyre_lat_r")
# |.| smoothed to be differentiable at 0 (the linearisation) and exactly 0 there (stiction):
# sqrt(v^2 + eps^2) - eps, eps in m/s
_EPS = 1e-4
# The bristles' relaxation rate a, 1/s, limited smoothly to about this (module docstring):
# a wheel sliding fast settles onto its sliding force within 1 ms rather than within 1e-5 s;
# the steady force (z at s / a) is exact at any slip.
BRISTLE_RATE_MAX = 1000.0


def derived_defaults(robot: Robot) -> dict[str, float]:
    """The run's wheel radii as values: ``wheel_radius_left/right`` when given for this run,
    else the description's ``wheel_radius`` (so overriding wheel_radius alone scales both).
    Applied to the float robot before the plant is built or its run-time vector is filled
    (a symbolic robot cannot tell an override from a default)."""
    R = robot["wheel_radius"]
    return {n: robot.overrides.get(n, R) for n in WHEELS}


def wheel_radii(robot: Robot) -> tuple[float, float]:
    """(left, right), on a robot whose derived defaults are applied (floats or symbols)."""
    return (robot[WHEELS[0]], robot[WHEELS[1]])


def ground_height(robot: Robot, travel, on):
    H, s0, ramp = robot["step_height"], robot["step_distance"], robot["step_ramp"]
    r = ca.fmin(ca.fmax((travel - s0) / ramp, 0), 1)
    return on * H * 0.5 * (1 - ca.cos(math.pi * r))


def normal_loads(robot: Robot, pitch, pitch_rate, v_fwd, yaw_rate, L, R):
    """(N_L, N_R) in N: the weight and the load transfer of the module docstring; ``L`` the
    axle-to-CoM distance (the knees move it), ``R`` the axle height."""
    Mb, Mw, g, b = robot["body_mass"], robot["wheel_mass"], robot["gravity"], robot["half_track"]
    total = (Mb + 2 * Mw) * g - Mb * L * ca.cos(pitch) * pitch_rate**2
    a_lat = yaw_rate * (v_fwd + 2 * L * ca.cos(pitch) * pitch_rate)
    shift = (Mb * (R + L * ca.cos(pitch)) + 2 * Mw * R) * a_lat / (2 * b)
    return ca.fmax(total / 2 - shift, 0), ca.fmax(total / 2 + shift, 0)


def _speed(v):
    return ca.sqrt(v**2 + _EPS**2) - _EPS


def patch_mu(robot: Robot, x_contact):
    """The friction coefficient under a contact at world x ``x_contact``: ground_mu, and
    ground_patch_mu on the strip of floor x in [ground_patch_x, + ground_patch_length]
    (edges smoothed over 1 cm; length 0: no patch, exactly ground_mu)."""
    x0, n, e = robot["ground_patch_x"], robot["ground_patch_length"], 0.01
    on = 0.5 * (ca.tanh((x_contact - x0) / e) - ca.tanh((x_contact - x0 - n) / e))
    return robot["ground_mu"] + (robot["ground_patch_mu"] - robot["ground_mu"]) * on


def _relax_rates(robot: Robot, slip, roll, mu=None):
    """(a_L, a_R) of the module docstring: ``roll`` the rims' speeds (R_i phi_i'); ``mu``
    per wheel (default ground_mu for both)."""
    mu = mu or (robot["ground_mu"],) * 2
    C, ell = robot["ground_slip_stiffness"], robot["ground_relaxation_length"]
    sigma0 = C / ell
    # |slip| smoothed as _speed does, without an inner sqrt (its gradient is 0/0 at rest,
    # which the stability analysis linearises about)
    return [sigma0 * (ca.sqrt(slip[2 * i]**2 + slip[2 * i + 1]**2 + _EPS**2) - _EPS) / mu[i]
            + _speed(roll[i]) / ell for i in range(2)]


def bristle_rates(robot: Robot, slip, bristles, roll, mu=None):
    """z' of the four bristle deflections (f_contact's order): ``phi(a) (s - a z)``, the
    docstring's law with its relaxation rate limited to ``BRISTLE_RATE_MAX``."""
    a = _relax_rates(robot, slip, roll, mu)
    out = []
    for i in range(2):
        r = a[i] / BRISTLE_RATE_MAX
        rs = ca.fmax(r, 1e-6)   # both branches are evaluated: keep 0/0 out of the other
        phi = ca.if_else(r < 1e-3, 1 - r**2 / 3, ca.tanh(rs) / rs)
        out += [phi * (slip[k] - a[i] * bristles[k]) for k in (2 * i, 2 * i + 1)]
    return ca.vertcat(*out)


def contact_forces(robot: Robot, slip, loads, bristles, roll, mu=None):
    """``f_contact`` (F_long_L, F_lat_L, F_long_R, F_lat_R) of free_dynamics from the slip
    velocities (same order), the normal loads (N_L, N_R), the bristle deflections z (same
    order as slip) and the rims' rolling speeds (R_L phi_L', R_R phi_R'): the brush of the
    module docstring, ``F = -N (sigma0 z + sigma1 z')``, |F| <= mu N (``mu`` per wheel,
    default ground_mu)."""
    C, ell, s1 = (robot["ground_slip_stiffness"], robot["ground_relaxation_length"],
                  robot["ground_tyre_damping"])
    mu = mu or (robot["ground_mu"],) * 2
    zdot = bristle_rates(robot, slip, bristles, roll, mu)
    out = []
    for i in range(2):
        f = [-loads[i] * (C / ell * bristles[k] + s1 * zdot[k]) for k in (2 * i, 2 * i + 1)]
        # the damping can ask for more than the floor gives while the bristles build up
        # (the LuGre model's known overshoot): the force stays on the friction circle
        lim = mu[i] * loads[i]
        # (+1e-18 N^2: the norm's gradient stays finite at zero force)
        scale = lim / ca.fmax(ca.sqrt(f[0]**2 + f[1]**2 + 1e-18), lim + 1e-12)
        out += [f[0] * scale, f[1] * scale]
    return ca.vertcat(*out)


def tyre_mode(robot: Robot) -> tuple[float, float]:
    """(omega, viscous rate) of the stiffest tyre mode this robot can have, 1/s: a wheel's
    rim on its bristle spring with all the weight on it, ``sqrt(sigma0 N m_eff^-1)`` and
    ``sigma1 N / m_eff``, ``m_eff^-1 = R^2 / I_wa + 1 / M`` (the wheel alone: the rotor sits
    behind the gear's play). For validate_overrides (floats)."""
    M = robot["body_mass"] + 2 * robot["wheel_mass"]
    N = M * robot["gravity"]
    R = max(robot[w] for w in WHEELS)
    inv_m = R**2 / robot["wheel_iaxle"] + 1 / M
    sigma0 = robot["ground_slip_stiffness"] / robot["ground_relaxation_length"]
    return math.sqrt(sigma0 * N * inv_m), robot["ground_tyre_damping"] * N * inv_m
