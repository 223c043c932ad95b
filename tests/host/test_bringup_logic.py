"""host/bringup.py's detection from readings worked out by hand (no robot): the odometry's
wheel travel, the wheel verdicts, the knee zero, and the board's orientation from gravity
in its own axes; codegen/orientation.py's 24 rotations."""

from __future__ import annotations

import itertools
import math

import pytest
from balbot.codegen.orientation import NAMES, ORIENTATIONS, index_of, rotation
from balbot.host.bringup import (
    classify_wheel,
    gravity_from_rpy,
    knee_offset,
    orientation_from_tilts,
    wheel_travel,
)


def test_there_are_24_distinct_proper_rotations_identity_first() -> None:
    assert len(set(ORIENTATIONS)) == 24
    assert ORIENTATIONS[0] == ((1, 0, 0), (0, 1, 0), (0, 0, 1))
    for m in ORIENTATIONS:
        # each a signed permutation with determinant +1 (a rotation, not a mirror)
        assert sorted(abs(v) for row in m for v in row) == [0] * 6 + [1] * 3
        det = sum(m[0][a] * m[1][b] * m[2][c] * (1 if (a, b, c) in ((0, 1, 2), (1, 2, 0),
                                                                   (2, 0, 1)) else -1)
                  for a, b, c in itertools.permutations(range(3)))
        assert det == 1
    assert len(set(NAMES)) == 24 and NAMES[0] == "+x,+y,+z"


def test_the_turned_boards_by_hand() -> None:
    # turned 90 deg left about z: the board's x points along body y (left), its y along
    # body -x, so body x = -board y, body y = +board x
    assert NAMES[rotation(yaw_deg=90)] == "-y,+x,+z"
    assert NAMES[rotation(yaw_deg=180)] == "-x,-y,+z"
    assert NAMES[rotation(yaw_deg=270)] == "+y,-x,+z"
    # upside down (about x): y and z flip
    assert NAMES[rotation(roll_deg=180)] == "+x,-y,-z"
    with pytest.raises(ValueError):
        index_of(((1, 0, 0), (0, 1, 0), (0, 0, -1)))      # a mirror is no rotation


def test_wheel_travel_from_two_odometry_poses() -> None:
    b = 0.1
    # left wheel 0.1 m forward, right still: the axle centre moves 0.05 m and turns right
    # by 0.1 / (2 b) = 0.5 rad (eq. 16-21); chord of that arc from heading 0
    dth = -0.5
    r = 0.05 / 0.5          # arc radius of the centre: ds / |dtheta|
    p1 = (r * math.sin(0.5), -r * (1 - math.cos(0.5)), dth)
    d_l, d_r = wheel_travel((0.0, 0.0, 0.0), p1, b)
    # the chord along the mean heading is the arc length x sinc: 0.05 x sin(0.25)/0.25
    assert d_l == pytest.approx(0.05 * math.sin(0.25) / 0.25 + 0.05, abs=1e-9)
    assert d_r == pytest.approx(0.05 * math.sin(0.25) / 0.25 - 0.05, abs=1e-9)
    # 0.05 x 0.98962 - 0.05 = -0.00052 m: the chord, not the arc; ~0 (the right stood still)
    assert d_r == pytest.approx(-0.00052, abs=1e-5)


@pytest.mark.parametrize("side,d_l,d_r,verdict", [
    ("left", 0.107, -0.001, "ok"),
    ("left", -0.107, 0.001, "reversed"),
    ("left", 0.001, -0.107, "swapped"),     # the left wheel's turn read as the right's
    ("right", -0.001, 0.107, "ok"),
    ("right", 0.0, -0.107, "reversed"),
    ("right", 0.107, 0.0, "swapped"),
    ("right", 0.0, 0.005, "still"),         # 5 mm: below MOVED_M, encoder noise
    ("left", 0.1, 0.1, "both"),
])
def test_wheel_verdicts(side: str, d_l: float, d_r: float, verdict: str) -> None:
    assert classify_wheel(side, d_l, d_r).verdict == verdict


def test_knee_zero_by_hand() -> None:
    tick = 2 * math.pi / 4096          # XM430: 4096 ticks a turn (e-manual)
    nominal = 1.5708
    # the knee held at nominal reads 120 ticks more than the zero: 120 x 0.0015340 rad
    assert knee_offset(nominal + 120 * tick, nominal, tick, 0.0) == 120
    # with an offset of 100 already set, the reading is 20 ticks off: 120 in all
    assert knee_offset(nominal + 20 * tick, nominal, tick, 100.0) == 120
    assert knee_offset(nominal - 7.4 * tick, nominal, tick, 0.0) == -7


def test_gravity_direction_of_a_pitched_and_a_rolled_body() -> None:
    # controllers.py attitude: at rest ax = -g sin(pitch), ay = g sin(roll) cos(pitch)
    assert gravity_from_rpy(0.0, math.radians(30)) == pytest.approx((-0.5, 0.0, math.sqrt(3) / 2))
    assert gravity_from_rpy(math.radians(30), 0.0) == pytest.approx((0.0, 0.5, math.sqrt(3) / 2))


def _board(k: int, v_body: tuple[float, float, float]) -> tuple[float, ...]:
    """v_board = R^T v_body (R = ORIENTATIONS[k], v_body = R v_board)."""
    m = ORIENTATIONS[k]
    return tuple(sum(m[i][j] * v_body[i] for i in range(3)) for j in range(3))


def test_the_board_turned_90_deg_from_its_tilts_by_hand() -> None:
    # yaw 90: board x = body y, board y = -body x. Upright, gravity's up is board +z;
    # the body pitched forward 30 deg: up = (-0.5, 0, 0.866) body = (0, +0.5, 0.866) board
    up, fwd = (0.0, 0.0, 1.0), (0.0, 0.5, math.sqrt(3) / 2)
    assert NAMES[orientation_from_tilts(up, fwd)] == "-y,+x,+z"
    # tilted to the left by 30 deg (the left side down): up = (0, -0.5, 0.866) body
    # = board (-0.5, 0, 0.866)
    left = (-0.5, 0.0, math.sqrt(3) / 2)
    assert NAMES[orientation_from_tilts(up, fwd, left)] == "-y,+x,+z"
    with pytest.raises(ValueError, match="disagrees"):         # tilted right instead
        orientation_from_tilts(up, fwd, (0.5, 0.0, math.sqrt(3) / 2))


def test_every_orientation_is_found_from_its_tilts() -> None:
    s, c = math.sin(math.radians(25)), math.cos(math.radians(25))
    for k in range(24):
        up, fwd, left = (_board(k, v) for v in ((0, 0, 1), (-s, 0, c), (0, -s, c)))
        assert orientation_from_tilts(up, fwd, left) == k
        assert orientation_from_tilts(up, fwd) == k


def test_a_tilt_too_small_or_on_a_slant_is_refused() -> None:
    with pytest.raises(ValueError, match="tilted forward: the reading barely changed"):
        orientation_from_tilts((0, 0, 1), (0, 0, 1))
    # not tilted at all, only noise: 0.2 deg of wobble is no orientation (10 deg needed)
    wobble = math.radians(0.2)
    with pytest.raises(ValueError, match="barely changed"):
        orientation_from_tilts((0, 0, 1), (math.sin(wobble), 0, math.cos(wobble)))
    with pytest.raises(ValueError, match="tilted left: the reading barely changed"):
        orientation_from_tilts((0, 0, 1), (-0.5, 0, math.sqrt(3) / 2), (0, 0, 1))
    with pytest.raises(ValueError, match="not along one of the board's axes"):
        orientation_from_tilts((0, 0, 1), (-0.3, 0.3, 0.9))     # 45 deg between x and y
