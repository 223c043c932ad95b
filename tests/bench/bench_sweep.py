"""Robustness sweeps (balbot sweep): the envelope of issue 8 section 4 (examples/sweep.toml:
200 robots x circle/line/figure8, 30 s, nominal controller), the same for the LQR baseline
(added to build/controller_comparison.md), the run rate and the distributed engine's
overhead.

Keys:
- ``envelope_*``: examples/sweep.toml with its seed, every parameter today's plant has
  (``envelope_skipped_params``: the ones it lacks yet). P95 over the surviving runs.
- ``sweep_robot_seconds_per_s``: simulated robot-seconds per wall second, local engine, all
  cores, library already built (the run rate; RATE_ROBOTS robots, the median of
  RATE_TRIALS windows). ``sweep_single_run_robot_seconds_per_s``: the same jobs run one
  after another in this process (hil.batch.run_one, one core, no runner or engine), the
  median of RATE_TRIALS windows taken in turn with the sweep's (so both see the same load).
  ``sweep_parallel_efficiency``: sweep / (cores x single run), how close the sweep is to
  this machine's limit whatever its speed (1: every core runs robots all the time).
  ``sweep_plant_build_s``: what the envelope's wall time spent beyond running, per robot,
  on all cores: the plant parameters are given at run time (hil.plant.RUNTIME), so the 200
  robots share one library and this is that one build (when the sources changed) spread
  over them, plus the engine's start; ~0 when warm.
- ``sweep_engine_overhead``: wall time of the Dask LocalCluster / the local pool, same spec
  (RATE_ROBOTS robots), both engines started and warmed before the clock starts, timed in
  turn, best of OVERHEAD_TRIALS each.
- The envelope calibrates each robot's odometry first (examples/sweep.toml ``calibrate``:
  UMBmark as `balbot calibrate --truth`, hil/sweep/calibration.py), once per robot; the LQR
  sweep drives the same calibrated geometry. ``envelope_calibration_s_per_robot``: core
  seconds per robot's calibration (library built, RATE_ROBOTS robots again);
  ``envelope_p95_calib_error_*_m``: P95 of |calibrated - true| over the robots;
  ``envelope_calib_failed``: robots whose calibration did not finish (nominal geometry).
- Where one warm 30 s run's CPU goes (perf, issue 19; the sweep's track scenarios, -O3 LTO
  library): the plant's RK4 step ~52 % (its libm tanh / sin / cos included), the IMU's raw
  words + cIMU + noise ~10 %, sensors / supply / truth ~5 %, the firmware (control step,
  link, codec, poll) ~5 %, the world's loop and USB transport ~5 %, the Python host loop,
  telemetry decoding and the row (numpy included) ~15 %, kernel ~1 %. Once per process,
  not per run: the runner's start, the library copy + dlopen (hil/batch.py resets a loaded
  copy instead: was ~2 % CPU, ~4 % wall per run), each scenario's first track plan (CasADi).
  No Parquet here (no --out); the runner's pipe + pickles < 1 %. The C world is ~85 % of a
  run, so speed comes from the plant's arithmetic, not the host side.
- Cost: a few minutes on two cores (one library build of ~5 s when the sources changed,
  ~0.7-1.3 core-s per robot for the calibrations). The machine is shared: compare runs at
  similar load (os.getloadavg()).
"""

from __future__ import annotations

import os
import re
import statistics
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from balbot.hil.batch import run_one
from balbot.hil.sweep import calibration, run_sweep, summarize
from balbot.hil.sweep.engines import DaskEngine, LocalEngine
from balbot.hil.sweep.spec import load_spec

from balbot.paths import PACKAGE_ROOT

EXAMPLE = PACKAGE_ROOT / "examples" / "sweep.toml"
if not EXAMPLE.exists():                       # a checkout: examples/ is beside the package
    EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "sweep.toml"
RATE_ROBOTS = 20                               # x 3 scenarios x 30 s, warm
RATE_TRIALS = 5
OVERHEAD_TRIALS = 2
TABLE = Path("build/controller_comparison.md")


def _timed(spec: Any, engine: Any) -> tuple[list[dict[str, Any]], float]:
    t0 = time.perf_counter()
    rows = run_sweep(spec, engine)
    return rows, time.perf_counter() - t0


def throughput(sim_s: float, sweep_walls: list[float], single_walls: list[float],
               cores: int) -> dict[str, float]:
    """The run-rate figures from windows of ``sim_s`` robot-seconds each: the sweep's on
    all ``cores``, the single run's on one; medians, not the best (a quiet moment of a
    shared machine is not its speed)."""
    sweep = sim_s / statistics.median(sweep_walls)
    single = sim_s / statistics.median(single_walls)
    return {"sweep_robot_seconds_per_s": round(sweep, 1),
            "sweep_single_run_robot_seconds_per_s": round(single, 1),
            "sweep_parallel_efficiency": round(sweep / (cores * single), 3)}


def _single_runs(jobs: list[Any]) -> tuple[list[dict[str, Any]], float]:
    t0 = time.perf_counter()
    rows = [run_one(j) for j in jobs]
    return rows, time.perf_counter() - t0


def _table_section(by: dict[str, dict[str, Any]], calibrated: str = "") -> str:
    lines = ["## Robustness envelope (issue 8 section 4, emulator: C firmware + plant)", "",
             f"{by['smc']['robots']} robots from examples/sweep.toml (seed "
             f"{by['smc']['seed']}), 30 s each; P95 over the runs that stayed up.",
             *([calibrated] if calibrated else []), "",
             "| controller | scenario | survival | P95 true error [mm] |", "|---|---|---|---|"]
    for c, s in by.items():
        for name, sc in s["per_scenario"].items():
            p95 = sc["p95_true_error_m"]
            lines.append(f"| {c.upper()} | {name} | {100 * sc['survival_rate']:.1f} % | "
                         f"{'-' if p95 is None else f'{1000 * p95:.2f}'} |")
    skipped = ", ".join(by["smc"]["skipped_parameters"]) or "none"
    lines += ["", f"Not yet in the plant (not drawn): {skipped}.", ""]
    return "\n".join(lines)


def run() -> dict[str, Any]:
    spec = load_spec(EXAMPLE)
    cores = os.cpu_count() or 1
    out: dict[str, Any] = {}
    cal: dict[int, dict[str, Any]] = {}
    with LocalEngine(cores) as eng:
        t0 = time.perf_counter()
        if spec.calibrate:          # once per robot; run_sweep then finds them cached
            cal = calibration.calibrations(spec.jobs(), eng, spec.time_limit_s, spec.retries)
        cal_wall = time.perf_counter() - t0
        rows, wall = _timed(spec, eng)
        s = summarize(spec, rows)
        lqr_spec = replace(spec, controller="lqr")
        lqr = summarize(lqr_spec, run_sweep(lqr_spec, eng))
        # the run rate with the library built and the runners warm: the first RATE_ROBOTS
        # robots again, RATE_TRIALS windows of the sweep and of the same (calibrated) jobs
        # in this process, in turn (a few seconds each on a shared machine)
        small = spec.with_robots(RATE_ROBOTS)
        jobs = small.jobs()
        if spec.calibrate:          # cached above: the jobs the sweep runs
            jobs = calibration.apply(jobs, calibration.calibrations(
                jobs, eng, spec.time_limit_s, spec.retries))
        sweep_walls, single_walls = [], []
        for _ in range(RATE_TRIALS):
            rows_small, w = _timed(small, eng)
            sweep_walls.append(w)
            single_rows, w = _single_runs(jobs)
            single_walls.append(w)
        if any(a[k] != b[k] and a[k] == a[k] for a, b in zip(rows_small, single_rows,
                                                               strict=True)
               for k in b.keys() & a.keys()):
            raise RuntimeError("the single runs' rows differ from the sweep's")
        wall_small = statistics.median(sweep_walls)
        cal_cpu = 0.0
        if spec.calibrate:          # the calibrations' own cost, library built
            calibration._CACHE.clear()
            t1 = time.perf_counter()
            calibration.calibrations(small.jobs(), eng, spec.time_limit_s, spec.retries)
            cal_cpu = (time.perf_counter() - t1) * cores / RATE_ROBOTS
    sim_s = sum(r["sim_s"] for r in rows_small)
    run_cpu = wall_small * cores / len(rows_small)
    out.update(
        envelope_robots=spec.robots,
        envelope_runs=len(rows),
        envelope_survival_rate=round(s["survival_rate"], 4),
        envelope_p95_true_error_m=s["percentiles"]["final_position_error_m"]["p95"],
        envelope_p95_odometry_error_m=s["percentiles"]["odometry_position_error_m"]["p95"],
        envelope_skipped_params=",".join(spec.skipped),
        envelope_wall_s=round(wall, 1),
        envelope_lqr_survival_rate=round(lqr["survival_rate"], 4),
        envelope_lqr_p95_true_error_m=lqr["percentiles"]["final_position_error_m"]["p95"],
        **throughput(sim_s, sweep_walls, single_walls, cores),
        # what the envelope's wall time spent beyond running: building the 200 plants
        sweep_plant_build_s=round(max(0.0, cal_wall + wall - run_cpu * len(rows) / cores
                                      - cal_cpu * spec.robots / cores)
                                  * cores / spec.robots, 2),
    )
    if spec.calibrate:
        def p95(keys: tuple[str, ...]) -> float:
            v = [abs(c[k]) for c in cal.values() for k in keys if c["calib_status"] == "ok"]
            return float(np.percentile(v, 95)) if v else float("nan")

        out.update(
            envelope_calibrated=True,
            envelope_calib_failed=sum(c["calib_status"] != "ok" for c in cal.values()),
            envelope_calibration_s_per_robot=round(cal_cpu, 3),
            envelope_p95_calib_error_radius_m=p95(("calib_error_radius_left_m",
                                                   "calib_error_radius_right_m")),
            envelope_p95_calib_error_half_track_m=p95(("calib_error_half_track_m",)))
    # steady state: both engines warmed first (runners started, trajectories built in them),
    # then timed in turn, best of OVERHEAD_TRIALS each (the machine is shared: a neighbour's
    # burst during one engine's few seconds would decide the ratio otherwise)
    warm = spec.with_robots(cores)
    local_walls, dask_walls = [], []
    with LocalEngine(cores) as eng:
        run_sweep(warm, eng)
        dask = DaskEngine(cores)
        try:
            run_sweep(warm, dask)
            for _ in range(OVERHEAD_TRIALS):
                local_walls.append(_timed(small, eng)[1])
                dask_walls.append(_timed(small, dask)[1])
        finally:
            dask.close()
    out["sweep_engine_overhead"] = round(min(dask_walls) / min(local_walls), 3)
    TABLE.parent.mkdir(parents=True, exist_ok=True)
    old = TABLE.read_text() if TABLE.exists() else ""
    old = re.sub(r"\n?## Robustness envelope.*", "", old, flags=re.S)
    note = ""
    if spec.calibrate:
        er, eb = (1e3 * out[f"envelope_p95_calib_error_{k}_m"] for k in ("radius", "half_track"))
        note = (f"Odometry geometry calibrated per robot first (UMBmark as `balbot calibrate"
                f" --truth`; P95 |error| radius {er:.3f} mm, half-track {eb:.3f} mm); both"
                f" controllers drive the same calibrated robots and scenarios.")
    TABLE.write_text(old.rstrip() + ("\n\n" if old else "") +
                     _table_section({"smc": s, "lqr": lqr}, note))
    print(f"   (sweep bench: {time.perf_counter() - t0:.0f} s)")
    return out
