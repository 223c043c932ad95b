"""`balbot experiment --port P --record run.mcap`: a short identification sequence driven
while the robot balances (speed steps and a chirp, yaw-rate steps, a knee move; host/
experiment.py), recorded to MCAP at the control rate for `balbot identify` and `balbot
replay`. Bounded and safe: it stops on a fault or a tilt beyond --max-tilt-deg, and however
it ends (Ctrl-C included) the robot is stopped and left balancing in place (idle if it
refuses). Give it room: about 1 m either way of straight floor."""

from __future__ import annotations

import argparse
import math
import sys

from balbot.cli.commands.info import add_port_arguments
from balbot.host.errors import BalbotError

__all__ = ["add_parser", "run"]


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from balbot.host.experiment import duration

    p = subparsers.add_parser("experiment", help="drive an identification sequence and record "
                              "it (for balbot identify)", description=__doc__)
    add_port_arguments(p)
    p.add_argument("--record", required=True, metavar="FILE.mcap",
                   help="the recording (MCAP)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help=f"stretch or shorten the sequence to S robot seconds (default "
                        f"{duration():g})")
    p.add_argument("--max-tilt-deg", type=float, default=20.0,
                   help="stop when the pitch or roll goes beyond this (default 20)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from balbot.host.experiment import ExperimentResult, duration, run_experiment
    from balbot.host.link import Robot, default_port
    from balbot.host.recording import attach, check_writable

    if not str(args.record).lower().endswith(".mcap"):
        raise BalbotError(f"--record {args.record}: experiment records MCAP only (FILE.mcap)")
    check_writable(args.record)
    scale = 1.0
    if args.duration is not None:
        if not (args.duration > 0 and math.isfinite(args.duration)):
            raise BalbotError(f"--duration must be a positive number of seconds, not "
                              f"{args.duration}")
        scale = args.duration / duration()
        if scale < 0.5 or scale > 4:
            raise BalbotError(f"--duration {args.duration:g}: between {duration(0.5):g} and "
                              f"{duration(4):g} s (the steps must settle, the run stay short)")
    if not 2.0 <= args.max_tilt_deg <= 45.0:
        raise BalbotError("--max-tilt-deg must be within 2..45")
    with Robot.connect(default_port(args.port), timeout=args.timeout) as robot:
        rec = attach(robot, args.record, timeout=args.timeout)
        res = ExperimentResult()
        try:
            run_experiment(robot, scale=scale, max_tilt_deg=args.max_tilt_deg,
                           timeout=args.timeout, result=res,
                           progress=lambda s: print(s, file=sys.stderr, flush=True))
        finally:     # an interrupted run is recorded with what it did
            if hasattr(rec.recorder, "write_metadata"):
                rec.recorder.write_metadata("experiment", res.metadata(scale,
                                                                       args.max_tilt_deg))
            rec.close()
    print(f"recorded {rec.frames} telemetry frames ({res.seconds:.1f} s of the sequence) to "
          f"{args.record}; robot left in mode {res.ended_in or '(unknown)'}", file=sys.stderr)
    if res.stopped:
        raise BalbotError(f"experiment stopped early: {res.stopped}")
    return 0
