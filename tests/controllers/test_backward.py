"""Backward references (issue 8): alpha takes the sign of v_r, so e2' = -alpha v_r e2 is
stable both ways; checked kinematically and through `balbot sim` with trajectory files."""

import json
import math

import numpy as np
import pytest
from balbot.cli.main import main

from tests.controllers.test_blocks import _kinematic_loop, call


@pytest.mark.parametrize("q0", [(0.0, -0.1, 0.0), (-0.3, 0.2, 0.4)])
def test_lyapunov_function_decreases_on_a_reversing_circle(blocks, gains, q0):
    V = _kinematic_loop(blocks, gains("motion"), q0, v_r=-0.2, w_r=0.3)
    assert V[-1] < 1e-3 * V[0]
    assert np.max(np.diff(V)) <= 1e-9


def test_alpha_is_continuous_through_zero_reference_speed(blocks, gains):
    g = gains("motion")
    outs = [call(blocks["motion_command"], [0, 0, 0], [0.0, 0.05, 0.0], [v, 0.0], g,
                 [10, 10])[0] for v in (-1e-6, 0.0, 1e-6)]
    np.testing.assert_allclose(outs[0], outs[2], atol=1e-4)
    # far from zero alpha is +-alpha: e3bar = e3 + alpha e2 in the Lyapunov function
    alpha, v_eps = g[2], g[4]
    for v in (0.2, -0.2):
        _, _, lyap = call(blocks["motion_command"], [0, 0, 0], [0, 0.05, 0.0], [v, 0], g,
                          [10, 10])
        a_eff = alpha * math.tanh(v / v_eps)
        assert lyap[0] == pytest.approx(0.5 * (0.05**2 + (a_eff * 0.05) ** 2))
        assert abs(a_eff) == pytest.approx(alpha, rel=1e-3)


def _sim(tmp_path, rows, duration):
    traj = tmp_path / "traj.csv"
    traj.write_text("t,v,w\n" + "".join(f"{t},{v},{w}\n" for t, v, w in rows))
    js = tmp_path / "m.json"
    assert main(["sim", "--trajectory", str(traj), "--duration", str(duration),
                 "--json", str(js)]) == 0
    return json.loads(js.read_text())


@pytest.mark.slow
def test_a_reversing_circle_converges_like_a_forward_one(tmp_path, capsys):
    # before: 1.13 m and 109 deg off, settled on a forward circle (issue 8)
    m = _sim(tmp_path, [(0, -0.2, 0.3)], 40)
    assert not m["fell"]
    assert m["final_position_error_m"] < 0.01
    assert m["final_heading_error_deg"] < 1.0


@pytest.mark.slow
def test_a_forward_then_backward_line_converges(tmp_path, capsys):
    m = _sim(tmp_path, [(0, 0.2, 0.0), (10, -0.2, 0.0)], 40)
    assert not m["fell"]
    assert m["final_position_error_m"] < 0.01
    assert m["final_heading_error_deg"] < 1.0
