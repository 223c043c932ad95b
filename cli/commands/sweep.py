"""`balbot sweep SPEC.toml --out DIR`: every (robot, scenario) pair of a scenario spec
through the C firmware + plant in process (the emulator library); writes DIR/runs.parquet
(one row per run), DIR/summary.json and DIR/report.html (plots beside it)."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from balbot.host.errors import BalbotError


def add_engine_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robots", type=int, help="override the spec's number of robots")
    p.add_argument("--engine", choices=("local", "dask"), default="local",
                   help="local: a process per core (default); dask: dask.distributed "
                        "(pip install 'balbot[cluster]')")
    p.add_argument("--address", help="the distributed scheduler (default: start a local "
                                     "cluster)")
    p.add_argument("--workers", type=int, help="processes (local pool or local cluster)")
    p.add_argument("--strict", action="store_true",
                   help="refuse [plant.pending] parameters the plant does not have, "
                        "instead of skipping them")
    p.add_argument("--plant-file", metavar="FILE.toml",
                   help="centre the spec's robots on this plant file's [plant] table "
                        "(`balbot identify --out`): rel/normal draws around its values, its "
                        "other values fixed (give it again with --resume / --replay)")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="robustness sweep of a scenario spec (many robots)",
                       description=__doc__)
    p.add_argument("spec", nargs="?",
                   help="scenario spec (TOML; see docs/sweep.md, examples/sweep.toml)")
    add_engine_arguments(p)
    p.add_argument("--seed", type=int, dest="spec_seed", help="override the spec's seed")
    p.add_argument("--out", help="output directory (required for a sweep; finished runs go "
                                 "to DIR/parts as they come)")
    p.add_argument("--resume", metavar="DIR",
                   help="finish an interrupted sweep in DIR: its spec, robots and seed, "
                        "only the runs not yet done")
    p.add_argument("--replay", metavar="DIR",
                   help="re-run one row of the sweep in DIR through the same engine (same "
                        "library, seed and parameters) and print its metrics against the row")
    p.add_argument("--row", type=int, metavar="N", help="the row of DIR/runs.parquet "
                                                        "(0-based) --replay runs")
    p.set_defaults(func=run)


def load(args: argparse.Namespace) -> Any:
    from balbot.hil.sweep.spec import SpecError, load_spec

    try:
        centre, fixed = _centre(args)
        spec = load_spec(args.spec, strict=args.strict, robot=centre)
        if fixed:       # the file's values the spec does not draw: every robot has them
            from dataclasses import replace

            from balbot.hil.sweep.spec import Dist

            drawn = {d.name for d in spec.dists}
            spec = replace(spec, dists=spec.dists + tuple(
                Dist(n, "fixed", value=v) for n, v in fixed.items() if n not in drawn))
        if args.robots is not None:
            spec = spec.with_robots(args.robots)
        if getattr(args, "spec_seed", None) is not None:
            spec = spec.with_seed(args.spec_seed)
    except SpecError as exc:
        raise BalbotError(str(exc)) from None
    for name in spec.skipped:
        print(f"note: [plant.pending] {name} skipped: the plant has no such parameter yet",
              file=sys.stderr)
    return spec


def _centre(args: argparse.Namespace) -> Any:
    """(the robot the spec's draws centre on, the plant file's values): robot.toml and none
    without --plant-file."""
    if getattr(args, "plant_file", None) is None:
        return None, {}
    from balbot.codegen.robot import RobotDescriptionError
    from balbot.codegen.robot import load as load_robot
    from balbot.hil.plant_file import read_plant_file

    nominal = load_robot()
    try:
        values = read_plant_file(args.plant_file, nominal)
    except RobotDescriptionError as exc:
        raise BalbotError(str(exc)) from None
    try:
        return nominal.with_overrides(values), values
    except RobotDescriptionError as exc:
        raise BalbotError(str(exc)) from None


def engine(args: argparse.Namespace) -> Any:
    from balbot.hil.sweep.engines import EngineError, make_engine

    try:
        return make_engine(args.engine, args.workers, args.address)
    except EngineError as exc:
        raise BalbotError(str(exc)) from None


@contextlib.contextmanager
def progress(total: int, what: str = "runs", label: str = "sweep"
             ) -> Iterator[Callable[[int, dict[str, Any]], None]]:
    """done/total, rate and ETA on a terminal (rich, on stderr: stdout keeps the result);
    a line every 10 % otherwise. ``label`` names the bar (tune's said "sweep")."""
    t0 = time.monotonic()
    done = [0, 0]            # runs, fell

    if sys.stderr.isatty():
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TextColumn("{task.fields[rate]:.1f} {task.fields[what]}/s"),
                      TextColumn("fell {task.fields[fell]}"), TimeElapsedColumn(),
                      TextColumn("ETA"), TimeRemainingColumn(), transient=False,
                      console=Console(stderr=True)) as prog:
            task = prog.add_task(label, total=total, rate=0.0, what=what, fell=0)

            def cb(_i: int, row: dict[str, Any]) -> None:
                done[0] += 1
                done[1] += bool(row.get("fell", True))
                prog.update(task, advance=1, rate=done[0] / max(1e-9, time.monotonic() - t0),
                            fell=done[1])

            yield cb
        return

    def line(_i: int, row: dict[str, Any]) -> None:
        done[0] += 1
        done[1] += bool(row.get("fell", True))
        if done[0] == total or done[0] % max(1, total // 10) == 0:
            el = time.monotonic() - t0
            rate = done[0] / max(el, 1e-9)
            print(f"{done[0]}/{total} {what}, {rate:.1f}/s, fell {done[1]}, "
                  f"ETA {(total - done[0]) / rate:.0f} s", file=sys.stderr, flush=True)

    yield line


def worst_series(spec: Any, rows: list[dict[str, Any]], params: dict[str, float] | None = None
                 ) -> dict[str, list[float]] | None:
    """Run the worst run again (deterministic: the same job) for its time series."""
    from balbot.hil.batch import run_one

    if not rows:
        return None
    jobs = spec.jobs(params)
    if spec.calibrate:          # the calibrated geometry of each robot (cached by run_sweep)
        from balbot.hil.sweep import calibration
        from balbot.hil.sweep.engines import InProcess

        jobs = calibration.apply(jobs, calibration.calibrations(
            jobs, InProcess(), spec.time_limit_s, spec.retries))
    # the worst track run (the step scenarios get their own plots: step_series)
    track = {sc.name for sc in spec.scenarios if sc.kind == "track"}
    pool = [i for i in range(len(rows)) if rows[i]["scenario"] in track] or range(len(rows))
    worst = max(pool, key=lambda i: (rows[i]["fell"], -1.0 if rows[i][
        "final_position_error_m"] != rows[i]["final_position_error_m"] else
        rows[i]["final_position_error_m"]))
    from dataclasses import replace

    try:
        series = run_one(replace(jobs[worst], series=True)).get("series")
        if series is not None:
            series["title"] = (f"worst run: robot {rows[worst]['robot']}, "
                               f"{rows[worst]['scenario']}")
        return series
    except Exception as exc:  # noqa: BLE001 - the report goes out without the plot
        print(f"note: the worst run could not be replayed for its plot ({exc})",
              file=sys.stderr)
        return None


def _parts(args: argparse.Namespace) -> tuple[Any, Any, Path]:
    """(spec, parts, out): a new sweep into --out, or the interrupted one of --resume."""
    from balbot.hil.sweep.parts import Parts, PartsError, identity

    try:
        if args.resume is None:
            if args.spec is None or args.out is None:
                raise BalbotError("sweep needs SPEC.toml and --out DIR (or --resume DIR to "
                                  "finish an interrupted sweep, --replay DIR --row N)")
            spec = load(args)
            parts = Parts(Path(args.out))
            parts.start(identity(Path(args.spec), spec.robots, spec.seed, args.strict))
            return spec, parts, Path(args.out)
        if args.out is not None and Path(args.out) != Path(args.resume):
            raise BalbotError("--resume DIR writes into DIR: leave out --out")
        parts = Parts(Path(args.resume))
        state = parts.state()
        if args.spec is not None and Path(args.spec).resolve() != Path(state["spec"]):
            raise BalbotError(f"--resume {args.resume}: that sweep ran {state['spec']}, "
                              f"not {args.spec}")
        args.spec, args.strict = state["spec"], bool(state["strict"])
        args.robots = args.robots if args.robots is not None else state["robots"]
        args.spec_seed = args.spec_seed if args.spec_seed is not None else state["seed"]
        spec = load(args)
        parts.check(identity(Path(args.spec), spec.robots, spec.seed, args.strict))
        return spec, parts, Path(args.resume)
    except PartsError as exc:
        raise BalbotError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    from balbot.codegen.robot import RobotDescriptionError
    from balbot.hil.sweep import run_sweep, summarize
    from balbot.hil.sweep.report import write_report, write_rows

    if args.replay is not None or args.row is not None:
        return replay(args)
    spec, parts, out = _parts(args)
    total = spec.robots * len(spec.scenarios)
    kept = set(parts.done())
    already = len(kept)
    if already:
        print(f"resuming: {already} of {total} runs already done in {parts.dir}",
              file=sys.stderr, flush=True)
    t0 = time.monotonic()
    if spec.calibrate:
        print(f"calibrating the odometry of {spec.robots} robots first (UMBmark, "
              f"[sweep] calibrate)", file=sys.stderr, flush=True)
    try:
        with engine(args) as eng, progress(total - already) as cb:
            rows = run_sweep(spec, eng, progress=cb, parts=parts)
    except RobotDescriptionError as exc:
        raise BalbotError(str(exc)) from None
    except KeyboardInterrupt:
        print(f"interrupted: {len(parts.done())} of {total} runs kept in {parts.dir}; "
              f"finish with: balbot sweep --resume {out}", file=sys.stderr, flush=True)
        raise
    wall = time.monotonic() - t0
    write_rows(rows, out / "runs.parquet")
    sim_s = sum(r["sim_s"] for i, r in enumerate(rows)          # this session's runs
                if r["sim_s"] == r["sim_s"] and i not in kept)
    summary = summarize(spec, rows, extra={"engine": args.engine, "wall_s": round(wall, 2),
                                           "robot_seconds_per_s": round(sim_s / wall, 1)},
                        out=out)
    from balbot.hil.sweep import save_spec

    save_spec(spec, out)            # what `--replay DIR` runs again
    report = write_report(out, rows, summary, worst_series(spec, rows),
                          step_series=step_series(spec, rows))
    print(json.dumps({k: summary[k] for k in ("runs", "survival_rate", "fell", "not_ok",
                                              "wall_s")}
                     | {"p95_true_error_m":
                        summary["percentiles"]["final_position_error_m"]["p95"],
                        "p95_odometry_error_m":
                        summary["percentiles"]["odometry_position_error_m"]["p95"]}, indent=2))
    parts.remove()      # runs.parquet and the report are whole: the parts are done with
    print(f"rows: {out / 'runs.parquet'}\nsummary: {out / 'summary.json'}\nreport: {report}",
          file=sys.stderr)
    return 0


def step_series(spec: Any, rows: list[dict[str, Any]], params: dict[str, float] | None = None
                ) -> dict[str, tuple[int, dict[str, list[float]]]]:
    """Each step scenario's worst run (fell first, then the longest settling time; never
    settled counts as longest) run again for its time series: scenario -> (row, series)."""
    import math
    from dataclasses import replace

    from balbot.hil.batch import run_one
    from balbot.hil.sweep import replay_job

    out: dict[str, tuple[int, dict[str, list[float]]]] = {}
    for sc in spec.scenarios:
        if sc.kind == "track":
            continue
        idx = [i for i, r in enumerate(rows) if r["scenario"] == sc.name]
        if not idx:
            continue

        def bad(i: int) -> tuple[bool, float]:
            ts = rows[i]["settling_time_s"]
            return bool(rows[i]["fell"]), math.inf if ts != ts else float(ts)

        worst = max(idx, key=bad)
        try:
            res = run_one(replace(replay_job(spec, rows[worst], params), series=True))
            out[sc.name] = (worst, res["series"])
        except Exception as exc:  # noqa: BLE001 - the report goes out without that plot
            print(f"note: {sc.name}: the worst run could not be replayed for its plot "
                  f"({exc})", file=sys.stderr)
    return out


def replay(args: argparse.Namespace) -> int:
    """`balbot sweep --replay DIR --row N`: the row's job again, its metrics beside the
    row's; exit 1 when any differs (a replay of the same engine must be exact)."""
    import math

    from balbot.hil.sweep import REPLAY_KEYS, load_saved_spec, replay_row
    from balbot.hil.sweep.report import read_rows
    from balbot.hil.sweep.spec import SpecError

    if args.replay is None or args.row is None:
        raise BalbotError("--replay DIR and --row N go together")
    out = Path(args.replay)
    try:
        summary = json.loads((out / "summary.json").read_text())
        rows = read_rows(out / "runs.parquet")
        spec = load_saved_spec(out, summary)
    except (OSError, ValueError, KeyError) as exc:
        raise BalbotError(f"--replay {out}: not a finished sweep folder (runs.parquet, "
                          f"summary.json, spec.toml): {exc}") from None
    except SpecError as exc:
        raise BalbotError(f"--replay {out}: {exc}") from None
    if not 0 <= args.row < len(rows):
        raise BalbotError(f"--row {args.row}: {out} has rows 0..{len(rows) - 1}")
    row = rows[args.row]
    new, differ = replay_row(spec, row)

    def fmt(v: Any) -> Any:
        return None if isinstance(v, float) and math.isnan(v) else v

    print(json.dumps({"row": args.row, "robot": row["robot"], "scenario": row["scenario"],
                      **{k: fmt(new[k]) for k in REPLAY_KEYS}}, indent=2))
    if differ:
        for k in differ:
            print(f"differs: {k}: row {row[k]!r}, replay {new[k]!r}", file=sys.stderr)
        return 1
    print(f"row {args.row} reproduced: all {len(REPLAY_KEYS)} metrics equal",
          file=sys.stderr)
    return 0
