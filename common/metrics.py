"""Tracking and step-response metrics shared by `balbot sim`, `balbot track`, the sweep
and the HIL tests (same keys)."""

from __future__ import annotations

import numpy as np

__all__ = ["compute", "FALL_DEG", "KEYS", "ODOMETRY_KEYS", "FINAL_WINDOW_S", "STEP_KEYS",
           "RATE_KEYS",
           "step_response", "rate_errors", "final_window"]

FINAL_WINDOW_S = 10.0
#: A run has fallen once |pitch| passes this (sim, track, sweep rows, calibration alike).
FALL_DEG = 45.0
KEYS = ("fell", "max_pitch_deg", "final_pitch_deg", "final_position_error_m",
        "final_heading_error_deg", "max_roll_deg")
# What the robot believes (its odometry pose against the reference), beside the true errors
# of KEYS when the plant's pose is known (`balbot sim`, `balbot track --truth`).
ODOMETRY_KEYS = ("odometry_position_error_m", "odometry_heading_error_deg")


def compute(t, pitch, roll, x, y, theta, x_ref, y_ref, theta_ref, *,
            fall_deg: float = FALL_DEG, window: float = FINAL_WINDOW_S) -> dict[str, float | bool]:
    """Angles in rad, positions in m, ``t`` in s (any origin).

    ``final_*`` are over the last ``window`` seconds: mean |pitch|, RMS position error, RMS
    heading error (wrapped). ``fell``: |pitch| ever beyond ``fall_deg``."""
    t = np.asarray(t, float)
    if t.size == 0:
        raise ValueError("no samples to compute metrics from")
    arr = {k: np.asarray(v, float) for k, v in dict(pitch=pitch, roll=roll, x=x, y=y,
                                                      theta=theta, x_ref=x_ref, y_ref=y_ref,
                                                      theta_ref=theta_ref).items()}
    last = t >= t[-1] - window
    pos_err = np.hypot(arr["x"] - arr["x_ref"], arr["y"] - arr["y_ref"])
    dth = arr["theta"] - arr["theta_ref"]
    head_err = np.arctan2(np.sin(dth), np.cos(dth))
    pitch_deg = np.degrees(np.abs(arr["pitch"]))
    return {
        "fell": bool(np.any(pitch_deg > fall_deg)),
        "max_pitch_deg": float(pitch_deg.max()),
        "final_pitch_deg": float(pitch_deg[last].mean()),
        "final_position_error_m": float(np.sqrt(np.mean(pos_err[last] ** 2))),
        "final_heading_error_deg": float(np.degrees(np.sqrt(np.mean(head_err[last] ** 2)))),
        "max_roll_deg": float(np.degrees(np.abs(arr["roll"])).max()),
    }


# --- step responses (the paper's first two simulations) -----------------------------------
#: Standard step-response figures of the stepped quantity (speed for a speed step, yaw rate
#: for a yaw-rate step), all relative to the commanded step (from ``before`` to ``step``):
#: rise time 10-90 %, overshoot in % of the step, 2 % settling time (from the step), the
#: steady-state error (setpoint minus the mean response over the final window, the unit of
#: the stepped quantity), and the largest |pitch| from the step on.
STEP_KEYS = ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error",
             "step_max_pitch_deg")
#: What each row/JSON carries as the errors of the robot's speed and yaw rate (RMS over the
#: final window): against the stepped setpoint (step kinds) or the reference's v_r, w_r.
RATE_KEYS = ("final_speed_error", "final_yaw_rate_error")
SETTLE_BAND = 0.02
#: The settling test looks at the response averaged over this long (centred): one goal unit
#: of the XM430 (0.229 rev/min) is 0.012 rad/s of yaw rate on Table 1's wheels, so the 5 ms
#: samples of a settled robot jitter by more than 2 % of the paper's 0.5 rad/s step.
SETTLE_SMOOTH_S = 0.1


def final_window(t, step_at: float = 0.0, window: float = FINAL_WINDOW_S) -> np.ndarray:
    """The samples of the final window: the last ``window`` s, and never before the second
    half of the time after ``step_at`` (a short run judges its second half)."""
    t = np.asarray(t, float)
    start = max(t[-1] - window, step_at + 0.5 * (t[-1] - step_at))
    return t >= start


def _crossing(t: np.ndarray, e: np.ndarray, level: float) -> float:
    """First time the rising signal ``e`` reaches ``level`` (linear between samples)."""
    idx = np.flatnonzero(e >= level)
    if not idx.size:
        return float("nan")
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (level - e[i - 1]) * (t[i] - t[i - 1]) / (e[i] - e[i - 1]))


def step_response(t, y, *, step: float, step_at: float, before: float = 0.0, pitch=None,
                  band: float = SETTLE_BAND, window: float = FINAL_WINDOW_S,
                  smooth_s: float = SETTLE_SMOOTH_S) -> dict[str, float]:
    """STEP_KEYS of the response ``y(t)`` to a setpoint step from ``before`` to ``step`` at
    ``step_at`` (``t`` in s on the same clock; ``pitch`` in rad, optional).

    Normalised e = (y - before) / (step - before): rise time = first e >= 0.9 minus first
    e >= 0.1 (interpolated); overshoot = 100 max(0, max e - 1); settling time = the time
    after ``step_at`` from which |e - 1| <= ``band`` to the end (interpolated back into the
    band), e averaged over ``smooth_s`` (centred, SETTLE_SMOOTH_S; 0: the samples); NaN
    when the response never got there (did not rise, never settled) or the run
    ends before the step."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    nan = float("nan")
    out = dict.fromkeys(STEP_KEYS, nan)
    after = t >= step_at
    if not np.any(after) or step == before or t.size < 2:
        return out
    ta, e = t[after], (y[after] - before) / (step - before)
    t10, t90 = _crossing(ta, e, 0.1), _crossing(ta, e, 0.9)
    out["rise_time_s"] = t90 - t10
    out["overshoot_pct"] = float(100.0 * max(0.0, e.max() - 1.0))
    es = e
    n = int(round(smooth_s / np.median(np.diff(ta)))) if ta.size > 1 and smooth_s > 0 else 0
    if n > 1 and ta.size > n:
        # centred moving average; the ends average what they have (no padding)
        c = np.r_[0.0, np.cumsum(e)]
        i = np.arange(e.size)
        lo, hi = np.maximum(i - n // 2, 0), np.minimum(i + n - n // 2, e.size)
        es = (c[hi] - c[lo]) / (hi - lo)
    outside = np.flatnonzero(np.abs(es - 1.0) > band)
    if not outside.size:
        out["settling_time_s"] = 0.0
    elif outside[-1] < e.size - 1:       # back in the band after sample j, and stays
        j = int(outside[-1])
        d0, d1 = abs(es[j] - 1.0), abs(es[j + 1] - 1.0)
        ts = ta[j] + (d0 - band) / (d0 - d1) * (ta[j + 1] - ta[j])
        out["settling_time_s"] = float(ts - step_at)
    last = final_window(t, step_at, window)
    out["steady_state_error"] = float(step - np.mean(y[last]))
    if pitch is not None:
        out["step_max_pitch_deg"] = float(np.degrees(np.abs(np.asarray(pitch,
                                                                      float)[after])).max())
    return out


def rate_errors(t, v, w, v_ref, w_ref, *, step_at: float = 0.0,
                window: float = FINAL_WINDOW_S) -> dict[str, float]:
    """RATE_KEYS: RMS of the speed and yaw-rate errors over ``final_window``."""
    last = final_window(t, step_at, window)
    dv = np.asarray(v, float)[last] - np.asarray(v_ref, float)[last]
    dw = np.asarray(w, float)[last] - np.asarray(w_ref, float)[last]
    return {"final_speed_error": float(np.sqrt(np.mean(dv ** 2))),
            "final_yaw_rate_error": float(np.sqrt(np.mean(dw ** 2)))}
