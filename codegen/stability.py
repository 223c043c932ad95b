"""Closed-loop stability of the sampled system: the real plant (hil.plant_model, RK4 at the
plant rate), the actuation latency, and the firmware's ``control_step``, linearised at upright
equilibrium. Spectral radius < 1 means the loop is locally stable; its margin says how much.

Used by the tests and by `make bench` to check gains instead of tuning them by hand.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from codegen import controllers as ctl
from codegen.robot import Robot, load

__all__ = ["closed_loop_map", "spectral_radius"]


def closed_loop_map(nominal: Robot, plant_robot: Robot | None = None,
                    params: dict[str, float] | None = None,
                    mur: tuple[float, float] = (0.0, 0.0)) -> tuple[ca.Function, int]:
    """One control period as a map ``xi -> xi+`` with ``xi = (plant x, controller state,
    goal in flight, previous ticks)``. Tracking mode with the reference riding on the robot
    (zero error) at velocities ``mur``."""
    from hil.plant_model import NX, build_plant

    plant_robot = plant_robot or nominal
    blocks = ctl.build_blocks(nominal, quantize=False)
    plant = build_plant(plant_robot, quantize=False)
    step, pstep, sens = blocks["control_step"], plant["plant_step"], plant["sensors"]
    names = [p.name for p in nominal.tunables()]
    par = ctl.default_params(nominal)
    for k, v in (params or {}).items():
        par[names.index(k)] = v
    T = 1.0 / nominal["control_rate_hz"]
    sub = int(round(T * plant_robot["plant_rate_hz"]))
    lat = int(round(plant_robot["actuation_latency"] * plant_robot["plant_rate_hz"]))
    if lat > sub:
        raise ValueError("latency longer than one control period is not modelled here")
    ns = len(ctl.STATE)
    xi = ca.SX.sym("xi", NX + ns + 4 + 2)
    x, st, u_old, tick_prev = xi[:NX], xi[NX:NX + ns], xi[NX + ns:NX + ns + 4], xi[NX + ns + 4:]
    d = ca.DM([0, 0, 0, 1, 1])
    imu, wv, wt, kt = sens(x, u_old, d, ca.DM.zeros(5))
    ref = ca.vertcat(st[0], st[1], st[2], mur[0], mur[1], 0)  # reference = robot pose
    goal, st_n, _ = step(ca.vertcat(imu, wv, wt - tick_prev, kt), st, ref,
                         ca.DM([1, 0, 0, 0, 0]), par)
    for i in range(sub):
        x = pstep(x, u_old if i < lat else goal, d)
    xi_next = ca.vertcat(x, st_n, goal, wt)
    return ca.Function("closed_loop", [xi], [xi_next]), xi.numel()


def equilibrium(nominal: Robot) -> np.ndarray:
    from hil.plant_model import NX, initial_state

    ns = len(ctl.STATE)
    xi = np.zeros(NX + ns + 4 + 2)
    xi[:NX] = initial_state(nominal)
    xi[NX + ns + 2:NX + ns + 4] = nominal["knee_zero_ticks"]
    return xi


def spectral_radius(nominal: Robot | None = None, plant_robot: Robot | None = None,
                    params: dict[str, float] | None = None) -> float:
    """Largest |eigenvalue| of the linearised closed loop at rest (excluding the pure
    integrators of position and heading, which have no restoring force by design: the
    reference rides on the robot here)."""
    nominal = nominal or load()
    F, n = closed_loop_map(nominal, plant_robot, params)
    xi = ca.SX.sym("xi", n)
    J = ca.Function("J", [xi], [ca.jacobian(F(xi), xi)])
    A = np.array(J(equilibrium(nominal)))
    ev = np.linalg.eigvals(A)
    # unit eigenvalues from x, y, yaw, absolute wheel angles and odometry pose
    ev = sorted(ev, key=lambda e: -abs(e))
    nontrivial = [e for e in ev if abs(e - 1) > 1e-6]
    return float(abs(nontrivial[0])) if nontrivial else 0.0
