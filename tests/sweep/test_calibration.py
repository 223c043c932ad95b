"""`[sweep] calibrate = true`: each drawn robot is calibrated by UMBmark (balbot calibrate's
procedure and formulas, end points from the plant's truth) on the C firmware + plant before
its runs, once, and its runs drive the calibrated odometry geometry (issue 8 sections 3, 4)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from balbot.codegen.robot import load
from balbot.hil.batch import run_one
from balbot.hil.sweep import calibration, replay_command, run_sweep
from balbot.hil.sweep.engines import InProcess, LocalEngine
from balbot.hil.sweep.spec import SpecError, parse_spec

pytestmark = pytest.mark.hil
ROBOT = load()
# the robot of tests/hil/test_calibrate.py: left wheel 1 % larger, 3 % wider
WARPED = {"wheel_radius_left": ROBOT["wheel_radius"] * 1.01,
          "half_track": ROBOT["half_track"] * 1.03}


def _spec(calibrate: bool, robots: int = 1, **extra: Any) -> Any:
    return parse_spec({
        "sweep": {"robots": robots, "seed": 3, "duration": 30.0, "calibrate": calibrate},
        "scenario": [{"name": "circle", "trajectory": "circle"}],
        "plant": {k: {"dist": "fixed", "value": v} for k, v in WARPED.items()}, **extra,
    }, Path("cal.toml"))


class Counting(InProcess):
    def __init__(self) -> None:
        self.jobs: list[Any] = []

    def run(self, jobs, timeout, retries, on_done=None):
        self.jobs += jobs
        return super().run(jobs, timeout, retries, on_done)


def test_the_spec_option_is_validated() -> None:
    with pytest.raises(SpecError, match=r"\[sweep\] calibrate: expected true or false"):
        parse_spec({"sweep": {"calibrate": "yes"}, "scenario": [{"name": "a",
                                                                  "trajectory": "line"}]})
    with pytest.raises(SpecError, match="the calibration sets the odometry geometry"):
        _spec(True, params={"odo_half_track": 0.1})
    assert _spec(True).calibrate and not _spec(False).calibrate


def test_umbmark_finds_the_warped_robot_s_geometry() -> None:
    """The oracle is the plant's own geometry (0.101 m left, 0.100 m right, 0.103 m
    half-track). Tolerance 0.1 % of each: over the 200 robots of examples/sweep.toml the
    P95 residual is 0.024 mm of radius and 0.022 mm of half-track (2.4e-4, bench
    envelope_p95_calib_error_*_m), so 4x that; UMBmark's second pass corrects 0.28 deg per
    turn here, its first-order residual after it is of order 1e-5."""
    row = run_one(calibration.calibration_job(WARPED, seed=1, robot=0))
    assert row["calib_status"] == "ok"
    assert row["odo_radius_left"] == pytest.approx(0.101, rel=1e-3)
    assert row["odo_radius_right"] == pytest.approx(0.100, rel=1e-3)
    assert row["odo_half_track"] == pytest.approx(0.103, rel=1e-3)
    assert row["calib_error_half_track_m"] == pytest.approx(row["odo_half_track"] - 0.103,
                                                            abs=1e-12)
    # deterministic: the same job gives the same bytes
    assert run_one(calibration.calibration_job(WARPED, seed=1, robot=0)) == row


def test_the_calibrated_sweep_drives_the_circle_within_a_centimetre() -> None:
    """Issue 8 section 3 in the sweep: uncalibrated the odometry is happy and the true 30 s
    circle is off by centimetres; calibrated, the true error is below 1 cm. Each robot is
    calibrated once, and a second sweep of the same robots (the LQR comparison, a tune
    trial) reuses it."""
    calibration._CACHE.clear()
    raw = run_sweep(_spec(False), InProcess())[0]
    assert raw["odometry_position_error_m"] < 0.01 < 0.05 < raw["final_position_error_m"]
    eng = Counting()
    spec = _spec(True, robots=2)
    rows = run_sweep(spec, eng)
    cal_jobs = [j for j in eng.jobs if j.scenario.kind == calibration.KIND]
    assert len(cal_jobs) == 2 and len(eng.jobs) == 4
    for r in rows:
        assert not r["fell"] and r["calib_status"] == "ok"
        assert r["final_position_error_m"] < 0.01
        assert r["odo_half_track"] == pytest.approx(0.103, rel=1e-3)
        assert abs(r["calib_error_half_track_m"]) < 1e-4
    run_job = next(j for j in eng.jobs if j.scenario.kind == "track")
    assert run_job.params["odo_half_track"] == rows[0]["odo_half_track"]
    eng.jobs.clear()
    run_sweep(spec.with_seed(spec.seed), eng)
    assert all(j.scenario.kind != calibration.KIND for j in eng.jobs)
    # the replay line carries the calibrated geometry
    assert f"odo_half_track={rows[0]['odo_half_track']!r}" in replay_command(rows[0], spec)


def test_the_local_pool_calibrates_as_in_process() -> None:
    """Reproducible whatever the engine: runner processes give the same calibration."""
    calibration._CACHE.clear()
    spec = _spec(True, robots=2)
    jobs = spec.jobs()
    here = calibration.calibrations(jobs, InProcess(), 120.0, 0)
    calibration._CACHE.clear()
    with LocalEngine(2) as eng:
        pool = calibration.calibrations(jobs, eng, 120.0, 0)
    for i in here:
        for k in calibration.ROW_KEYS:
            a, b = here[i][k], pool[i][k]
            assert a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))
