"""A lockstep run's row of results (the sweep's columns, ROW_KEYS) from its truth records
and telemetry: the same metrics as `balbot sim` and `balbot track` (common/metrics.py)."""

from __future__ import annotations

from typing import Any

import numpy as np
from balbot.codegen.robot import Robot
from balbot.common import metrics as metrics_mod
from balbot.common import protocol as P
from balbot.common.metrics import FALL_DEG
from balbot.common.truth_layout import TRUTH

__all__ = ["ROW_KEYS", "run_row"]

ROW_KEYS = ("fell", "final_position_error_m", "final_heading_error_deg",
            "odometry_position_error_m", "odometry_heading_error_deg",
            "final_speed_error", "final_yaw_rate_error", "max_pitch_deg",
            "saturation_s", "faults", "status", "sim_s", *metrics_mod.STEP_KEYS)


def run_row(nominal: Robot, job: Any, tel: np.ndarray, rec: np.ndarray, start_us: int,
         t_end: int, fell_at: int | None, ref: Any, record_us: int) -> dict[str, Any]:
    """The row from the records and the telemetry (a record array, protocol.record_dtype);
    ``ref``: a track run's streamed points (t_ms, v, w), None for a step."""
    sc = job.scenario
    nan = float("nan")
    truth = rec["truth"] if len(rec) else np.zeros((0, len(TRUTH)))
    tr = {n: truth[:, i] for i, n in enumerate(TRUTH)}        # truth columns by name
    tr_t = rec["t_us"].astype(float) if len(rec) else np.zeros(0)
    limit = nominal["velocity_limit_units"] - 0.5
    u = rec["u"] if len(rec) else np.zeros((0, 4))
    sat = float(np.count_nonzero(np.any(np.abs(u[:, :2]) >= limit, axis=1)) * record_us * 1e-6)
    run_tel = tel[tel["t_us"] >= start_us]
    bits = int(np.bitwise_or.reduce(run_tel["faults"])) if len(run_tel) else 0
    pitch_deg = np.degrees(np.abs(tr["pitch"])) if len(truth) else np.zeros(1)
    row: dict[str, Any] = {
        "fell": bool(fell_at is not None or pitch_deg.max() > FALL_DEG),
        "max_pitch_deg": float(pitch_deg.max()),
        "saturation_s": sat,
        "faults": ",".join(P.fault_names(bits)),
        "status": "ok",
        "sim_s": (t_end - start_us) * 1e-6,
        "final_position_error_m": nan, "final_heading_error_deg": nan,
        "odometry_position_error_m": nan, "odometry_heading_error_deg": nan,
        "final_speed_error": nan, "final_yaw_rate_error": nan,
        **dict.fromkeys(metrics_mod.STEP_KEYS, nan),
    }
    if sc.kind == "track":
        log = run_tel[run_tel["mode"] == int(P.Mode.TRACK)]
        if len(log) >= 2 and len(tr_t) >= 2:
            tt = log["t_us"].astype(float)
            col = {k: log[k].astype(float) for k in
                   ("x", "y", "theta", "x_ref", "y_ref", "theta_ref", "pitch", "roll")}
            # truth at the telemetry instants (records every control period)
            tx, ty = np.interp(tt, tr_t, tr["x"]), np.interp(tt, tr_t, tr["y"])
            tyaw = np.interp(tt, tr_t, np.unwrap(tr["yaw"]))
            tpitch, troll = np.interp(tt, tr_t, tr["pitch"]), np.interp(tt, tr_t, tr["roll"])
            ts = tt * 1e-6
            true_m = metrics_mod.compute(ts, tpitch, troll, tx, ty, tyaw, col["x_ref"],
                                         col["y_ref"], col["theta_ref"], fall_deg=FALL_DEG)
            odo_m = metrics_mod.compute(ts, col["pitch"], col["roll"], col["x"], col["y"],
                                        col["theta"], col["x_ref"], col["y_ref"],
                                        col["theta_ref"], fall_deg=FALL_DEG)
            row.update(final_position_error_m=true_m["final_position_error_m"],
                       final_heading_error_deg=true_m["final_heading_error_deg"],
                       odometry_position_error_m=odo_m["final_position_error_m"],
                       odometry_heading_error_deg=odo_m["final_heading_error_deg"])
        if ref is not None and len(tr_t) >= 2:
            # the true speed and yaw rate against the reference's v_r, w_r (the points sent)
            vr = np.interp(tr_t * 1e-3, ref[0].astype(float), ref[1])
            wr = np.interp(tr_t * 1e-3, ref[0].astype(float), ref[2])
            row.update(metrics_mod.rate_errors((tr_t - start_us) * 1e-6, tr["v"],
                                               tr["yaw_rate"], vr, wr))
    elif len(tr_t) >= 2:
        # step response (common/metrics.py, as `balbot sim --trajectory yaw-step` computes it)
        ts = (tr_t - start_us) * 1e-6
        sp = np.where(ts >= sc.step_at, sc.step, 0.0)
        zero = np.zeros_like(ts)
        speed = sc.kind == "speed_step"
        row.update(metrics_mod.step_response(ts, tr["v" if speed else "yaw_rate"], step=sc.step,
                                             step_at=sc.step_at, pitch=tr["pitch"]))
        row.update(metrics_mod.rate_errors(ts, tr["v"], tr["yaw_rate"],
                                           sp if speed else zero, zero if speed else sp,
                                           step_at=sc.step_at))
    if job.series:
        every = max(1, len(tr_t) // 2000)
        row["series"] = {
            "t": ((tr_t[::every] - start_us) * 1e-6).tolist(),
            **{k: truth[::every, i].tolist() for i, k in enumerate(TRUTH)},
            "u_left": u[::every, 0].tolist(), "u_right": u[::every, 1].tolist(),
            "tel_t": ((run_tel["t_us"].astype(np.int64) - start_us) * 1e-6).tolist(),
            **{f"tel_{k}": run_tel[k].astype(float).tolist()
               for k in ("x", "y", "theta", "x_ref", "y_ref", "theta_ref", "v_ref", "w_ref")},
        }
        if sc.kind != "track":          # the setpoint the host sent
            row["series"]["setpoint"] = np.where(np.asarray(row["series"]["t"]) >= sc.step_at,
                                                 sc.step, 0.0).tolist()
    return row
