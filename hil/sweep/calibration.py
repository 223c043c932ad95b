"""UMBmark odometry calibration of a drawn robot, in process (`[sweep] calibrate = true`).

Before a robot's scenario runs, it is calibrated the way `balbot calibrate --truth` does it
on the emulator (cli/commands/calibrate.py, its defaults): per pass a straight leg out (the
scale UMBmark cannot see: true over odometry length) and back, then the square clockwise and
counter-clockwise, the end errors from the plant's truth (common/umbmark.py's ``end_error``),
the corrected geometry by ``umbmark`` and set as the live odometry parameters for the next
pass; two passes (UMBmark is first order). The square, speeds, pacing (20 points/s, 0.6 s
lookahead) and formulas are the CLI's; the robot is the C firmware + plant of the sweep
(hil/batch.py's world, in lockstep), so the residual is the calibration's own: sensor noise,
encoder quantisation, the balancing robot's sway, UMBmark's small-error assumptions.

The calibration is a property of the robot, not of the controller under test: it runs with
the firmware's defaults (the nominal SMC, default gains; ``[params]`` and tuned gains are
not applied), once per robot (a job of its own, before that robot's scenario jobs), from
the robot's plant parameters and noise seed only -- so it is the same on every engine, and
the LQR comparison and every `balbot tune` trial drive the same calibrated geometry (cached
in the driver process by plant and seed).
"""

from __future__ import annotations

import functools
import math
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

from balbot.codegen.robot import Robot
from balbot.common import protocol as P
from balbot.common.metrics import FALL_DEG
from balbot.common.umbmark import (
    PARAM_NAMES,
    REST_MAX_S,
    REST_WINDOW_S,
    Geometry,
    at_rest,
    end_error,
    square_profile,
    umbmark,
)
from balbot.hil.lockstep import HOST_PERIOD_US, Job, Scenario, StreamHost
from balbot.hil.plant import ground
from balbot.hil.plant.imu import boot_us

__all__ = ["KIND", "SIDE", "SPEED", "TURN_RATE", "PASSES", "calibration_job", "calibrate",
           "true_geometry", "ROW_KEYS", "apply", "calibrations",
           "PARAM_NAMES"]

KIND = "calibrate"               # hil/batch.py's run_one hands jobs of this kind to calibrate()
# `balbot calibrate` defaults (--side, --speed, --turn-rate, --passes with --truth, --runs)
SIDE, SPEED, TURN_RATE, PASSES, RUNS = 1.0, 0.2, 0.5, 2, 1
RATE_HZ, LOOKAHEAD_S, LEAD_S = 20.0, 0.6, 0.1   # as the CLI streams its runs
#: what a calibration adds to each of its robot's rows
ROW_KEYS = (*PARAM_NAMES, "calib_error_radius_left_m", "calib_error_radius_right_m",
            "calib_error_half_track_m", "calib_status")


def calibration_job(plant: dict[str, float], seed: int, robot: int) -> Job:
    return Job(Scenario("umbmark", "", KIND, 0.0), dict(plant), seed, "smc", {}, robot)


def true_geometry(plant: Robot) -> Geometry:
    """The plant's real wheel radii and half-track (what UMBmark should find)."""
    r_l, r_r = ground.wheel_radii(plant)
    return Geometry(float(r_l), float(r_r), float(plant["half_track"]))


@functools.lru_cache(maxsize=8)
def _profile(rows: tuple[tuple[float, float, float], ...], _nominal_digest: str) -> Any:
    """The (t, v, w) profile as the CLI builds it: a CSV file through hil/trajectories
    (``_nominal_digest``: only the cache's key, as the profile depends on the robot)."""
    from balbot.codegen.robot import load
    from balbot.hil.trajectories import make

    with tempfile.TemporaryDirectory() as td:
        path = Path(td) / "run.csv"
        path.write_text("t,v,w\n" + "".join(f"{t!r},{v!r},{w!r}\n" for t, v, w in rows))
        return make(str(path), load(), duration=rows[-1][0] + 1.0)


class CalibrationFailed(RuntimeError):
    pass


class _Session:
    """One powered-on robot driven by profiles, as `balbot calibrate` drives its robot."""

    def __init__(self, world: Any, nominal: Robot) -> None:
        self.world, self.nominal = world, nominal
        self.host = StreamHost(world)
        self.ids = {p.name: i for i, p in enumerate(nominal.tunables())}
        self.t = boot_us(nominal) + 10_000
        self.host.step_to(self.t)
        self.t += int(1e6 * nominal["att_settle_s"]) + 50_000
        self.host.step_to(self.t)
        self.host.send(P.ModeMsg(mode=P.Mode.BALANCE, controller=0))
        self.step(500_000)                      # balance in place first (as the sweep does)

    def step(self, dt_us: int) -> list[Any]:
        new: list[Any] = []
        end = self.t + dt_us
        while self.t < end:
            self.t += HOST_PERIOD_US
            new += self.host.step_to(self.t)
            self.host.send(P.HeartbeatMsg(host_time_ms=self.t // 1000))
        return new

    def set_params(self, params: dict[str, float]) -> None:
        for name, value in params.items():
            self.host.send(P.ParamSetMsg(id=self.ids[name], value=float(value)))
        self.step(HOST_PERIOD_US)

    def odometry(self) -> tuple[float, float, float]:
        m = self.host.tel[-1]
        return float(m.x), float(m.y), float(m.theta)

    def truth(self) -> tuple[float, float, float]:
        tr = self.world.snapshot().truth
        return float(tr[0]), float(tr[1]), float(tr[2])

    def drive(self, rows: list[tuple[float, float, float]]) -> tuple[float, float, float]:
        """host/track.py's track() in lockstep, then mode balance; the odometry pose."""
        from balbot.common.pacing import Pacer, from_pose

        duration = rows[-1][0]
        traj = _profile(tuple(rows), self.nominal.digest())
        now_ms = self.t // 1000
        pacer = Pacer(from_pose(traj.at, self.odometry()), now_ms + round(1000 * LEAD_S),
                      duration, RATE_HZ, LOOKAHEAD_S)
        send = self.host.send
        for pt in pacer.due(now_ms):
            send(P.TrajPointMsg(t_ms=pt[0], x=pt[1], y=pt[2], theta=pt[3], v=pt[4], w=pt[5]))
        send(P.ModeMsg(mode=P.Mode.TRACK, controller=0))
        fall = math.radians(FALL_DEG)
        beat_ms = -1 << 40
        while not pacer.finished(now_ms):
            self.t += HOST_PERIOD_US
            new = self.host.step_to(self.t)
            now_ms = self.t // 1000
            if any(m.faults & P.Fault.TILT or abs(m.pitch) > fall for m in new):
                raise CalibrationFailed(f"fell at robot time {self.t * 1e-6:.2f} s")
            for pt in pacer.due(now_ms):
                send(P.TrajPointMsg(t_ms=pt[0], x=pt[1], y=pt[2], theta=pt[3], v=pt[4],
                                    w=pt[5]))
            if now_ms - beat_ms >= 100:
                send(P.HeartbeatMsg(host_time_ms=now_ms))
                beat_ms = now_ms
        send(P.ModeMsg(mode=P.Mode.BALANCE, controller=0))
        self.step(HOST_PERIOD_US)
        # the end point once the robot has stopped (common/umbmark.py REST_*), as the CLI
        before, waited = self.odometry(), 0.0
        while waited < REST_MAX_S:
            self.step(int(REST_WINDOW_S * 1e6))
            waited += REST_WINDOW_S
            if at_rest(before, now := self.odometry()):
                break
            before = now
        return self.odometry()


def calibrate(world: Any, nominal: Robot, job: Job) -> dict[str, Any]:
    """The calibration job's row: the calibrated geometry (PARAM_NAMES), its error against
    the plant's true geometry, per-pass UMBmark numbers, ``calib_status`` ("ok" or why not:
    then the odometry keeps its nominal geometry), ``sim_s``."""
    plant = nominal.with_overrides(job.plant)
    true = true_geometry(plant)
    s = _Session(world, nominal)
    t_start = s.t
    geo = Geometry(*(nominal[n] for n in PARAM_NAMES))
    passes: list[dict[str, float]] = []
    status = "ok"
    try:
        leg = [(0.0, SPEED, 0.0), (SIDE / SPEED, 0.0, 0.0), (SIDE / SPEED + 1.0, 0.0, 0.0)]
        for _k in range(PASSES):
            o0, t0 = s.odometry(), s.truth()
            o1 = s.drive(leg)
            t1 = s.truth()
            scale = (math.hypot(t1[0] - t0[0], t1[1] - t0[1]) /
                     math.hypot(o1[0] - o0[0], o1[1] - o0[1]))
            s.drive([(t, -v, w) for t, v, w in leg])
            errors: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
            for _r in range(RUNS):
                for cw in (True, False):
                    o_start, s_start = s.odometry(), s.truth()
                    o_end = s.drive(square_profile(SIDE, SPEED, TURN_RATE, cw))
                    errors[cw].append(end_error(s_start, s.truth(), o_start, o_end))
            res = umbmark(errors[True], errors[False], SIDE, geo, scale)
            geo = res.geometry
            s.set_params(geo.as_params())
            passes.append({"alpha_deg": math.degrees(res.alpha),
                           "beta_deg": math.degrees(res.beta), "scale": scale})
    except (CalibrationFailed, ValueError, ZeroDivisionError) as exc:
        status = f"failed: {exc}"
        geo = Geometry(*(nominal[n] for n in PARAM_NAMES))
    row: dict[str, Any] = dict(geo.as_params())
    row.update(calib_error_radius_left_m=geo.radius_left - true.radius_left,
               calib_error_radius_right_m=geo.radius_right - true.radius_right,
               calib_error_half_track_m=geo.half_track - true.half_track,
               calib_status=status, passes=passes, sim_s=(s.t - t_start) * 1e-6)
    return row


# --- the driver side: once per robot, before its scenario jobs ------------------------------
_CACHE: dict[tuple[Any, ...], dict[str, Any]] = {}


def _key(job: Job) -> tuple[Any, ...]:
    return (tuple(sorted(job.plant.items())), job.seed)


def calibrations(jobs: list[Job], engine: Any, time_limit_s: float, retries: int
                 ) -> dict[int, dict[str, Any]]:
    """The calibration of every robot in ``jobs`` (by robot index), on ``engine``; robots
    calibrated before in this process (same plant and seed) are not driven again. A
    calibration without a result (timeout, lost) leaves the nominal geometry, with its
    status."""
    robots: dict[int, Job] = {}
    for j in jobs:
        robots.setdefault(j.robot, calibration_job(j.plant, j.seed, j.robot))
    todo = [cj for cj in robots.values() if _key(cj) not in _CACHE]
    if todo:
        for cj, res in zip(todo, engine.run(todo, time_limit_s, retries, None), strict=True):
            if "calib_status" not in res:          # the engine's failure row
                res = {"calib_status": f"failed: {res.get('status', 'no result')}"}
            _CACHE[_key(cj)] = res
    return {i: _CACHE[_key(cj)] for i, cj in robots.items()}


def apply(jobs: list[Job], cal: dict[int, dict[str, Any]]) -> list[Job]:
    """Each job with its robot's calibrated geometry as live parameters (after the spec's)."""
    out = []
    for j in jobs:
        c = cal[j.robot]
        geo = {n: c[n] for n in PARAM_NAMES if n in c}
        out.append(replace(j, params={**j.params, **geo}))
    return out


def row_values(c: dict[str, Any], nominal: Robot) -> dict[str, Any]:
    """The ROW_KEYS of a robot's calibration (nominal geometry, NaN errors if it failed)."""
    nan = float("nan")
    return {k: c.get(k, nominal[k] if k in PARAM_NAMES else
                     ("failed" if k == "calib_status" else nan)) for k in ROW_KEYS}
