"""common/metrics.py's step-response figures against step responses solved by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from balbot.common.metrics import rate_errors, step_response

DT = 1e-4          # fine samples: the interpolated crossings are then exact to ~DT


def first_order(tau: float, step: float = 0.5, at: float = 1.0, end: float = 3.0):
    t = np.arange(0.0, end, DT)
    y = np.where(t >= at, step * (1 - np.exp(-(t - at) / tau)), 0.0)
    return t, y


@pytest.mark.parametrize("tau", [0.05, 0.3])
def test_first_order_step(tau: float) -> None:
    # y = K (1 - exp(-t/tau)): y/K = 0.1 at tau ln(10/9), 0.9 at tau ln 10 -> rise tau ln 9;
    # |y/K - 1| = exp(-t/tau) = 0.02 at t = -ln(0.02) tau; no overshoot; the final value K
    t, y = first_order(tau, end=1.0 + 20 * tau)
    m = step_response(t, y, step=0.5, step_at=1.0, smooth_s=0.0)
    assert m["rise_time_s"] == pytest.approx(math.log(9) * tau, abs=2 * DT)
    assert m["settling_time_s"] == pytest.approx(-math.log(0.02) * tau, abs=2 * DT)
    assert m["overshoot_pct"] == 0.0
    # over the final window (second half after the step: 10..20 tau) the mean of
    # K (1 - exp(-t/tau)) falls short by K (e^-10 - e^-20) / 10
    assert m["steady_state_error"] == pytest.approx(0.5 * (math.exp(-10) - math.exp(-20)) / 10,
                                                    rel=1e-2, abs=1e-9)


def test_smoothing_leaves_a_clean_response_alone_and_sees_through_jitter() -> None:
    tau = 0.1
    t, y = first_order(tau, end=6.0)
    clean = step_response(t, y, step=0.5, step_at=1.0)      # the default 0.1 s average
    # a centred average of a decaying exponential sits above it by at most its curvature:
    # within a few ms of -ln(0.02) tau here
    assert clean["settling_time_s"] == pytest.approx(-math.log(0.02) * tau, abs=0.005)
    # jitter of +-3 % (above the 2 % band) at 100 Hz: the samples never settle, the
    # 0.1 s average does (the mean of a full number of periods is zero)
    jit = y + 0.5 * 0.03 * np.sign(np.sin(2 * np.pi * 100 * t)) * (t >= 1.0)
    raw = step_response(t, jit, step=0.5, step_at=1.0, smooth_s=0.0)
    assert math.isnan(raw["settling_time_s"])
    avg = step_response(t, jit, step=0.5, step_at=1.0)
    assert avg["settling_time_s"] == pytest.approx(-math.log(0.02) * tau, abs=0.02)


@pytest.mark.parametrize("zeta", [0.3, 0.6])
def test_second_order_underdamped_step(zeta: float) -> None:
    wn, step, at = 8.0, -0.25, 0.5               # a negative step: the same figures
    wd = wn * math.sqrt(1 - zeta ** 2)
    t = np.arange(0.0, 8.0, DT)
    tau = np.maximum(t - at, 0.0)
    phi = math.acos(zeta)
    y = step * (1 - np.exp(-zeta * wn * tau) * np.sin(wd * tau + phi) / math.sqrt(1 - zeta**2))
    y[t < at] = 0.0
    m = step_response(t, y, step=step, step_at=at, smooth_s=0.0)
    # peak at pi/wd: overshoot exp(-zeta pi / sqrt(1 - zeta^2))
    assert m["overshoot_pct"] == pytest.approx(100 * math.exp(-zeta * math.pi /
                                                              math.sqrt(1 - zeta ** 2)),
                                               rel=1e-4)
    # the error stays under its envelope exp(-zeta wn t)/sqrt(1 - zeta^2): settled (2 %) by
    # the envelope's crossing, and not earlier than half a period before it
    t_env = -math.log(0.02 * math.sqrt(1 - zeta ** 2)) / (zeta * wn)
    assert t_env - math.pi / wd <= m["settling_time_s"] <= t_env
    # rise 10-90 %: y/K = 1 - e^(-zeta wn t) sin(wd t + phi)/sqrt(1-zeta^2); solved here by
    # bisection of that formula, independent of the sampled crossing search
    def frac(x: float) -> float:
        return 1 - math.exp(-zeta * wn * x) * math.sin(wd * x + phi) / math.sqrt(1 - zeta**2)

    def solve(level: float) -> float:
        lo, hi = 0.0, math.pi / wd                 # rising monotonically up to the peak
        for _ in range(60):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if frac(mid) < level else (lo, mid)
        return lo

    assert m["rise_time_s"] == pytest.approx(solve(0.9) - solve(0.1), abs=2 * DT)


def test_no_figure_without_a_step_or_a_response() -> None:
    t = np.arange(0.0, 2.0, 0.005)
    never = step_response(t, np.zeros_like(t), step=0.5, step_at=1.0)
    assert math.isnan(never["rise_time_s"]) and math.isnan(never["settling_time_s"])
    assert never["steady_state_error"] == pytest.approx(0.5)      # stayed at 0
    early = step_response(t, np.zeros_like(t), step=0.5, step_at=5.0)   # run ends first
    assert all(math.isnan(v) for v in early.values())
    pitch = np.where(t < 1.0, np.radians(9.0), np.radians(3.0))    # before the step: not it
    m = step_response(t, np.full_like(t, 0.5), step=0.5, step_at=1.0, pitch=pitch)
    assert m["step_max_pitch_deg"] == pytest.approx(3.0)


def test_rate_errors_are_rms_over_the_final_window() -> None:
    t = np.arange(0.0, 30.0, 0.01)
    # the window is the last 10 s (from 19.99 s): 0.3 against 0.25 there -> 0.05
    v = np.where(t >= 19.5, 0.3, 0.0)
    w = np.where(t >= 19.5, 0.5 + 0.1 * np.sign(np.sin(2 * np.pi * t)), 9.0)
    e = rate_errors(t, v, w, np.full_like(t, 0.25), np.full_like(t, 0.5))
    assert e["final_speed_error"] == pytest.approx(0.05, rel=1e-9)
    assert e["final_yaw_rate_error"] == pytest.approx(0.1, rel=1e-2)
