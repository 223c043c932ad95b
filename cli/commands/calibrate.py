"""`balbot calibrate --port P [--truth SOCKET]`: odometry calibration by UMBmark (Borenstein &
Feng 1996). The robot drives a square by its odometry clockwise and counter-clockwise (and a
straight leg out and back for the scale UMBmark cannot see); the true end points are typed in
(measured with a tape from the start mark: x along the first leg, y to the left, metres) or
read from the emulator's truth socket. The corrected wheel radii and effective half-track are
set on the robot (live parameters odo_radius_left, odo_radius_right, odo_half_track) and
written as a parameter file (flat [params] table) for `balbot gen --params` / `param load`."""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

from balbot.cli.commands.info import add_port_arguments
from balbot.host.errors import BalbotError

__all__ = ["add_parser", "run"]


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("calibrate", help="calibrate the odometry (UMBmark square test)",
                              description=__doc__)
    add_port_arguments(p)
    p.add_argument("--truth", metavar="SOCKET",
                   help="read the end points from the emulator's truth socket instead of a tape")
    p.add_argument("--side", type=float, default=1.0, help="side of the square, m (default 1)")
    p.add_argument("--speed", type=float, default=0.2, help="speed on the legs, m/s")
    p.add_argument("--turn-rate", type=float, default=0.5, help="turn rate in place, rad/s")
    p.add_argument("--runs", type=int, default=1,
                   help="runs per direction, averaged (the paper uses 5)")
    p.add_argument("--passes", type=int, default=None,
                   help="repeat the whole test with the corrected odometry (UMBmark is first "
                        "order); default 2 with --truth, 1 with a tape")
    p.add_argument("--out", type=Path, default=Path("odometry.toml"), metavar="FILE.toml",
                   help="parameter file to write (default odometry.toml)")
    p.add_argument("--no-write", action="store_true",
                   help="do not set the parameters on the robot (the file is still written)")
    p.add_argument("--json", action="store_true",
                   help="print the raw result as JSON (every pass's end errors, alpha, "
                        "beta, scale and the geometry) instead of the summary")
    p.set_defaults(func=run)


class _Steps:
    """One progress line per leg / square on stderr, in robot time (a calibration takes
    minutes: 4 legs of ``side`` and 4 turns per square)."""

    def __init__(self, total: int) -> None:
        self.total, self.done = total, 0

    def start(self, what: str, rows: list[tuple[float, float, float]]) -> None:
        self.done += 1
        print(f"[{self.done}/{self.total}] {what}: {rows[-1][0]:.1f} s of robot time",
              file=sys.stderr, flush=True)

    def end(self, t_ms: int, pose: tuple[float, float, float]) -> None:
        print(f"      done at robot time {t_ms / 1000:.1f} s; odometry x {pose[0]:+.3f} m, "
              f"y {pose[1]:+.3f} m, heading {math.degrees(pose[2]):+.1f} deg",
              file=sys.stderr, flush=True)


def _ask_point(prompt: str) -> tuple[float, float]:
    while True:
        text = input(prompt)
        try:
            x, y = (float(v) for v in text.replace(",", " ").split())
        except ValueError:
            print("  two numbers in metres, e.g. 0.031 -0.012", file=sys.stderr)
            continue
        if math.isfinite(x) and math.isfinite(y):
            return x, y


def _drive(robot: Any, rows: list[tuple[float, float, float]], tmp: Path, name: str,
           args: argparse.Namespace, steps: _Steps | None = None, what: str = ""
           ) -> tuple[float, float, float]:
    """Drive the (t, v, w) profile by odometry; the odometry pose once it ends."""
    from balbot.codegen.robot import load
    from balbot.hil.trajectories import make
    from balbot.host.track import track

    if steps is not None:
        steps.start(what or name, rows)
    path = tmp / f"{name}.csv"
    path.write_text("t,v,w\n" + "".join(f"{t!r},{v!r},{w!r}\n" for t, v, w in rows))
    duration = rows[-1][0]
    traj = make(str(path), load(), duration=duration + 1.0)
    res = track(robot, traj, duration, rate_hz=20.0, lookahead=0.6,
                timeout=max(args.timeout, 1.0))
    if res.metrics["fell"] or res.stopped_early:
        raise BalbotError(f"calibration run {name} did not finish: {res.stopped_early or 'fell'}"
                          "; nothing was changed on the robot")
    pose = _rest_pose(robot, args, steps)
    return pose


def _rest_pose(robot: Any, args: argparse.Namespace, steps: _Steps | None = None
               ) -> tuple[float, float, float]:
    """The odometry pose once the robot has stopped (common/umbmark.py REST_*: it may still be
    catching up with the end of its profile), by the robot's clock."""
    from balbot.common.umbmark import REST_MAX_S, REST_WINDOW_S, at_rest
    from balbot.host.track import drain_telemetry

    def age_ms(a: dict[str, Any], b: dict[str, Any]) -> int:
        return (b["t_ms"] - a["t_ms"]) % (1 << 32)

    first = mark = tel = drain_telemetry(robot, max(args.timeout, 1.0))[-1]
    while age_ms(first, tel) < 1000 * REST_MAX_S:
        tel = drain_telemetry(robot, max(args.timeout, 1.0))[-1]
        if age_ms(mark, tel) >= 1000 * REST_WINDOW_S:
            if at_rest((mark["x"], mark["y"]), (tel["x"], tel["y"])):
                break
            mark = tel
    if steps is not None:
        steps.end(int(tel["t_ms"]), (tel["x"], tel["y"], tel["theta"]))
    return tel["x"], tel["y"], tel["theta"]


def _pose(truth: Any) -> tuple[float, float, float]:
    s = truth.snapshot()
    return s["x"], s["y"], s["yaw"]


def run(args: argparse.Namespace) -> int:
    from balbot.cli.commands.track import open_truth
    from balbot.common.umbmark import (
        PARAM_NAMES,
        Geometry,
        end_error,
        square_profile,
        umbmark,
        write_params,
    )
    from balbot.host.link import Robot, default_port

    for name in ("side", "speed", "turn_rate"):
        v = getattr(args, name)
        if not (v > 0 and math.isfinite(v)):
            raise BalbotError(f"--{name.replace('_', '-')} must be a positive number")
    if args.runs < 1:
        raise BalbotError("--runs must be at least 1")
    passes = args.passes if args.passes is not None else (2 if args.truth else 1)
    if passes < 1:
        raise BalbotError("--passes must be at least 1")
    if args.no_write and passes > 1:
        raise BalbotError("--no-write needs --passes 1 (a later pass drives with the "
                          "corrected odometry set on the robot)")
    truth = open_truth(args.truth) if args.truth else None
    report: dict[str, Any] = {"passes": []}
    steps = _Steps(passes * (2 + 2 * args.runs))
    try:
        with Robot.connect(default_port(args.port), timeout=args.timeout) as robot, \
                tempfile.TemporaryDirectory() as td:
            tmp = Path(td)
            geo = Geometry(*(robot.param_get(n, timeout=args.timeout).value
                             for n in PARAM_NAMES))
            before = geo.as_params()
            for k in range(passes):
                pn = f"pass {k + 1}/{passes}"
                errors: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
                # scale: a straight leg out (its true length over the odometry's), then back
                leg = [(0.0, args.speed, 0.0), (args.side / args.speed, 0.0, 0.0),
                       (args.side / args.speed + 1.0, 0.0, 0.0)]
                o0 = _batch_pose(robot, args)
                t0 = _pose(truth) if truth else None
                o1 = _drive(robot, leg, tmp, f"out{k}", args, steps,
                            f"{pn}: straight leg out ({args.side:g} m, the scale)")
                odo_len = math.hypot(o1[0] - o0[0], o1[1] - o0[1])
                if truth:
                    t1 = _pose(truth)
                    true_len = math.hypot(t1[0] - t0[0], t1[1] - t0[1])
                else:
                    text = input(f"distance actually driven on the straight leg, m "
                                 f"(odometry: {odo_len:.4f}; Enter to keep the scale): ")
                    true_len = float(text) if text.strip() else odo_len
                scale = true_len / odo_len
                _drive(robot, [(t, -v, w) for t, v, w in leg], tmp, f"back{k}", args, steps,
                       f"{pn}: straight leg back")
                for r in range(args.runs):
                    for cw in (True, False):
                        label = "clockwise" if cw else "counter-clockwise"
                        if not truth:
                            input(f"place the robot on the start mark, heading along the "
                                  f"first leg, then Enter ({label} run {r + 1}) ")
                        o_start = _batch_pose(robot, args)
                        s_start = _pose(truth) if truth else None
                        rows = square_profile(args.side, args.speed, args.turn_rate, cw)
                        o_end = _drive(robot, rows, tmp, f"sq{k}{r}{int(cw)}", args, steps,
                                       f"{pn}: {label} square {r + 1}/{args.runs} "
                                       f"({args.side:g} m sides)")
                        if truth:
                            err = end_error(s_start, _pose(truth), o_start, o_end)
                        else:
                            tx, ty = _ask_point(f"end point of the {label} run (x y, m): ")
                            err = end_error((0, 0, 0), (tx, ty, 0), o_start, o_end)
                        errors[cw].append(err)
                try:
                    res = umbmark(errors[True], errors[False], args.side, geo, scale)
                except ValueError as exc:
                    raise BalbotError(str(exc)) from None
                geo = res.geometry
                report["passes"].append({
                    "cw_error_m": errors[True], "ccw_error_m": errors[False],
                    "alpha_deg": math.degrees(res.alpha), "beta_deg": math.degrees(res.beta),
                    "e_d": res.e_d, "e_b": res.e_b, "scale": res.scale, **geo.as_params()})
                if not args.no_write:
                    for name, value in geo.as_params().items():
                        robot.param_set(name, value, timeout=args.timeout)
    finally:
        if truth is not None:
            truth.close()
    params = geo.as_params()
    try:
        write_params(args.out, params, "balbot calibrate (UMBmark): odometry geometry")
    except OSError as exc:
        raise BalbotError(f"cannot write {args.out}: {exc.strerror or exc}") from None
    report.update(params)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(summary(report, before))
    print(f"parameters: {args.out}" + ("" if args.no_write else " (and set on the robot)"),
          file=sys.stderr)
    return 0


def summary(report: dict[str, Any], before: dict[str, float]) -> str:
    """The result for a person: each pass's end errors and systematic errors, then each
    parameter before and after."""
    lines = []
    for k, p in enumerate(report["passes"]):
        def mm(errors: list[tuple[float, float]]) -> str:
            return ", ".join(f"{1000 * math.hypot(*e):.1f}" for e in errors)

        lines.append(f"pass {k + 1}: end error clockwise {mm(p['cw_error_m'])} mm, "
                     f"counter-clockwise {mm(p['ccw_error_m'])} mm; turns off by alpha "
                     f"{p['alpha_deg']:+.3f} deg, legs curve by beta {p['beta_deg']:+.3f} deg, "
                     f"scale {p['scale']:.5f}")
    for name, old in before.items():
        new = report[name]
        lines.append(f"{name:17s} {new:.6f} m (was {old:.6f}, {100 * (new / old - 1):+.2f} %)")
    return "\n".join(lines)


def _batch_pose(robot: Any, args: argparse.Namespace) -> tuple[float, float, float]:
    from balbot.host.track import drain_telemetry

    tel = drain_telemetry(robot, max(args.timeout, 1.0))[-1]
    return tel["x"], tel["y"], tel["theta"]
