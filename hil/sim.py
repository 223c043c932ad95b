"""Offline closed-loop simulation: the plant (hil.plant, >= 1 kHz fixed step) against
the controllers' ``control_step`` at the control rate (zero-order hold), with the actuation
latency, sensor noise and quantisation of the real hardware.

The controllers are always built from the nominal robot description; ``plant_overrides``
change only the simulated robot (that mismatch is what makes the simulation honest).
The metrics' usual keys are the TRUE errors (the plant's pose against the reference);
``odometry_position_error_m`` / ``odometry_heading_error_deg`` are what the robot believes
(its odometry pose against the same reference).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from balbot.codegen import controllers as ctl
from balbot.codegen.robot import Robot, load
from balbot.common import metrics
from balbot.hil.plant import (
    ND,
    NX,
    STATE,
    TRUTH,
    battery,
    build_plant,
    imu,
    initial_state,
    payload_overrides,
    plant_inputs,
    validate_overrides,
)
from balbot.hil.trajectories import make

__all__ = ["SimConfig", "SimResult", "simulate"]


@dataclass
class SimConfig:
    trajectory: str = "circle"
    duration: float = 30.0
    controller: str = "smc"  # or "lqr", "fbfn" (codegen.controllers.CONTROLLER_IDS)
    plant_overrides: dict[str, float] = field(default_factory=dict)
    step_under_wheel: str | None = None  # "left" | "right"
    knee_control: bool = True
    seed: int = 0
    param_overrides: dict[str, float] = field(default_factory=dict)  # live params
    # trajectory "yaw-step" / "speed-step" (STEPS): the paper's first two simulations, the
    # setpoint (rad/s or m/s) stepped from 0 to ``step`` at ``step_at`` s, no reference
    # (the firmware's mode teleop: cmd track 0)
    step: float | None = None
    step_at: float = 1.0
    # scenario changes during the run (`balbot sim --fault`): "payload:mass=KG,height=M,at=S"
    # (a point mass fixed to the body, hil.plant.payload_overrides), "knees:height=M,at=S"
    # (the commanded knee height from then on: moves the CoM)
    faults: tuple[str, ...] = ()


#: step trajectories -> the setpoint they step (v_sp or w_sp) and the truth column judged
STEPS = {"speed-step": ("v", "v"), "yaw-step": ("w", "yaw_rate")}


@dataclass
class SimResult:
    t: np.ndarray
    truth: np.ndarray  # (n, len(TRUTH))
    ref: np.ndarray  # (n, 3) x_r, y_r, theta_r
    telemetry: np.ndarray  # (n, len(ctl.TELEMETRY))
    goal: np.ndarray  # (n, 4)
    metrics: dict[str, float | bool]
    setpoint: np.ndarray | None = None  # (n, 2) v_sp, w_sp of a step run, else None
    state: np.ndarray | None = None  # (n, NX): the plant state at each control period

    def column(self, name: str) -> np.ndarray:
        if name in TRUTH:
            return self.truth[:, TRUTH.index(name)]
        return self.telemetry[:, ctl.TELEMETRY.index(name)]


#: the --fault kinds `balbot sim` takes -> their keys with defaults
SIM_FAULTS: dict[str, dict[str, float]] = {
    "payload": {"mass": 1.5, "height": 0.15, "at": 0.0},
    "knees": {"height": 0.0, "at": 0.0},
}


def parse_sim_fault(spec: str) -> tuple[str, dict[str, float]]:
    """``kind:key=value,...`` of SIM_FAULTS (ValueError naming the problem)."""
    kind, _, rest = spec.strip().partition(":")
    if kind not in SIM_FAULTS:
        raise ValueError(f"--fault {spec!r}: `balbot sim` takes {', '.join(SIM_FAULTS)}")
    vals = dict(SIM_FAULTS[kind])
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, sep, value = item.partition("=")
        if not sep or key not in vals:
            raise ValueError(f"--fault {kind}: expected one of {sorted(vals)} as key=value, "
                             f"got {item!r}")
        try:
            vals[key] = float(value)
        except ValueError:
            raise ValueError(f"--fault {kind}: {key}={value!r} is not a number") from None
        if not np.isfinite(vals[key]):
            raise ValueError(f"--fault {kind}: {key}={value} is not a finite number")
    if vals["at"] < 0 or (kind == "payload" and vals["mass"] < 0):
        raise ValueError(f"--fault {spec!r}: at and mass must be >= 0")
    return kind, vals


def simulate(cfg: SimConfig, progress: Callable[[float], None] | None = None,
             nominal: Robot | None = None) -> SimResult:
    nominal = nominal or load()
    validate_overrides(nominal, cfg.plant_overrides)
    plant_robot = nominal.with_overrides(cfg.plant_overrides)
    if cfg.controller not in ctl.CONTROLLER_IDS:
        raise ValueError(f"controller must be one of {', '.join(ctl.CONTROLLER_IDS)}, got "
                         f"{cfg.controller!r}")
    blocks = ctl.build_blocks(nominal)
    step = blocks["control_step"]
    events = sorted((parse_sim_fault(s) for s in cfg.faults), key=lambda e: e[1]["at"])

    params = ctl.default_params(nominal)
    names = [p.name for p in nominal.tunables()]
    overrides = dict(cfg.param_overrides)
    overrides["controller"] = float(ctl.CONTROLLER_IDS[cfg.controller])
    if not cfg.knee_control:
        overrides.update(k_roll=0.0, k_roll_rate=0.0)
    for k, v in overrides.items():
        params[names.index(k)] = v

    # the run's reference (trajectory_speed/rate are [sim] settings, so from the run's robot)
    stepped = STEPS.get(cfg.trajectory)
    if stepped and cfg.step is None:
        raise ValueError(f"{cfg.trajectory} needs a step size (SimConfig.step)")
    traj = None if stepped else make(cfg.trajectory, plant_robot, duration=cfg.duration + 1.0)
    T = 1.0 / nominal["control_rate_hz"]
    dtp = 1.0 / plant_robot["plant_rate_hz"]
    sub = int(round(T / dtp))
    latency_steps = int(round(plant_robot["actuation_latency"] / dtp))
    if latency_steps < 0:
        raise ValueError("actuation_latency must not be negative")
    # A goal computed at period k reaches the plant latency_steps plant steps later: whole
    # periods of delay go through a FIFO, the remainder splits one period in two.
    delay_periods, latency = divmod(latency_steps, sub)

    def plant_fns(pr: Robot):
        """The plant's functions and one control period of plant steps in one call: the
        older goal until the latency has passed, then the newer one. The IMU library
        samples on its own clock in between: after plant step i when flag[i], over dt[i]
        since its previous sample (the caller keeps the schedule), noise per sample."""
        plant = build_plant(pr)
        xs, u_old, u_new, ds = (ca.MX.sym(n, k) for n, k in
                                (("x", NX), ("u_old", 4), ("u_new", 4), ("d", ND)))
        imu_raw, cimu_step = plant["imu_raw"], plant["cimu_step"]
        cs, imu_prev = ca.MX.sym("cimu", imu.NCIMU), ca.MX.sym("imu_prev", 5)
        acc_prev = ca.MX.sym("acc_prev", 3)
        flags, dts = ca.MX.sym("flags", sub), ca.MX.sym("dts", sub)
        noise = ca.MX.sym("noise", imu.NRAW_NOISE, sub)
        xp, cp, io, ao = xs, cs, imu_prev, acc_prev
        for i in range(sub):
            ui = u_old if i < latency else u_new
            xp = plant["plant_step"](xp, ui, ds)
            a, g = imu_raw(xp, u_old if i + 1 < latency else u_new, ds, noise[:, i])
            c_n, rpy, gd, words = cimu_step(cp, a, g, dts[i])
            cp = ca.if_else(flags[i], c_n, cp)
            io = ca.if_else(flags[i], ca.vertcat(rpy[0:2], gd), io)
            ao = ca.if_else(flags[i], words[0:3], ao)   # accData: after the chip's DLPF
        period = ca.Function("period", [xs, cs, imu_prev, acc_prev, u_old, u_new, ds, flags,
                                        dts, noise], [xp, cp, io, ao]).expand()
        return (plant["sensors"], plant["truth"], imu_raw, cimu_step, period, plant["supply"])

    sensors, truth_f, imu_raw, cimu_step, period, supply = plant_fns(plant_robot)
    knee_height = 0.0
    dt_us = int(round(dtp * 1e6))
    imu_us = int(round(1e6 / imu.update_hz(nominal)))
    n_ctrl = int(round(cfg.duration / T))

    d = plant_inputs(plant_robot, step_left=cfg.step_under_wheel == "left",
                     step_right=cfg.step_under_wheel == "right")
    # init_pitch_deg against the true vertical: on a ramp the body (pitch against the ground's
    # normal) leans by the slope more
    slope = np.radians(plant_robot["ground_slope_deg"])
    x = initial_state(plant_robot, y=-plant_robot["init_lateral_offset"],
                      pitch=np.radians(plant_robot["init_pitch_deg"]) + slope)
    rng = np.random.default_rng(cfg.seed)
    # the gyro bias walk: its own stream (the white noise does not depend on it), a standard
    # Wiener process per axis from the start (cIMU starts calibrated): W += sqrt(dt) N(0, 1)
    # at each IMU sample; the plant scales it by imu_gyro_bias_walk_dps_rts
    walk_rng = np.random.default_rng([cfg.seed, 0x77616C6B])
    walk = np.zeros(imu.NWALK)
    state = np.zeros(len(ctl.STATE))
    state[:3] = x[:3]  # the robot is told its start pose; odometry carries it from there
    u_rest = np.array([0.0, 0.0, nominal["knee_zero_ticks"], nominal["knee_zero_ticks"]])
    fifo = deque([u_rest] * (delay_periods + 1), maxlen=delay_periods + 1)
    u_applied = u_rest
    ticks_prev: np.ndarray | None = None
    # cIMU long after begin() on the still robot (calibrated, converged): the run starts there
    cimu = np.array(imu.cimu_settled_state(plant_robot, pitch=x[3] - slope))
    t_imu_us = last_imu_us = 0

    def imu_sample(xx, uu, t_us):
        nonlocal cimu, last_imu_us
        a, g = imu_raw(xx, uu, d, np.concatenate([rng.standard_normal(imu.NWHITE), walk]))
        cimu_n, rpy, gd, words = cimu_step(cimu, a, g, (t_us - last_imu_us) * 1e-6)
        cimu, last_imu_us = np.array(cimu_n).ravel(), t_us
        return (np.concatenate([np.array(rpy).ravel()[:2], np.array(gd).ravel()]),
                np.array(words).ravel()[0:3])

    imu_out, acc_out = imu_sample(x, u_applied, 0)
    t_imu_us = imu_us

    t_log = np.zeros(n_ctrl)
    truth_log = np.zeros((n_ctrl, len(TRUTH)))
    ref_log = np.zeros((n_ctrl, 3))
    tel_log = np.zeros((n_ctrl, len(ctl.TELEMETRY)))
    goal_log = np.zeros((n_ctrl, 4))
    sp_log = np.zeros((n_ctrl, 2))
    volt_log = np.zeros(n_ctrl)   # the supply the board reads
    x_log = np.zeros((n_ctrl, len(x)))
    wall0 = time.perf_counter()
    for k in range(n_ctrl):
        t = k * T
        while events and events[0][1]["at"] <= t + 1e-9:
            kind, vals = events.pop(0)
            if kind == "payload":  # the plant changes from this period on; its state stays
                plant_robot = plant_robot.with_overrides(
                    payload_overrides(plant_robot, vals["mass"], vals["height"]))
                sensors, truth_f, imu_raw, cimu_step, period, supply = plant_fns(plant_robot)
            else:
                knee_height = vals["height"]
        _imu_lag, wvel, wticks, kticks = (np.array(a).ravel() for a in
                                          sensors(x, u_applied, d, np.zeros(5)))
        dticks = np.zeros(2) if ticks_prev is None else wticks - ticks_prev
        ticks_prev = wticks
        if traj is not None:
            xr, yr, thr, vr, wr = traj.at(t)
            cmd = [1.0, 0.0, 0.0, knee_height, 1.0 if k == 0 else 0.0]
        else:                   # teleop: the setpoint, no reference
            xr = yr = thr = vr = wr = np.nan
            sp = cfg.step if t >= cfg.step_at else 0.0
            sp_log[k] = (sp, 0.0) if stepped[0] == "v" else (0.0, sp)
            cmd = [0.0, *sp_log[k], knee_height, 1.0 if k == 0 else 0.0]
        # the board's battery reading is the sagging supply (the core filters it); accData
        # is the accelerometer of the IMU library's last sample
        battery_v = float(supply(x, u_applied, d))
        sens = np.concatenate([imu_out, wvel, dticks, kticks, [battery_v], acc_out])
        ref_in = [0.0] * 6 if traj is None else [xr, yr, thr, vr, wr, 0.0]
        goal, state_n, tel = step(sens, state, ref_in, cmd, params)
        state = np.array(state_n).ravel()
        goal = np.array(goal).ravel()
        tr = np.array(truth_f(x, d)).ravel()
        t_log[k], truth_log[k], ref_log[k] = t, tr, (xr, yr, thr)
        tel_log[k], goal_log[k], volt_log[k] = np.array(tel).ravel(), goal, battery_v
        x_log[k] = x
        if abs(tr[3]) > np.radians(80):  # on the ground: nothing more to learn
            t_log, truth_log, ref_log = t_log[:k + 1], truth_log[:k + 1], ref_log[:k + 1]
            tel_log, goal_log, sp_log = tel_log[:k + 1], goal_log[:k + 1], sp_log[:k + 1]
            volt_log, x_log = volt_log[:k + 1], x_log[:k + 1]
            break
        fifo.append(goal)
        u_old, u_applied = u_applied, fifo[0]
        t0_us = k * sub * dt_us
        flag, dts = np.zeros(sub), np.zeros(sub)
        for i in range(sub):  # cIMU::update() when its period has passed (micros() >= next)
            t_us = t0_us + (i + 1) * dt_us
            if t_us >= t_imu_us:
                flag[i], dts[i] = 1.0, (t_us - last_imu_us) * 1e-6
                last_imu_us, t_imu_us = t_us, t_imu_us + imu_us
        nz = np.empty((imu.NRAW_NOISE, sub))
        nz[:imu.NWHITE] = rng.standard_normal((imu.NWHITE, sub))
        for i in range(sub):
            if flag[i]:
                walk += np.sqrt(dts[i]) * walk_rng.standard_normal(imu.NWALK)
            nz[imu.NWHITE:, i] = walk
        x_n, c_n, io, ao = period(x, cimu, imu_out, acc_out, u_old, u_applied, d, flag, dts,
                                  nz)
        x, cimu, imu_out, acc_out = (np.array(v).ravel() for v in (x_n, c_n, io, ao))
        if progress and k % 200 == 0:
            progress(t)
    wall = time.perf_counter() - wall0

    m = metrics.compute(t_log, truth_log[:, 3], truth_log[:, 4], truth_log[:, 0],
                        truth_log[:, 1], truth_log[:, 2], ref_log[:, 0], ref_log[:, 1],
                        ref_log[:, 2])
    odo = metrics.compute(t_log, truth_log[:, 3], truth_log[:, 4], *(
        tel_log[:, ctl.TELEMETRY.index(n)] for n in ("x", "y", "theta")),
        ref_log[:, 0], ref_log[:, 1], ref_log[:, 2])
    m["odometry_position_error_m"] = odo["final_position_error_m"]
    m["odometry_heading_error_deg"] = odo["final_heading_error_deg"]
    v_true, w_true = truth_log[:, TRUTH.index("v")], truth_log[:, TRUTH.index("yaw_rate")]
    if stepped:
        col = TRUTH.index(stepped[1])
        m.update(metrics.step_response(t_log, truth_log[:, col], step=cfg.step,
                                       step_at=cfg.step_at, pitch=truth_log[:, 3]))
        m.update(metrics.rate_errors(t_log, v_true, w_true, sp_log[:, 0], sp_log[:, 1],
                                     step_at=cfg.step_at))
    else:                       # the robot's speed and yaw rate against the reference's
        vw = np.array([traj.at(t)[3:5] for t in t_log]).reshape(-1, 2)
        m.update(metrics.rate_errors(t_log, v_true, w_true, vw[:, 0], vw[:, 1]))
    m["realtime_factor"] = float(t_log[-1] / wall) if wall > 0 else float("inf")
    # the battery over the run (hil/plant/battery.py): open-circuit voltage at the start and
    # after the charge drawn
    q = float(x[STATE.index("charge_ah")])
    m["battery_charge_ah"] = q
    m["battery_ocv_start_v"] = float(d[5])
    m["battery_ocv_end_v"] = float(battery.open_circuit_voltage(plant_robot, float(d[5]), q))
    # and the supply the board reads (sagging under the load), its first and last second
    sec = max(1, int(round(1.0 / T)))
    m["battery_supply_start_v"] = float(volt_log[:sec].mean())
    m["battery_supply_end_v"] = float(volt_log[-sec:].mean())
    return SimResult(t_log, truth_log, ref_log, tel_log, goal_log, m,
                     sp_log if stepped else None, x_log)



