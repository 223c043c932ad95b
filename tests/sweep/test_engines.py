"""The engines: the same rows with the local pool and a real Dask LocalCluster; a runner
or Dask worker killed by its PID mid-sweep is retried; a run over its time limit is
stopped and reported."""

from __future__ import annotations

import math
import os
import signal
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from balbot.hil.lockstep import Job, Scenario
from balbot.hil.sweep import run_sweep
from balbot.hil.sweep.engines import DaskEngine, LocalEngine
from balbot.hil.sweep.spec import parse_spec

pytestmark = pytest.mark.hil

SPEC = parse_spec({
    "sweep": {"robots": 3, "seed": 5, "duration": 3.0, "time_limit_s": 60},
    "scenario": [{"name": "circle", "trajectory": "circle"},
                 {"name": "yaw", "paper": "yaw_step", "duration": 3.0}],
    "plant": {"body_mass": {"dist": "uniform", "rel": 0.3},
              "actuation_latency": {"dist": "uniform", "low": 0.005, "high": 0.02}},
}, Path("engines.toml"))


def same(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> bool:
    def eq(x: Any, y: Any) -> bool:
        return x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))
    return len(a) == len(b) and all(eq(x[k], y[k]) for x, y in zip(a, b, strict=True)
                                    for k in x if k != "attempts")


@pytest.fixture(scope="module")
def local_rows() -> list[dict[str, Any]]:
    with LocalEngine(2) as eng:
        rows = run_sweep(SPEC, eng)
    assert all(r["status"] == "ok" for r in rows), rows
    return rows


def test_local_rows_cover_every_pair_in_order(local_rows) -> None:
    assert [(r["robot"], r["scenario"]) for r in local_rows] == [
        (i, s) for i in range(3) for s in ("circle", "yaw")]
    assert all(1.82 <= r["body_mass"] <= 3.38 for r in local_rows)   # 2.6 kg +-30 %


def test_a_runner_killed_mid_sweep_is_retried_and_the_rows_do_not_change(local_rows) -> None:
    killed: list[int] = []
    with LocalEngine(2) as eng:
        def kill_one(_i: int, _row: dict[str, Any]) -> None:
            busy = eng.pids(busy=True)           # a runner in the middle of a run
            if not killed and busy:
                os.kill(busy[0], signal.SIGKILL)
                killed.append(busy[0])

        rows = run_sweep(SPEC, eng, progress=kill_one)
    assert killed and all(r["status"] == "ok" for r in rows)
    assert sum(r["attempts"] for r in rows) > len(rows)       # one run went twice
    assert same(rows, local_rows)


def test_a_run_over_its_time_limit_is_stopped_and_reported() -> None:
    # The limit is wall time (a hang guard), so it must be far from both runs on a loaded
    # machine: the long run (10 h of robot time) needs >= 30 s of wall at the fastest, the
    # short one (with the replacement runner's start-up) a few seconds even under load.
    long = Job(Scenario("long", "line", duration=36_000.0))
    short = Job(Scenario("short", "line", duration=1.0))
    with LocalEngine(1) as eng:
        rows = eng.run([long, short], timeout=15.0, retries=2)
    assert rows[0]["status"].startswith("timeout") and rows[0]["attempts"] == 1
    assert rows[1]["status"] == "ok" and not rows[1]["fell"]


@pytest.fixture(scope="module")
def dask_engine():
    from distributed import LocalCluster

    # a real dask.distributed cluster of 2 worker processes, reached by its address as
    # `balbot sweep --engine dask --address ...` reaches one
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        eng = DaskEngine(address=cluster.scheduler_address)
        yield eng
        eng.close()


def test_dask_gives_the_same_rows_as_the_local_pool(dask_engine, local_rows) -> None:
    assert same(run_sweep(SPEC, dask_engine), local_rows)


def test_a_dask_worker_killed_mid_sweep_is_retried(dask_engine, local_rows) -> None:
    killed: list[int] = []

    def kill_one(_i: int, _row: dict[str, Any]) -> None:
        if not killed:
            pid = next(iter(dask_engine.worker_pids().values()))
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    rows = run_sweep(SPEC, dask_engine, progress=kill_one)
    assert killed and all(r["status"] == "ok" for r in rows), [r["status"] for r in rows]
    assert same(rows, local_rows)


def test_dask_calibrates_each_robot_as_the_local_pool(dask_engine) -> None:
    """`[sweep] calibrate = true`: the calibration jobs (one per robot) and the runs on the
    calibrated geometry give the same rows on Dask as on the local pool."""
    from balbot.hil.sweep import calibration

    spec = replace(SPEC, calibrate=True, robots=2)
    calibration._CACHE.clear()
    with LocalEngine(2) as eng:
        local = run_sweep(spec, eng)
    calibration._CACHE.clear()           # not reused from the local sweep
    rows = run_sweep(spec, dask_engine)
    assert all(r["calib_status"] == "ok" and r["status"] == "ok" for r in rows)
    assert same(rows, local)
