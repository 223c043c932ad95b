"""The 24 right-angle orientations of the OpenCR board on the body (live parameter
``imu_orientation``), one table for the firmware (rendered into balbot_params.c), the
emulator (a board mounted wrong on purpose) and `balbot bringup` (which finds it).

``ORIENTATIONS[k]`` is the signed permutation matrix R with v_body = R v_board (body axes x
forward, y left, z up; board axes as the IMU library reports accData / gyroData). Index 0 is
the identity (the board as robot.toml assumes it); the rest in a fixed order: every proper
signed permutation (det +1), sorted by (permutation, signs).

    k = index_of(matrix)      # the index of a 3x3 signed permutation (ValueError otherwise)
    axes(k)                   # ((axis, sign) of the board for body x, y, z)
"""

from __future__ import annotations

import itertools

__all__ = ["ORIENTATIONS", "index_of", "axes", "rotation", "NAMES"]

Matrix = tuple[tuple[int, int, int], tuple[int, int, int], tuple[int, int, int]]


def _det(m: Matrix) -> int:
    return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))


def _all() -> list[Matrix]:
    out: list[Matrix] = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            rows = tuple(tuple(signs[i] if j == perm[i] else 0 for j in range(3))
                         for i in range(3))
            if _det(rows) == 1:  # type: ignore[arg-type]
                out.append(rows)  # type: ignore[arg-type]
    return out


ORIENTATIONS: list[Matrix] = _all()
assert len(ORIENTATIONS) == 24 and ORIENTATIONS[0] == ((1, 0, 0), (0, 1, 0), (0, 0, 1))


def index_of(m: Matrix | list[list[int]]) -> int:
    key = tuple(tuple(int(v) for v in row) for row in m)
    try:
        return ORIENTATIONS.index(key)  # type: ignore[arg-type]
    except ValueError:
        raise ValueError(f"{m} is not one of the 24 right-angle rotations") from None


def axes(k: int) -> tuple[tuple[int, int], ...]:
    """For body x, y, z: (board axis 0..2, sign)."""
    m = ORIENTATIONS[k]
    return tuple((next(j for j in range(3) if m[i][j]), sum(m[i])) for i in range(3))


def _rz(deg: int) -> Matrix:
    c, s = {0: (1, 0), 90: (0, 1), 180: (-1, 0), 270: (0, -1)}[deg % 360]
    return ((c, -s, 0), (s, c, 0), (0, 0, 1))


def _rx(deg: int) -> Matrix:
    c, s = {0: (1, 0), 90: (0, 1), 180: (-1, 0), 270: (0, -1)}[deg % 360]
    return ((1, 0, 0), (0, c, -s), (0, s, c))


def _mul(a: Matrix, b: Matrix) -> Matrix:
    return tuple(tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3))
                 for i in range(3))  # type: ignore[return-value]


def rotation(yaw_deg: int = 0, roll_deg: int = 0) -> int:
    """The index of a board turned by yaw_deg about body z, then roll_deg about its own x
    (the board's attitude on the body B = Rz Rx; v_body = B v_board, so R = B)."""
    return index_of(_mul(_rz(yaw_deg), _rx(roll_deg)))


def _name(k: int) -> str:
    letters = "xyz"
    return ",".join(f"{'+' if s > 0 else '-'}{letters[a]}" for a, s in axes(k))


#: "+x,+y,+z" style: the board axis (and sign) along body x, y, z.
NAMES: list[str] = [_name(k) for k in range(24)]
