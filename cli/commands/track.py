"""`balbot track --port P --trajectory circle --duration 30`: stream a reference trajectory
to the robot (mode track), paced by the robot's own clock, then stop (mode balance) and
print the same metrics as `balbot sim` (computed from the robot's telemetry)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from balbot.cli.commands.info import add_port_arguments
from balbot.cli.commands.sim import check_trajectory
from balbot.cli.commands.telemetry import add_record_argument
from balbot.host import jsonout
from balbot.host.checks import writable_file
from balbot.host.errors import BalbotError


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("track", help="follow a reference trajectory on the robot",
                              description=__doc__)
    add_port_arguments(p)
    p.add_argument("--trajectory", default="circle",
                   help="line, circle, figure8, or a CSV file (t,v,w or x,y)")
    p.add_argument("--duration", type=float, default=30.0,
                   help="seconds of robot time (the robot's clock, from telemetry t_us; "
                        "an emulator at --speed 10 runs them in a tenth of the wall time)")
    p.add_argument("--allow-infeasible", action="store_true",
                   help="send a trajectory file faster or tighter than the robot's limits")
    p.add_argument("--controller", choices=("smc", "lqr", "fbfn"), default=None,
                   help="switch the robot to this controller (default: keep the robot's)")
    p.add_argument("--rate", type=float, default=50.0,
                   help="reference points per second of robot time (default 50)")
    p.add_argument("--lookahead", type=float, default=0.15,
                   help="how far ahead of the robot's clock points are sent, s (default "
                        "0.15; at most 14 point periods: the robot queues 16 points)")
    p.add_argument("--json", metavar="FILE.json", help="write the metrics here")
    add_record_argument(p)
    p.add_argument("--truth", metavar="SOCKET",
                   help="the emulator's truth socket: report the true errors (the usual keys) "
                        "and the odometry's (odometry_position_error_m, "
                        "odometry_heading_error_deg)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from balbot.codegen.robot import load
    from balbot.common.pacing import ROBOT_QUEUE_POINTS, max_lookahead
    from balbot.hil.trajectories import TrajectoryError, make
    from balbot.host.link import Robot, default_port
    from balbot.host.recording import check_writable, recording
    from balbot.host.track import track

    if not (args.duration > 0 and math.isfinite(args.duration)):    # nan fails `> 0`
        raise BalbotError("--duration must be a positive finite number of seconds")
    from balbot.host.checks import check_duration

    check_duration(args.duration)
    if not 1.0 <= args.rate <= 200.0:
        raise BalbotError("--rate must be within 1..200 points per second")
    longest = max_lookahead(args.rate)
    if not 1.0 / args.rate <= args.lookahead <= longest:     # also refuses nan
        raise BalbotError(f"--lookahead must be within {1.0 / args.rate:g}..{longest:g} s at "
                          f"--rate {args.rate:g}: at least one point period, and no more "
                          f"points than the robot queues ({ROBOT_QUEUE_POINTS}); for a fast "
                          "emulator lower --rate and raise --lookahead")
    if args.json:                       # before the run, not after it
        writable_file(args.json, "--json")
    try:
        robot = load()
        check_trajectory(args.trajectory, robot, args.duration, args.allow_infeasible, "track")
        traj = make(args.trajectory, robot, duration=args.duration + args.lookahead + 1.0)
    except TrajectoryError as exc:
        raise BalbotError(str(exc)) from None
    port = default_port(args.port)
    shown = [-1]

    def progress(t: float, tel: dict) -> None:
        if int(t) != shown[0] and sys.stderr.isatty():
            shown[0] = int(t)
            print(f"\rt {t:5.1f}/{args.duration:g} s  pitch {tel['pitch'] * 57.2958:+5.1f} deg"
                  f"  e1 {tel['e1']:+.3f} m  e2 {tel['e2']:+.3f} m", end="", file=sys.stderr,
                  flush=True)

    if args.record:
        check_writable(args.record)
    truth = open_truth(args.truth) if args.truth else None
    try:
        with Robot.connect(port, timeout=args.timeout) as robot, \
                recording(robot, args.record, args.timeout):
            res = track(robot, traj, args.duration, rate_hz=args.rate,
                        lookahead=args.lookahead, controller=args.controller,
                        timeout=max(args.timeout, 1.0), progress=progress, truth=truth)
    finally:
        if truth is not None:
            truth.close()
    if sys.stderr.isatty():
        print(file=sys.stderr)
    m = dict(res.metrics, points_sent=res.points_sent, starved_frames=res.starved_frames,
             samples=len(res.t))
    print(jsonout.dumps(m, indent=2))
    if res.stopped_early:
        print(f"stopped early: {res.stopped_early}", file=sys.stderr)
    if args.json:
        try:
            Path(args.json).write_text(jsonout.dumps(m, indent=2) + "\n")
        except OSError as exc:
            raise BalbotError(f"cannot write {args.json}: {exc.strerror or exc}") from None
        print(f"metrics: {args.json}", file=sys.stderr)
    return 1 if m["fell"] or res.stopped_early else 0


def open_truth(path: str):  # -> balbot.hil.truth.TruthClient
    """Connect to the emulator's truth socket, or a one-line error saying what to do."""
    from balbot.hil.truth import TruthClient

    try:
        return TruthClient(path)
    except OSError as exc:
        raise BalbotError(f"cannot open the truth socket {path}: {exc.strerror or exc}; it is "
                          "the 'truth:' line `balbot emulate` prints") from None
