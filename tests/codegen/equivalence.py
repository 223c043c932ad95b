"""Generated float C vs the CasADi functions: the stated tolerance and the near-surface points.

Tolerance (per output entry k), for float32 C against CasADi in double at the *same*
float32-rounded inputs:

    |c_k - y_k| <= 32 eps32 (|y_k| + sum_i |dy_k/dx_i| |x_i| + s_k)

eps32 = 2^-23; the sum is the first-order effect of rounding every input, s_k = max |y_k|
over the sample set covers rounding of intermediate values that cancel (e.g. S_eta after a
reset is w - (w + d)). Outputs rounded to Dynamixel integers may differ by one unit (float
may round an exact .5 the other way). Near a discontinuity (a sliding surface with sgn, a
clamp edge) float may take the other branch: there the C result must equal CasADi's on one
side or the other of the surface.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

__all__ = ["EPS32", "K_TOL", "Reference", "check", "near_surface_points"]

EPS32 = float(np.finfo(np.float32).eps)
K_TOL = 32.0


class Reference:
    """CasADi values and first-order sensitivities of ``f`` on many points at once."""

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        xs = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
        ys = f(*xs)
        ys = list(ys) if isinstance(ys, (list, tuple)) else [ys]
        x = ca.vertcat(*xs)
        self.sens = ca.Function(
            "sens", xs, [ca.mtimes(ca.fabs(ca.jacobian(y, x)), ca.fabs(x)) + ca.fabs(y)
                         for y in ys])

    def __call__(self, inputs: list[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """inputs: (n, size) arrays -> (values, sensitivities), each a list of (n, size)."""
        n = inputs[0].shape[0]
        args = [np.asarray(x, float).T for x in inputs]
        vals = self.f.map(n)(*args)
        vals = list(vals) if isinstance(vals, (list, tuple)) else [vals]
        sens = self.sens.map(n)(*args)
        sens = list(sens) if isinstance(sens, (list, tuple)) else [sens]
        # A kink (clamp edge, acos at +-1) has no derivative: there the scale term bounds it.
        return ([np.array(v).T for v in vals],
                [np.nan_to_num(np.array(s).T, nan=0.0, posinf=0.0) for s in sens])


def check(f: ca.Function, c_out: list[np.ndarray], ref: list[np.ndarray],
          sens: list[np.ndarray], rounded: set[str], scale: list[np.ndarray] | None = None
          ) -> list[str]:
    """Entries outside the tolerance, as readable lines (empty: all within)."""
    bad = []
    for j in range(f.n_out()):
        name = f.name_out(j)
        c, y, s = c_out[j], ref[j], sens[j]
        sk = np.max(np.abs(y), axis=0) if scale is None else scale[j]
        tol = K_TOL * EPS32 * (np.abs(y) + s + sk)
        if name in rounded:
            tol = np.maximum(tol, 1.0)
        err = np.abs(c - y)
        for i, k in zip(*np.nonzero(~(err <= tol)), strict=True):
            bad.append(f"{f.name()}.{name}[{k}] sample {i}: C {c[i, k]!r} CasADi {y[i, k]!r} "
                       f"(|err| {err[i, k]:.3g} > tol {tol[i, k]:.3g})")
    return bad


def near_surface_points(surface: Callable[[list[np.ndarray]], np.ndarray],
                        base: list[np.ndarray], inp: int, idx: int, lo: float, hi: float,
                        ulps: int = 3) -> list[list[np.ndarray]]:
    """Points where ``surface`` (double, vectorised over samples) crosses zero along input
    ``inp``[``idx``] within [lo, hi], rounded to float32, plus ``ulps`` float neighbours on
    each side. ``base``: (n, size) float32 arrays; samples without a crossing are skipped."""
    n = base[0].shape[0]
    grid = np.linspace(lo, hi, 65)
    vals = []
    for g in grid:
        pts = [x.astype(float).copy() for x in base]
        pts[inp][:, idx] = g
        vals.append(surface(pts))
    vals = np.array(vals)  # (65, n)
    out: list[list[np.ndarray]] = []
    for s in range(n):
        sign_change = np.nonzero(np.sign(vals[:-1, s]) * np.sign(vals[1:, s]) < 0)[0]
        if len(sign_change) == 0:
            continue
        a, b = grid[sign_change[0]], grid[sign_change[0] + 1]
        fa = vals[sign_change[0], s]
        one = [x[s:s + 1].astype(float).copy() for x in base]
        for _ in range(80):  # bisection in double
            m = 0.5 * (a + b)
            one[inp][0, idx] = m
            fm = surface(one)[0]
            if np.sign(fm) == np.sign(fa):
                a, fa = m, fm
            else:
                b = m
        root = np.float32(0.5 * (a + b))
        for k in range(-ulps, ulps + 1):
            v = root
            step = np.float32(np.inf if k > 0 else -np.inf)
            for _ in range(abs(k)):
                v = np.nextafter(v, step)
            p = [x[s:s + 1].copy() for x in base]
            p[inp][0, idx] = v
            out.append(p)
    return out
