"""UMBmark (Borenstein & Feng 1996) against hand calculations and an exact kinematic model of
a differential robot whose true geometry differs from its odometry's."""

import math

import pytest
from balbot.common.umbmark import Geometry, end_error, square_profile, umbmark, write_params

NOMINAL = Geometry(0.1, 0.1, 0.1)


def _arc(pose, s_l, s_r, b):
    x, y, th = pose
    ds, dth = (s_l + s_r) / 2, (s_r - s_l) / (2 * b)
    if abs(dth) < 1e-15:
        return x + ds * math.cos(th), y + ds * math.sin(th), th
    r = ds / dth
    return (x + r * (math.sin(th + dth) - math.sin(th)),
            y - r * (math.cos(th + dth) - math.cos(th)), th + dth)


def _square(side, clockwise, true: Geometry, odo: Geometry):
    """A robot that executes its odometry exactly: straight legs with equal odometry arcs,
    90 deg turns in place by odometry; exact arcs of the true geometry. Returns the true end
    point (odometry ends at the start by construction)."""
    pose = (0.0, 0.0, 0.0)
    turn = -math.pi / 2 if clockwise else math.pi / 2
    for _ in range(4):
        pose = _arc(pose, true.radius_left * side / odo.radius_left,
                    true.radius_right * side / odo.radius_right, true.half_track)
        # odometry: R_R phi_R - R_L phi_L = 2 b dth and R_L phi_L = -R_R phi_R
        phi_r = odo.half_track * turn / odo.radius_right
        phi_l = -odo.half_track * turn / odo.radius_left
        pose = _arc(pose, true.radius_left * phi_l, true.radius_right * phi_r, true.half_track)
    return pose[:2]


def test_wheelbase_error_by_hand():
    # both directions end 0.0869 m behind the start (x) with L = 1 m:
    # alpha = (-0.0869 - 0.0869) / (-4) = 0.043450 rad; E_b = (pi/2) / (pi/2 - 0.04345) =
    # 1.570796 / 1.527346 = 1.028448; no diameter error (beta = 0 -> E_d = 1)
    res = umbmark([(-0.0869, -0.0997)], [(-0.0869, 0.0997)], 1.0, NOMINAL)
    assert res.alpha == pytest.approx(0.04345)
    assert res.beta == pytest.approx(0.0)
    assert res.e_b == pytest.approx(1.028448, rel=1e-6)
    assert res.geometry.half_track == pytest.approx(0.1028448, rel=1e-6)
    assert res.geometry.radius_left == pytest.approx(0.1)


def test_diameter_error_by_hand():
    # x_cw = +0.1248, x_ccw = -0.0784, L = 1: beta = 0.2032 / (-4) = -0.0508 rad,
    # R = 0.5 / sin(-0.0254) = -19.6871 m, E_d = (R + 0.1) / (R - 0.1) = -19.5871 / -19.7871
    # = 0.989892; R_L = 0.1 * 2 / 1.989892 = 0.100508, R_R = 0.1 * 2 / (1/0.989892 + 1)
    # = 0.099492
    res = umbmark([(0.1248, 0.0995)], [(-0.0784, 0.0937)], 1.0, NOMINAL)
    assert res.beta == pytest.approx(-0.0508)
    assert res.e_d == pytest.approx(0.989892, rel=2e-6)
    assert res.geometry.radius_left == pytest.approx(0.100508, rel=2e-6)
    assert res.geometry.radius_right == pytest.approx(0.099492, rel=2e-6)


def test_the_error_signs_of_the_kinematic_model_match_the_paper():
    """Type B (wheelbase): the x errors of the two directions agree; type A (diameters):
    they are opposite (Borenstein & Feng, section 4)."""
    wide = Geometry(0.1, 0.1, 0.103)
    cw, ccw = _square(1.0, True, wide, NOMINAL), _square(1.0, False, wide, NOMINAL)
    assert cw[0] == pytest.approx(ccw[0], rel=1e-9) and cw[1] == pytest.approx(-ccw[1])
    left = Geometry(0.101, 0.1, 0.1)
    cw, ccw = _square(1.0, True, left, NOMINAL), _square(1.0, False, left, NOMINAL)
    assert cw[0] * ccw[0] < 0


def test_two_passes_recover_a_robot_one_percent_larger_on_the_left_and_three_wider():
    true = Geometry(0.101, 0.1, 0.103)
    geo = NOMINAL
    for _ in range(2):
        res = umbmark([_square(1.0, True, true, geo)], [_square(1.0, False, true, geo)], 1.0,
                      geo)
        geo = res.geometry
    # UMBmark finds the geometry up to a common scale (it keeps the mean radius, 0.1 m):
    # 0.1 / 0.1005 * (0.101, 0.1, 0.103) = (0.100498, 0.099502, 0.102488)
    k = 0.1 / 0.1005
    assert geo.radius_left == pytest.approx(k * 0.101, rel=1e-4)
    assert geo.radius_right == pytest.approx(k * 0.1, rel=1e-4)
    assert geo.half_track == pytest.approx(k * 0.103, rel=1e-4)
    # with the scale measured (true / odometry leg length = 1.005) it is the true geometry
    res = umbmark([_square(1.0, True, true, geo)], [_square(1.0, False, true, geo)], 1.0, geo,
                  scale=1.0 / k)
    assert res.geometry.radius_left == pytest.approx(0.101, rel=1e-4)
    assert res.geometry.half_track == pytest.approx(0.103, rel=1e-4)
    end = _square(1.0, True, true, res.geometry)
    assert math.hypot(*end) < 1e-3


def test_end_error_is_in_the_start_frame():
    # truth starts at (1, 2) heading +y, ends 0.1 m to its right; odometry thinks it is back
    ex, ey = end_error((1.0, 2.0, math.pi / 2), (1.1, 2.0, math.pi / 2), (0, 0, 0), (0, 0, 0))
    assert (ex, ey) == (pytest.approx(0.0, abs=1e-12), pytest.approx(-0.1))


def test_square_profile_closes_by_its_own_numbers():
    rows = square_profile(1.0, 0.2, 0.5, clockwise=True)
    turn = sum((rows[i + 1][0] - rows[i][0]) * rows[i][2] for i in range(len(rows) - 1))
    dist = sum((rows[i + 1][0] - rows[i][0]) * rows[i][1] for i in range(len(rows) - 1))
    assert turn == pytest.approx(-2 * math.pi) and dist == pytest.approx(4.0)


def test_implausible_measurements_are_refused():
    with pytest.raises(ValueError, match="implausible"):
        umbmark([(5.0, 0.0)], [(5.0, 0.0)], 1.0, NOMINAL)


def test_parameter_file_is_a_flat_params_table(tmp_path):
    import tomllib

    p = tmp_path / "odo.toml"
    write_params(p, {"odo_half_track": 0.103}, "UMBmark")
    assert tomllib.loads(p.read_text()) == {"params": {"odo_half_track": 0.103}}
