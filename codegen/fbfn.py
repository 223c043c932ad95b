"""FBFN adaptive compensation on top of the sliding-mode laws (the paper's Section IV names a
fuzzy basis function network but prints no law; this is ours, in the usual form of adaptive
fuzzy sliding-mode control of wheeled inverted pendulums).

Sliding subsystems with a lumped uncertainty
--------------------------------------------
Balance/speed (eq. 28-33, ``controllers._balance_smc``): on the real robot

    S1' = r1 (f21 + g21 C + K_a w_a) + r2 (f22 + g22 C - v_ref' + K_i e_v) + D1(x, t)

where D1 collects everything the nominal reduced model misses: a payload (mass, CoM height,
inertia change A43, A23, B4, B2), a ground slope (gravity along the ground: v' and alpha''
gain constant terms), friction, a CoM moved by the knees, the servo's imperfect
torque emulation. Yaw (eq. 23-27): ``S_eta' = B6 C_y - w_ref' + D2(x, t)``.

Network
-------
Gaussian memberships, three per input, at fixed centres ``-c, 0, +c`` with width ``s``
([fbfn] of robot.toml): balance over (pitch, v), nine rules; yaw over the yaw rate, three
rules. The normalised firing strengths

    xi_ij = mu_i(pitch) nu_j(v) / (sum_i mu_i sum_j nu_j)   (separable: two divisions)

are positive and sum to 1. Each subsystem's estimate is ``D_hat = W^T xi``.
The Gaussian is evaluated as exp(-u) = (e^(-u/16))^16 with a fourth-order Taylor
polynomial for e^(-t), t = u/16 <= 0.5 (u clamped at 8: the membership floors at 3e-4 so
the normalisation never divides by zero): within 0.7 % of exp at u = 8 and 1e-7 at u = 1,
with no libm call in control_step (the same graph runs in CasADi and in the C).

Control
-------
The estimate replaces the fraction ``1 - kappa`` (``fbfn_switch_keep`` = kappa) of the
switching action: with g = r1 B4 + r2 B2,

    C_theta = C_theta,SMC + ((1 - kappa) K_s1 sat(S1/phi) - D1_hat) / g
    C_y     = C_y,SMC     + ((1 - kappa) K_eta1 sat(S_eta/phi_eta) - D2_hat) / B6

so that S1' = -kappa K_s1 sat(S1/phi) - K_s2 S1 + (D1 - D1_hat), likewise for S_eta.

Adaptation and the Lyapunov argument
------------------------------------
Assume (A1) on the compact region the robot works in (|pitch| < fbfn_tilt_max_deg, wheels
unsaturated) D1 = W*^T xi + eps with |W*_i| <= W_max (fbfn_w_max_*) and |eps| <= eps_bar
(universal approximation of the FBFN, W* the best weights); (A2) W* constant or slowly
varying (a payload is a step: a new W*, after which the argument restarts); (A3) the rest of
the SMC design holds (g bounded away from 0: r2/r1 < -B4/B2, the firmware enforces it).
With W~ = W* - W_hat and V = S1^2 / 2 + W~^T W~ / (2 gamma):

    V' = S1 (-kappa K_s1 sat(S1/phi) - K_s2 S1 + W~^T xi + eps) - W~^T W_hat' / gamma.

The law W_hat' = gamma S1 xi cancels the W~ term, leaving
V' = -K_s2 S1^2 - kappa K_s1 S1 sat(S1/phi) + S1 eps <= -K_s2 S1^2 + |S1| (eps_bar -
kappa K_s1) outside the boundary layer: S1 reaches the layer if kappa K_s1 >= eps_bar (the
switching gain need only cover the approximation residual, not the whole uncertainty:
why part of it can go) and, inside, |S1| <= eps_bar / K_s2 ultimately.
Bounded weights: (i) projection, each W_hat_i clamped to [-W_max, W_max] after the update;
as |W*_i| <= W_max the clamp only moves W_hat toward W*, so it adds W~^T (W_hat - W_proj) /
gamma <= 0 to V' (it cannot break the argument); (ii) a small leakage (sigma-modification)
W_hat' = gamma S1 xi - sigma W_hat, which adds -sigma W~^T W_hat / gamma <=
-sigma |W~|^2 / (2 gamma) + sigma |W*|^2 / (2 gamma): uniform ultimate boundedness even
without persistent excitation (no drift on noise), at the price of a bias of order
sigma |W*| / (gamma |xi|^2) that the speed integral absorbs. The same for the yaw weights
with S_eta. Discretely (period T): W+ = clamp(W + T (gamma S xi - sigma W), -W_max, W_max).

Adaptation is frozen (W held, still applied) when the argument's region is left: |pitch| >=
fbfn_tilt_max_deg, a wheel command at its velocity limit (the applied C is not the law's, so
S would learn the saturation), and whenever the FBFN controller is not the one balancing or
the robot is not driving (reset: the weights restart from 0, like the speed integral, on
every arming).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from balbot.codegen.model import ReducedModel
from balbot.codegen.robot import Robot

__all__ = ["build_fbfn", "N_BAL", "N_YAW", "WEIGHTS", "exp_neg"]

N_BAL = 9  # 3 pitch x 3 speed rules
N_YAW = 3
#: the weights' names in the firmware state (controllers.STATE)
WEIGHTS = [f"fbfn_wb{i}" for i in range(N_BAL)] + [f"fbfn_wy{i}" for i in range(N_YAW)]


def exp_neg(u: ca.SX) -> ca.SX:
    """exp(-u) for u >= 0 (u clamped to [0, 8]) without libm: (Taylor4(e^(-u/16)))^16."""
    t = ca.fmin(ca.fmax(u, 0.0), 8.0) * (1.0 / 16.0)
    p = 1.0 - t * (1.0 - t * (0.5 - t * (1.0 / 6.0 - t * (1.0 / 24.0))))
    for _ in range(4):
        p = p * p
    return p


def _strengths(x: ca.SX, span: float, width: float) -> list[ca.SX]:
    """Normalised Gaussian memberships at -span, 0, +span."""
    mu = [exp_neg(((x - c) * (1.0 / width)) ** 2) for c in (-span, 0.0, span)]
    inv = 1.0 / (mu[0] + mu[1] + mu[2])
    return [m * inv for m in mu]


def build_fbfn(robot: Robot, m: ReducedModel, T: float, vel_limit: float) -> ca.Function:
    """fbfn: the estimates' control corrections and the weights' update (module docstring).

    Inputs: x = (pitch, v, yaw_rate), s = (S1, S_eta), w = the weights (WEIGHTS order),
    enable (1: FBFN balancing this period), wheel = the last wheel velocity commands (rad/s,
    relative), gains = [gains.fbfn], smc = (r1, r2, k_s1, phi_s1, k_eta1, phi_eta).
    Outputs: dc = (dC_theta, dC_y), w_next, w_norm (the largest |weight|)."""
    sym = ca.SX.sym
    x, s, w, enable, wheel = sym("x", 3), sym("s", 2), sym("w", len(WEIGHTS)), sym(
        "enable"), sym("wheel", 2)
    g, smc = sym("gains", 7), sym("smc", 6)
    gam_b, gam_y, wmax_b, wmax_y, leak, keep, tilt_deg = (g[i] for i in range(7))
    r1, r2, ks1, phi1, ke1, phie = (smc[i] for i in range(6))
    xi_p = _strengths(x[0], robot["fbfn_pitch_span"], robot["fbfn_pitch_width"])
    xi_v = _strengths(x[1], robot["fbfn_speed_span"], robot["fbfn_speed_width"])
    xi_b = [a * b for a in xi_p for b in xi_v]
    xi_y = _strengths(x[2], robot["fbfn_yaw_span"], robot["fbfn_yaw_width"])
    wb, wy = [w[i] for i in range(N_BAL)], [w[N_BAL + i] for i in range(N_YAW)]
    d_b = sum((wi * xi for wi, xi in zip(wb, xi_b, strict=True)), ca.SX(0))
    d_y = sum((wi * xi for wi, xi in zip(wy, xi_y, strict=True)), ca.SX(0))
    sat_b = ca.fmin(ca.fmax(s[0] / phi1, -1.0), 1.0)
    sat_y = ca.fmin(ca.fmax(s[1] / phie, -1.0), 1.0)
    den = r1 * m.B4 + r2 * m.B2
    dc = ca.vertcat(((1.0 - keep) * ks1 * sat_b - d_b) / den,
                    ((1.0 - keep) * ke1 * sat_y - d_y) / m.B6)
    active = ca.logic_and(
        ca.logic_and(enable > 0.5, ca.fabs(x[0]) < tilt_deg * (np.pi / 180.0)),
        ca.fmax(ca.fabs(wheel[0]), ca.fabs(wheel[1])) < 0.98 * vel_limit)
    nxt = []
    rows = ([(a, b, gam_b, wmax_b, s[0]) for a, b in zip(wb, xi_b, strict=True)]
            + [(a, b, gam_y, wmax_y, s[1]) for a, b in zip(wy, xi_y, strict=True)])
    for wi, xi, gam, lim, si in rows:
        upd = ca.fmin(ca.fmax(wi + T * (gam * si * xi - leak * wi), -lim), lim)
        nxt.append(ca.if_else(active, upd, wi))
    norm = ca.fabs(w[0])
    for i in range(1, len(WEIGHTS)):
        norm = ca.fmax(norm, ca.fabs(w[i]))
    return ca.Function("fbfn", [x, s, w, enable, wheel, g, smc],
                       [dc, ca.vertcat(*nxt), norm],
                       ["x", "s", "w", "enable", "wheel", "gains", "smc"],
                       ["dc", "w_next", "w_norm"])
