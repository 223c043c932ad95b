"""`balbot stop --port P`: torque off now (mode idle: the wheels and knees go limp).
A balancing robot falls over when its motors stop: hold it, or use `balbot mode balance`
to stand still instead."""

from __future__ import annotations

import argparse

from balbot.cli.commands.info import add_port_arguments
from balbot.common import protocol as P
from balbot.host.errors import BalbotError
from balbot.host.link import Robot, default_port


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("stop", help="torque off now (mode idle)", description=__doc__)
    add_port_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    with Robot.connect(default_port(args.port), timeout=args.timeout) as robot:
        # The mode message carries a controller the robot applies: send its own, but if
        # asking fails, stopping matters more than that parameter.
        try:
            ctrl = P.enum_name("controller", robot.current_controller(min(args.timeout, 0.5)))
        except BalbotError:
            ctrl = "smc"
        robot.set_mode("idle", controller=ctrl, timeout=args.timeout)
    print("stopped: mode idle, motors off")
    return 0
