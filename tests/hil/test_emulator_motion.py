"""The emulated robot driven by the host code: teleop, trajectory tracking (`balbot track`
against `balbot sim`, measured from ground truth and from telemetry) and knee levelling."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from balbot.codegen.robot import load
from balbot.common import metrics
from balbot.common import protocol as P
from balbot.hil.sim import SimConfig, simulate
from balbot.hil.trajectories import make
from balbot.host.track import track

from tests.hil.harness import Session

pytestmark = pytest.mark.hil
ROBOT = load()


def test_teleop_setpoints_move_the_robot_and_it_stays_up(session) -> None:
    s: Session = session(seed=2)
    robot = s.connect()
    s.call(robot.set_mode, "teleop")
    start = s.records()[-1]
    s.run(3.0, each=lambda t: robot.send_setpoint(0.3, 0.0), period_s=0.02)
    mid = s.records()[-1]
    s.run(3.0, each=lambda t: robot.send_setpoint(0.0, 1.0), period_s=0.02)
    end = s.records()[-1]
    assert mid["x"] - start["x"] > 0.6 and abs(mid["v"] - 0.3) < 0.05
    assert abs(mid["y"]) < 0.05
    assert end["yaw"] - mid["yaw"] > 2.0 and abs(end["v"]) < 0.05
    recs = [r for r in s.records() if r["t_us"] >= start["t_us"]]
    assert max(abs(r["pitch"]) for r in recs) < math.radians(10)
    tel = s.drain()[-1]
    assert tel["mode"] == P.Mode.TELEOP and not tel["faults"]
    # odometry (telemetry) agrees with the ground truth
    assert abs(tel["x"] - s.record_at(tel["t_us"])["x"]) < 0.02


def _truth_metrics(s: Session, log: list[dict[str, Any]]) -> dict[str, Any]:
    """The track run's metrics from ground truth, against the same reference points."""
    by_t = {r["t_us"]: r for r in s.records()}
    rows = [(tel, by_t[tel["t_us"]]) for tel in log if tel["t_us"] in by_t]
    assert len(rows) >= 0.95 * len(log)
    cols = {k: np.array([tr[k] for _, tr in rows]) for k in ("pitch", "roll", "x", "y", "yaw")}
    ref = {k: np.array([tel[k] for tel, _ in rows]) for k in ("t", "x_ref", "y_ref", "theta_ref")}
    return metrics.compute(ref["t"], cols["pitch"], cols["roll"], cols["x"], cols["y"],
                           cols["yaw"], ref["x_ref"], ref["y_ref"], ref["theta_ref"])


@pytest.mark.parametrize("name", ["circle", "line"])
def test_track_reaches_the_accuracy_of_the_offline_simulation(session, name: str) -> None:
    duration = 30.0
    sim = simulate(SimConfig(trajectory=name, duration=duration)).metrics
    s: Session = session(seed=5)
    robot = s.connect()
    seen: dict[str, int] = {}

    def progress(t: float, tel: dict[str, Any]) -> None:
        seen["t_us"] = tel["t_us"]

    res = s.call(track, robot, make(name, ROBOT, duration=duration + 2.0), duration,
                 progress=progress, gate=lambda: seen.get("t_us"), wall_timeout=600.0)
    tel_m, truth_m = res.metrics, _truth_metrics(s, res.telemetry)
    report = {"sim": sim, "hil_telemetry": tel_m, "hil_truth": truth_m,
              "starved_frames": res.starved_frames}
    print(json.dumps(report, indent=1))
    assert not res.stopped_early and res.starved_frames == 0
    for m in (sim, tel_m, truth_m):
        assert not m["fell"], report
        assert m["final_pitch_deg"] < 1.0, report
        assert m["final_position_error_m"] < 0.01, report
    # telemetry (odometry) and ground truth tell the same story
    assert abs(tel_m["final_position_error_m"] - truth_m["final_position_error_m"]) < 0.005
    # the robot's own pitch estimate (attitude block on the raw accelerometer 0.1 m above the
    # axle) against the true pitch: 0.3 deg on the ideal IMU, ~0.35 deg on the realistic one
    assert abs(tel_m["final_pitch_deg"] - truth_m["final_pitch_deg"]) < 0.5
    assert abs(tel_m["max_pitch_deg"] - truth_m["max_pitch_deg"]) < 1.0


def _track_argv(port: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "balbot.cli.main", "track", "--port", port,
            "--trajectory", "line", "--rate", "20", "--lookahead", "0.6", *extra]


def test_the_balbot_track_command_runs_against_the_emulator(session) -> None:
    """The CLI end to end (its own process), in lockstep with the host's progress: a short
    line."""
    s: Session = session(seed=1)
    r = s.host_process(_track_argv(s.emu.port, "--duration", "4"))
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    assert not m["fell"] and m["samples"] >= 150
    end = s.truth.snapshot()
    assert end["x"] > 0.7 and abs(end["pitch"]) < math.radians(5)


def test_knee_levelling_keeps_the_body_level_over_a_3cm_step_under_one_wheel(session) -> None:
    s: Session = session(seed=6, faults=["step:side=left"])
    robot = s.connect()
    s.call(robot.set_mode, "teleop")
    # 0.2 m/s: the left wheel meets the step after step_distance, climbs it over step_ramp
    s.run(9.0, each=lambda t: robot.send_setpoint(0.2, 0.0), period_s=0.02)
    recs = s.records()
    climbed = [r for r in recs if r["x"] > ROBOT["step_distance"] + ROBOT["step_ramp"] + 0.1]
    assert climbed, "the robot never got past the step"
    # < 4 deg (was < 1): the knees level cIMU's Madgwick roll, which reads the knees' own
    # lateral accelerations at the board 0.1 m above the axle (tests/sim: 3.4 deg; < 1 deg
    # with the accelerometer at the axle)
    assert max(abs(math.degrees(r["roll"])) for r in recs) < 4.0
    knees = s.drain()[-1]
    # the left leg shortened (or the right lengthened) by about the step height
    assert abs(knees["knee_l"] - knees["knee_r"]) > 0.1
    assert max(abs(r["pitch"]) for r in recs) < math.radians(10)


def test_a_fall_during_balbot_track_ends_with_metrics_and_the_robot_switched_off(
        session, tmp_path: Path) -> None:
    """The real firmware refuses mode balance to a fallen robot: the run still ends with
    its metrics (fell, exit 1, --json written) and the robot in idle (torque off).

    The push is timed by the host's own progress, not the wall clock: 2.5 s of robot time
    after `balbot track` armed the robot (the first truth record with the wheel torque on),
    i.e. well inside the 6 s run, however late the host process got going."""
    s: Session = session(seed=1)
    out = tmp_path / "fall.json"
    pushed: dict[str, int] = {}

    def push_after_arming(sess: Session) -> None:
        if pushed:
            return
        armed = [r for r in sess.records() if all(r["torque_enable"][:2])]
        if armed:
            at = armed[0]["t_us"] * 1e-6 + 2.5
            assert sess.truth.fault(f"push:force=80,duration=0.15,at={at:.3f}")["ok"]
            pushed["at_us"] = int(at * 1e6)

    r = s.host_process(_track_argv(s.emu.port, "--duration", "6", "--json", str(out)),
                       each=push_after_arming)
    assert pushed, "the robot was never armed"
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr and "error" not in r.stderr, r.stderr
    assert "stopped early: fell" in r.stderr and "mode idle" in r.stderr, r.stderr
    m = json.loads(out.read_text())
    assert m["fell"] is True and json.loads(r.stdout) == m
    end = s.truth.snapshot()
    assert abs(end["pitch"]) > math.radians(30)
