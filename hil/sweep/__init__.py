"""Robustness sweeps: every (robot, scenario) pair of a spec through the C firmware + plant.

    spec = load_spec("examples/sweep.toml").with_robots(20)
    with make_engine("local") as eng:
        rows = run_sweep(spec, eng)
    summary = summarize(spec, rows)

Rows (one per run, in (robot, scenario) order): ``robot``, ``scenario``, ``seed``,
``controller``, every drawn plant parameter by its robot.toml name, then hil/run_rows.py's
ROW_KEYS and ``attempts``.
"""

from __future__ import annotations

import math
import shlex
from collections.abc import Callable
from typing import Any

import numpy as np
from balbot.common.metrics import STEP_KEYS
from balbot.hil.lockstep import Job
from balbot.hil.run_rows import ROW_KEYS
from balbot.hil.sweep import calibration
from balbot.hil.sweep.spec import Spec

__all__ = ["run_sweep", "summarize", "replay_command", "rows_for", "score", "replay_job",
           "replay_row", "sweep_replay_command", "save_spec", "load_saved_spec",
           "REPLAY_KEYS"]

_NAN_ROW = {k: float("nan") for k in ROW_KEYS if k not in ("fell", "faults", "status")}


def rows_for(spec: Spec, jobs: list[Job], results: list[dict[str, Any]],
             cal: dict[int, dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """The rows; ``cal`` (robot -> its calibration, ``[sweep] calibrate``) adds
    calibration.ROW_KEYS."""
    from balbot.codegen.robot import load

    out = []
    nominal = load() if cal is not None else None
    for job, res in zip(jobs, results, strict=True):
        row: dict[str, Any] = {"robot": job.robot, "scenario": job.scenario.name,
                               "seed": job.seed, "controller": job.controller}
        row.update({d.name: job.plant[d.name] for d in spec.dists})
        base = {**_NAN_ROW, "fell": True, "faults": ""}       # a run without result: down
        base.update({k: v for k, v in res.items() if k != "series"})
        if cal is not None:
            row.update(calibration.row_values(cal[job.robot], nominal))
        row.update({k: base[k] for k in (*ROW_KEYS, "attempts")})
        out.append(row)
    return out


def run_sweep(spec: Spec, engine: Any, *, params: dict[str, float] | None = None,
              progress: Callable[[int, dict[str, Any]], None] | None = None,
              parts: Any = None) -> list[dict[str, Any]]:
    """The rows of every job. ``parts`` (hil/sweep/parts.py): each finished run's row is
    written there as it comes, and the runs already there are not run again."""
    jobs = spec.jobs(params)
    cal = None
    if spec.calibrate:      # each robot's UMBmark first, once (hil/sweep/calibration.py)
        cal = calibration.calibrations(jobs, engine, spec.time_limit_s, spec.retries)
        jobs = calibration.apply(jobs, cal)
    done: dict[int, dict[str, Any]] = parts.done() if parts is not None else {}
    todo = [i for i in range(len(jobs)) if i not in done]
    stopped = False

    def finished(k: int, res: dict[str, Any]) -> None:
        if stopped:         # interrupted: a run cut short by the shutdown is not a result
            return
        i = todo[k]
        row = rows_for(spec, [jobs[i]], [res], cal)[0]
        if parts is not None:
            parts.write(i, row)
        if progress:
            progress(i, row)

    try:
        results = engine.run([jobs[i] for i in todo], spec.time_limit_s, spec.retries,
                             finished)
    except BaseException:
        stopped = True
        raise
    done.update(zip(todo, rows_for(spec, [jobs[i] for i in todo], results, cal),
                    strict=True))
    return [done[i] for i in range(len(jobs))]


def _pct(values: list[float], q: float) -> float | None:
    v = [x for x in values if not math.isnan(x)]
    return float(np.percentile(v, q)) if v else None


def score(rows: list[dict[str, Any]]) -> tuple[float, float]:
    """(survival rate, P95 true position error of the survivors' track runs [m]; inf when
    none): what `balbot tune` ranks by, survival first."""
    surv = sum(not r["fell"] for r in rows) / len(rows) if rows else 0.0
    p95 = _pct([r["final_position_error_m"] for r in rows if not r["fell"]], 95)
    return surv, (math.inf if p95 is None else p95)


def replay_command(row: dict[str, Any], spec: Spec) -> str:
    """The `balbot sim` line with the run's plant, controller and seed (sim is the CasADi
    model with its own noise stream: the same robot, not the same bytes)."""
    sc = next(s for s in spec.scenarios if s.name == row["scenario"])
    if sc.kind == "track":
        cmd = ["balbot", "sim", "--trajectory", sc.trajectory or "line"]
    else:                   # the step kinds: `balbot sim --trajectory yaw-step / speed-step`
        cmd = ["balbot", "sim", "--trajectory", sc.kind.replace("_", "-"), "--step",
               f"{sc.step!r}", "--step-at", f"{sc.step_at!r}"]
    cmd += ["--duration", f"{sc.duration:g}", "--controller", row["controller"], "--seed",
            str(row["seed"])]
    # the scenario's own v_r / w_r (the paper's circle: 0.25 m/s on 0.5 m), which sim takes
    # as the [sim] settings trajectory_speed / trajectory_rate
    for name, v in (("trajectory_speed", sc.speed), ("trajectory_rate", sc.rate)):
        if v is not None and sc.kind == "track":
            cmd += ["--plant-param", f"{name}={v!r}"]
    for d in spec.dists:
        cmd += ["--plant-param", f"{d.name}={row[d.name]!r}"]
    live = dict(spec.params)
    if spec.calibrate and row.get("calib_status") == "ok":      # the robot's calibration
        live.update({k: row[k] for k in calibration.PARAM_NAMES})
    for k, v in sorted(live.items()):
        cmd += ["--param", f"{k}={v!r}"]
    return shlex.join(cmd)


def summarize(spec: Spec, rows: list[dict[str, Any]], *, worst: int = 5,
              extra: dict[str, Any] | None = None, out: Any = None) -> dict[str, Any]:
    """``out``: the sweep's folder (for the worst runs' replay lines; "DIR" without)."""
    surv, _ = score(rows)
    ok = [r for r in rows if not r["fell"]]
    keys = ("final_position_error_m", "odometry_position_error_m", "final_heading_error_deg",
            "max_pitch_deg", "saturation_s", "final_speed_error", "final_yaw_rate_error",
            *STEP_KEYS)
    pct = {k: {f"p{q}": _pct([r[k] for r in ok], q) for q in (50, 95, 99)} | {
        "max": _pct([r[k] for r in ok], 100)} for k in keys}
    def part(rs: list[dict[str, Any]]) -> dict[str, Any]:
        return {"runs": len(rs), "survival_rate": sum(not r["fell"] for r in rs) / max(1, len(rs)),
                "p95_true_error_m": _pct([r["final_position_error_m"] for r in rs
                                          if not r["fell"]], 95)}

    # controller as a factor ([sweep] controller = [...]): each scenario per controller,
    # "circle [fbfn]"; the totals above then pool the controllers
    many = len(spec.controllers) > 1
    per_scen = {(f"{sc.name} [{c}]" if many else sc.name): part(
        [r for r in rows if r["scenario"] == sc.name and r["controller"] == c])
        for sc in spec.scenarios for c in spec.controllers}
    per_ctrl = {c: part([r for r in rows if r["controller"] == c]) for c in spec.controllers}

    def badness(r: dict[str, Any]) -> tuple[int, float]:
        e = r["final_position_error_m"]
        return (int(r["fell"]), -1.0 if math.isnan(e) else e)

    worst_rows = sorted(rows, key=badness, reverse=True)[:worst]
    return {
        "spec": str(spec.path), "seed": spec.seed, "robots": spec.robots,
        "scenarios": [s.name for s in spec.scenarios], "runs": len(rows),
        "scenario_kinds": {s.name: s.kind for s in spec.scenarios},
        "out": None if out is None else str(out),
        "controller": ", ".join(spec.controllers), "per_controller": per_ctrl,
        "survival_rate": surv,
        "fell": sum(r["fell"] for r in rows),
        "not_ok": sum(r["status"] != "ok" for r in rows),
        "statuses": sorted({r["status"].split(":")[0] for r in rows}),
        "percentiles": pct, "per_scenario": per_scen,
        "parameters": [d.name for d in spec.dists],
        "skipped_parameters": list(spec.skipped),
        "worst_runs": [{"robot": r["robot"], "scenario": r["scenario"], "fell": r["fell"],
                        "final_position_error_m": r["final_position_error_m"],
                        "odometry_position_error_m": r["odometry_position_error_m"],
                        "max_pitch_deg": r["max_pitch_deg"], "status": r["status"],
                        **{k: r[k] for k in STEP_KEYS},
                        "params": {d.name: r[d.name] for d in spec.dists},
                        "row": rows.index(r),
                        "replay": sweep_replay_command(out, rows.index(r)),
                        "replay_sim": replay_command(r, spec)} for r in worst_rows],
        **(extra or {}),
    }


# --- replays that reproduce a row ---------------------------------------------------------
#: The keys `balbot sweep --replay` compares: every result of the row (hil/run_rows.py ROW_KEYS).
REPLAY_KEYS = ROW_KEYS
SPEC_COPY = "spec.toml"


def sweep_replay_command(out: Any, row: int) -> str:
    """`balbot sweep --replay DIR --row N`: the row again through the same engine."""
    return shlex.join(["balbot", "sweep", "--replay", str(out or "DIR"), "--row", str(row)])


def save_spec(spec: Spec, out: Any) -> None:
    """The spec's text beside the rows (DIR/spec.toml), so a replay does not depend on the
    file staying as it was; its own path stays in summary.json (relative CSV files)."""
    from pathlib import Path

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / (SPEC_COPY + ".tmp")
    tmp.write_text(Path(spec.path).read_text())
    tmp.replace(out / SPEC_COPY)


def load_saved_spec(out: Any, summary: dict[str, Any]) -> Spec:
    """The sweep's spec as it ran: DIR/spec.toml parsed as if at its own path, with the
    robots and seed the sweep used (--robots / --seed overrides)."""
    import tomllib
    from pathlib import Path

    from balbot.hil.sweep.spec import parse_spec

    data = tomllib.loads((Path(out) / SPEC_COPY).read_text())
    return parse_spec(data, Path(summary["spec"])).with_robots(
        int(summary["robots"])).with_seed(int(summary["seed"]))


def replay_job(spec: Spec, row: dict[str, Any], params: dict[str, float] | None = None
               ) -> Job:
    """The job that made ``row``: its scenario, plant (the row's drawn values, exact in
    parquet's doubles), noise seed, controller, the spec's live parameters and, with
    ``[sweep] calibrate``, the robot's calibrated geometry from the row."""
    sc = next((s for s in spec.scenarios if s.name == row["scenario"]), None)
    if sc is None:
        raise ValueError(f"scenario {row['scenario']!r} is not in the spec")
    live = {**spec.params, **(params or {})}
    if spec.calibrate and "odo_radius_left" in row:
        live.update({k: row[k] for k in calibration.PARAM_NAMES})
    return Job(sc, {d.name: row[d.name] for d in spec.dists}, int(row["seed"]),
               row["controller"], live, int(row["robot"]))


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def replay_row(spec: Spec, row: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """Run ``row``'s job again in this process (hil.batch.run_one: the same emulator
    library, seed and parameters as the sweep's runner): (the new results, the REPLAY_KEYS
    that differ)."""
    from balbot.hil.batch import run_one

    res = run_one(replay_job(spec, row))
    new = {k: res[k] for k in REPLAY_KEYS}
    return new, [k for k in REPLAY_KEYS if not _same(new[k], row[k])]
