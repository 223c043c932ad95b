"""The FBFN block (codegen/fbfn.py) against hand values and against the Lyapunov argument of
its docstring, run on the sliding variable's own error dynamics (not the block's formula)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from balbot.codegen import robot as robot_description
from balbot.codegen.controllers import build_blocks
from balbot.codegen.fbfn import N_BAL, N_YAW, exp_neg
from balbot.codegen.model import reduced_model

T = 1 / 200
# [gains.fbfn] defaults: gamma_bal, gamma_yaw, w_max_bal, w_max_yaw, leak, keep, tilt_deg
GAINS = [40.0, 10.0, 6.0, 4.0, 0.02, 0.3, 15.0]
SMC = [1.0, 1.5, 0.5, 0.5, 0.5, 0.5]  # r1, r2, k_s1, phi_s1, k_eta1, phi_eta (robot.toml)
VEL_LIMIT = 200 * 0.229 * 2 * math.pi / 60  # velocity_limit_units x the XM430 unit, rad/s


@pytest.fixture(scope="module")
def robot():
    return robot_description.load()


@pytest.fixture(scope="module")
def fbfn(robot):
    return build_blocks(robot)["fbfn"]


def run(f, x=(0.0, 0.0, 0.0), s=(0.0, 0.0), w=None, enable=1.0, wheel=(0.0, 0.0),
        gains=None):
    w = np.zeros(N_BAL + N_YAW) if w is None else np.asarray(w, float)
    dc, wn, norm = f(list(x), list(s), w, enable, list(wheel), gains or GAINS, SMC)
    return np.array(dc).ravel(), np.array(wn).ravel(), float(norm)


def test_exp_without_libm_is_within_a_percent_of_exp() -> None:
    import casadi as ca
    u = ca.SX.sym("u")
    f = ca.Function("e", [u], [exp_neg(u)])
    for v in (0.0, 0.1, 0.5, 1.0, 2.0, 4.0, 8.0):
        assert float(f(v)) == pytest.approx(math.exp(-v), rel=0.007), v
    assert float(f(50.0)) == pytest.approx(math.exp(-8.0), rel=0.007)  # floored: no 0/0


def test_equal_weights_estimate_that_value_everywhere(robot, fbfn) -> None:
    """Normalised strengths sum to 1: W_i = c for all i gives D_hat = c at any state, so
    dC_theta = -c / (r1 B4 + r2 B2) and dC_y = -c / B6 with S = 0 (no switching part)."""
    m = reduced_model(robot)
    den = SMC[0] * m.B4 + SMC[1] * m.B2
    for x in ((0.0, 0.0, 0.0), (0.2, -0.4, 2.0), (-0.05, 0.3, -0.7)):
        dc, _, norm = run(fbfn, x=x, w=[1.7] * N_BAL + [-0.9] * N_YAW)
        assert dc[0] == pytest.approx(-1.7 / den, rel=1e-9)
        assert dc[1] == pytest.approx(0.9 / m.B6, rel=1e-9)
        assert norm == pytest.approx(1.7)


def test_the_estimate_takes_over_the_dropped_share_of_the_switching(robot, fbfn) -> None:
    """Zero weights, S1 beyond the layer: dC = (1 - keep) k_s1 / g (sat = 1)."""
    m = reduced_model(robot)
    den = SMC[0] * m.B4 + SMC[1] * m.B2
    dc, _, _ = run(fbfn, s=(2.0, -3.0))
    assert dc[0] == pytest.approx(0.7 * 0.5 / den, rel=1e-9)
    assert dc[1] == pytest.approx(-0.7 * 0.5 / m.B6, rel=1e-9)


def test_one_step_of_adaptation_moves_the_weights_with_the_sliding_variable(fbfn) -> None:
    """W+ - W = T gamma S xi (leak aside, W = 0): positive S1 raises every balance weight,
    most the rule at the state (pitch 0, v 0: the middle one), and their sum is T gamma S1
    (strengths sum to 1); the yaw weights likewise with S_eta."""
    _, wn, _ = run(fbfn, s=(0.1, -0.2))
    wb, wy = wn[:N_BAL], wn[N_BAL:]
    assert (wb > 0).all() and (wy < 0).all()
    assert wb.sum() == pytest.approx(T * 40.0 * 0.1, rel=1e-9)
    assert wy.sum() == pytest.approx(T * 10.0 * -0.2, rel=1e-9)
    assert int(np.argmax(wb)) == 4 and int(np.argmin(wy)) == 1


@pytest.mark.parametrize("why,kw", [
    ("not balancing", {"enable": 0.0}),
    ("tilted", {"x": (math.radians(16), 0.0, 0.0)}),
    ("wheel saturated", {"wheel": (0.99 * VEL_LIMIT, 0.0)}),
    ("other wheel saturated", {"wheel": (0.0, -0.99 * VEL_LIMIT)}),
])
def test_adaptation_is_frozen_outside_its_region(fbfn, why, kw) -> None:
    w = np.linspace(-1, 1, N_BAL + N_YAW)
    _, wn, _ = run(fbfn, s=(0.5, 0.5), w=w, **kw)
    assert np.array_equal(wn, w), why
    _, wn, _ = run(fbfn, s=(0.5, 0.5), w=w)  # the same inside the region: moves
    assert not np.allclose(wn, w)


def test_projection_keeps_the_weights_within_their_bounds(fbfn) -> None:
    w = np.array([5.999] * N_BAL + [-3.999] * N_YAW)
    _, wn, _ = run(fbfn, s=(5.0, -5.0), w=w)
    assert wn[:N_BAL].max() <= 6.0 + 1e-12 and wn[N_BAL:].min() >= -4.0 - 1e-12
    assert wn[:N_BAL].max() == pytest.approx(6.0)


def test_the_leak_pulls_unexcited_weights_toward_zero(fbfn) -> None:
    """S = 0: W+ = W (1 - T sigma)."""
    w = np.linspace(-2, 2, N_BAL + N_YAW)
    _, wn, _ = run(fbfn, w=w)
    assert wn == pytest.approx(w * (1 - T * 0.02), rel=1e-12)


def error_dynamics(fbfn, robot, delta: float, gains=None, seconds: float = 20.0):
    """The docstring's closed loop on S1 alone: S1' = -keep k_s1 sat(S1/phi) - k_s2 S1 +
    (Delta - D_hat), Euler at T, D_hat = g dC + (1 - keep) k_s1 sat (what the block adds
    to the control, in units of S1'), state still (pitch 0, v 0)."""
    m = reduced_model(robot)
    den = SMC[0] * m.B4 + SMC[1] * m.B2
    k_s1, phi, k_s2, keep = 0.5, 0.5, 10.0, 0.3
    s, w = 0.0, np.zeros(N_BAL + N_YAW)
    worst = 0.0
    for _ in range(int(seconds / T)):
        dc, w, _ = run(fbfn, s=(s, 0.0), w=w, gains=gains)
        sat = max(-1.0, min(1.0, s / phi))
        # applied: the SMC's own -(k_s1 sat + k_s2 S1) plus the block's correction
        s_dot = -k_s1 * sat - k_s2 * s + den * dc[0] + delta
        s += T * s_dot
        worst = max(worst, abs(w).max())
    d_hat = (1 - keep) * k_s1 * max(-1.0, min(1.0, s / phi)) - den * dc[0]
    return s, d_hat, worst


def test_adaptation_learns_a_constant_uncertainty_and_the_surface_is_reached(fbfn, robot) -> None:
    """Delta = 3 (units of S1', inside W_max = 6): without FBFN the surface settles where
    k_s1 sat + k_s2 S1 = 3, S1 = 0.27; with it D_hat -> Delta and S1 -> 0, but for the
    leak's bias: at rest gamma S1 xi_i = sigma W_i, so D_hat = (gamma / sigma) |xi|^2 S1 and
    Delta - D_hat = k_s2 S1 (k_s1 keep / phi aside); with |xi|^2 >= 1/9 (nine strengths
    summing to 1) D_hat >= Delta / (1 + 10 sigma 9 / gamma) = 0.957 Delta."""
    s, d_hat, _ = error_dynamics(fbfn, robot, 3.0)
    assert 0.957 * 3.0 < d_hat < 3.0
    assert abs(s) < 0.27 / 10


def test_adaptation_against_the_sliding_variable_does_not_learn(fbfn, robot) -> None:
    """The sign of the law matters: gamma < 0 (the gradient the wrong way) ends on the
    projection bound with S1 further from 0 than without any compensation."""
    g = list(GAINS)
    g[0] = -40.0
    s, _, worst = error_dynamics(fbfn, robot, 3.0, gains=g)
    assert worst == pytest.approx(6.0) and abs(s) > 0.27
