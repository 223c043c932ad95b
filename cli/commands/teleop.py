"""`balbot teleop --port P`: drive the robot from the keyboard, with a live status line.

Arrows change speed and turn rate in steps, space stops, PgUp/PgDn (or u/d) raise and lower
the knees, q quits (zero setpoint, then mode balance). When stdin is not a terminal, key
names are read line by line: `printf 'up\\nup\\nleft\\nq\\n' | balbot teleop --port P`."""

from __future__ import annotations

import argparse
import shutil
import sys
import time

from balbot.cli.commands.info import add_port_arguments
from balbot.cli.commands.telemetry import add_record_argument
from balbot.codegen import robot as robot_description
from balbot.host import teleop
from balbot.host.errors import BalbotError
from balbot.host.link import Robot, default_port
from balbot.host.recording import check_writable, recording


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("teleop", help="drive the robot from the keyboard",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_port_arguments(p)
    p.add_argument("--rate", type=float, default=20.0,
                   help="setpoints per second (default 20; the robot stops by itself "
                        "after host_timeout_ms without one)")
    p.add_argument("--v-step", type=float, default=0.05, help="m/s per arrow key")
    p.add_argument("--w-step", type=float, default=0.25, help="rad/s per arrow key")
    p.add_argument("--knee-step", type=float, default=0.005, help="m per PgUp/PgDn")
    add_record_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not 1.0 <= args.rate <= 200.0:
        raise BalbotError("--rate must be within 1..200 setpoints per second")
    base = teleop.Limits.from_robot(robot_description.load())
    limits = teleop.Limits(args.v_step, args.w_step, args.knee_step, base.v_max, base.w_max,
                           base.knee_min, base.knee_max)
    interactive = sys.stdout.isatty()
    last_print = [0.0]

    def show(line: str) -> None:
        if interactive:                        # redraw one line in place
            # one row, never wrapped: a wrapped line would scroll on every refresh
            width = shutil.get_terminal_size((100, 24)).columns - 1
            sys.stdout.write("\r" + line[:width] + "\x1b[K")
            sys.stdout.flush()
        elif time.monotonic() - last_print[0] >= 1.0:   # a log, not a flood
            last_print[0] = time.monotonic()
            print(line, flush=True)

    port = default_port(args.port)
    if args.record:
        check_writable(args.record)
    with Robot.connect(port, timeout=args.timeout) as robot, \
            recording(robot, args.record, args.timeout):
        print(teleop.HELP, flush=True)
        with teleop.open_keys(sys.stdin) as keys:
            teleop.drive(robot, keys, limits, rate_hz=args.rate, show=show)
    if interactive:
        sys.stdout.write("\n")
    print("stopped; robot left in mode balance")
    return 0
