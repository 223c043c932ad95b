"""`balbot sim`: the offline closed-loop simulation (plant >= 1 kHz, controllers at the
control rate), with plot and metrics JSON."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from balbot.host import jsonout
from balbot.host.checks import check_duration, writable_file
from balbot.host.errors import BalbotError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="closed-loop simulation of the robot and its controllers",
                       description=__doc__)
    p.add_argument("--trajectory", default="circle",
                   help="line, circle, figure8, a CSV file (t,v,w or x,y), or yaw-step / "
                        "speed-step (the paper's step simulations, mode teleop)")
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds (default 30; 10 for a step, as the paper's)")
    p.add_argument("--step", type=float, default=None, metavar="VALUE",
                   help="yaw-step / speed-step: the setpoint after the step, rad/s or m/s "
                        "(default the paper's: 0.5 rad/s, 0.25 m/s)")
    p.add_argument("--step-at", type=float, default=None, metavar="S",
                   help="yaw-step / speed-step: when the setpoint steps (default 1 s)")
    p.add_argument("--controller", choices=("smc", "lqr", "fbfn"), default="smc",
                   help="fbfn: sliding-mode + FBFN adaptive compensation")
    p.add_argument("--plant-param", action="append", default=[], metavar="NAME=VALUE",
                   help="change the simulated robot only (controllers stay nominal)")
    p.add_argument("--plant-file", metavar="FILE.toml",
                   help="the simulated robot's [plant] table (`balbot identify --out`); "
                        "--plant-param on top")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a live controller parameter (gain or limit)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="a change during the run: payload:mass=KG,height=M,at=S (a mass fixed "
                        "M above the axle), knees:height=M,at=S (knee height command)")
    p.add_argument("--step-under-wheel", choices=("left", "right"))
    p.add_argument("--no-knee-control", action="store_true")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    p.add_argument("--allow-infeasible", action="store_true",
                   help="run a trajectory file faster or tighter than the robot's limits")
    p.add_argument("--plot", metavar="FILE.png")
    p.add_argument("--json", metavar="FILE.json")
    p.add_argument("--record", metavar="FILE.mcap",
                   help="the run on the same Foxglove channels as a robot recording, plus "
                        "the simulated truth")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from balbot.codegen.robot import RobotDescriptionError, load, parse_overrides
    from balbot.hil.sim import STEPS, SimConfig, parse_sim_fault
    from balbot.hil.trajectories import TrajectoryError

    stepped = args.trajectory in STEPS
    step, step_at, default_duration = _step_options(args, stepped)
    if args.duration is None:
        args.duration = default_duration
    if not (args.duration > 0 and math.isfinite(args.duration)):    # nan fails `> 0`
        raise BalbotError(f"--duration must be a positive finite number of seconds, not "
                          f"{args.duration}")
    # at least one control step: the metrics need a sample (robot.toml's control rate)
    check_duration(args.duration, at_least=1.0 / float(load()["control_rate_hz"]))
    # Outputs first: a path that cannot be written must not cost the whole run.
    if args.json:
        writable_file(args.json, "--json")
    if args.plot:
        check_image_path(args.plot, "--plot")
    try:
        nominal = load()
        from balbot.hil.plant import validate_overrides
        from balbot.hil.plant_file import merged_overrides

        plant = merged_overrides(args.plant_file, parse_overrides(args.plant_param), nominal)

        validate_overrides(nominal, plant)  # names, finiteness, bounds: before the run
        for spec in args.fault:
            parse_sim_fault(spec)
        live = parse_overrides(args.param)
        tunable = {p.name: p for p in nominal.tunables()}
        for name, value in live.items():
            if name not in tunable:
                raise BalbotError(f"--param {name}: not a live parameter; see `balbot param "
                                  f"list` or codegen/robot.toml [gains.*]/[safety]")
            p = tunable[name]
            if (p.min is not None and value < p.min) or (p.max is not None and value > p.max):
                raise BalbotError(f"--param {name}={value}: outside [{p.min}, {p.max}]")
    except (RobotDescriptionError, ValueError) as exc:
        raise BalbotError(str(exc)) from None
    try:
        if stepped:
            _check_step(args.trajectory, step, step_at, args.duration, nominal, live)
        else:
            check_trajectory(args.trajectory, nominal, args.duration, args.allow_infeasible,
                             "sim")
    except TrajectoryError as exc:
        raise BalbotError(str(exc)) from None
    if args.record:
        from balbot.host.recording import check_writable

        if not str(args.record).lower().endswith(".mcap"):
            raise BalbotError(f"--record {args.record}: sim records MCAP only (FILE.mcap)")
        check_writable(args.record)        # before the run, not after it
    cfg = SimConfig(trajectory=args.trajectory, duration=args.duration,
                    controller=args.controller, plant_overrides=plant,
                    step_under_wheel=args.step_under_wheel,
                    knee_control=not args.no_knee_control, seed=args.seed,
                    param_overrides=live, step=step, step_at=step_at,
                    faults=tuple(args.fault))
    try:
        res = _run_with_progress(cfg, nominal, args.duration)
    except TrajectoryError as exc:
        raise BalbotError(str(exc)) from None
    m = res.metrics
    print(jsonout.dumps(m, indent=2))
    if args.json:
        try:
            Path(args.json).write_text(jsonout.dumps(m, indent=2) + "\n")
        except OSError as exc:
            raise BalbotError(f"cannot write {args.json}: {exc.strerror or exc}") from None
        print(f"metrics: {args.json}", file=sys.stderr)
    if args.record:
        from balbot.host.recording import record_sim

        n = record_sim(res, args.record, robot=nominal, config={
            "trajectory": str(args.trajectory), "duration_s": f"{args.duration:g}",
            "controller": args.controller, "seed": str(args.seed),
            "plant_overrides": ", ".join(f"{k}={v:g}" for k, v in plant.items()),
            "param_overrides": ", ".join(f"{k}={v:g}" for k, v in live.items())})
        print(f"recorded {n} frames to {args.record}", file=sys.stderr)
    if args.plot:
        from balbot.hil.plot import plot_run

        title = f"{args.trajectory}, {args.controller}"
        if plant:
            title += ", plant " + ", ".join(f"{k}={v:g}" for k, v in plant.items())
        if stepped:
            from balbot.hil.plot import plot_step

            title += f", step {step:g} at {step_at:g} s"
            plot_step(res, args.plot, title)
        else:
            plot_run(res, args.plot, title)
        print(f"plot: {args.plot}", file=sys.stderr)
    return 0


def _step_options(args: argparse.Namespace, stepped: bool
                  ) -> tuple[float | None, float, float]:
    """(step, step_at, default duration) of a step trajectory, the paper's values by
    default (hil/sweep/spec.py PAPER, the same the sweep's paper scenarios take)."""
    if not stepped:
        for opt, v in (("--step", args.step), ("--step-at", args.step_at)):
            if v is not None:
                raise BalbotError(f"{opt} is for --trajectory yaw-step or speed-step only")
        return None, 1.0, 30.0
    from balbot.hil.sweep.spec import PAPER

    paper = PAPER[args.trajectory.replace("-", "_")]
    step = paper["step"] if args.step is None else args.step
    step_at = paper["step_at"] if args.step_at is None else args.step_at
    for opt, v in (("--step", step), ("--step-at", step_at)):
        if not math.isfinite(v):
            raise BalbotError(f"{opt} must be a finite number, not {v}")
    return step, step_at, paper["duration"]


def _check_step(name: str, step: float, step_at: float, duration: float, robot,
                live: dict[str, float]) -> None:
    """The step inside the robot's limits and the run: the firmware clamps a setpoint at
    max_speed / max_yaw_rate, so a larger step would be judged against what it never asks."""
    limit = "max_speed" if name == "speed-step" else "max_yaw_rate"
    lim = live.get(limit, robot[limit])
    if abs(step) > lim or step == 0:
        raise BalbotError(f"--step {step:g}: must be non-zero and within {limit} "
                          f"({lim:g}); raise it with --param {limit}=VALUE")
    if not 0 <= step_at < duration:
        raise BalbotError(f"--step-at {step_at:g}: must be in [0, --duration {duration:g})")


def check_image_path(path: str | Path, option: str) -> None:
    """Writable, and a type matplotlib can write (the check plot makes, before the run)."""
    writable_file(path, option)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    formats = FigureCanvasAgg(Figure()).get_supported_filetypes()
    suffix = Path(path).suffix
    if suffix.lstrip(".").lower() not in formats:
        raise BalbotError(f"cannot write {path} ({option}): unknown image type "
                          f"{suffix or '(none)'!r}; one of "
                          f"{', '.join('.' + f for f in sorted(formats))}")


def check_trajectory(name: str, robot, duration: float, allow_infeasible: bool,
                     command: str) -> None:
    """A trajectory file against the robot's limits before the run: infeasible segments
    refused (the first named) unless allowed; a path longer than the run warned about."""
    from balbot.hil.trajectories import check

    found = check(name, robot, duration)
    for w in found.warnings:
        print(f"balbot {command}: warning: {w}", file=sys.stderr)
    if found.errors and not allow_infeasible:
        more = f" (and {len(found.errors) - 1} more)" if len(found.errors) > 1 else ""
        raise BalbotError(f"{name}: {found.errors[0]}{more}; --allow-infeasible runs it "
                          "anyway")
    for e in found.errors:
        print(f"balbot {command}: warning: infeasible: {e}", file=sys.stderr)


def _run_with_progress(cfg, nominal, duration: float):
    from balbot.hil.sim import simulate

    if duration < 3 or not sys.stderr.isatty():
        return simulate(cfg, nominal=nominal)
    from rich.progress import Progress

    with Progress(transient=True) as prog:
        task = prog.add_task("simulating", total=duration)
        return simulate(cfg, progress=lambda t: prog.update(task, completed=t), nominal=nominal)
