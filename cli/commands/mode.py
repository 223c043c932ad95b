"""`balbot mode idle|balance|teleop|track|onboard --port P`: switch the robot's mode.

Latched faults (tilt after a fall, a servo that stopped answering, a failed IMU) keep the
motors off until a mode other than idle is requested: the robot then re-arms and clears
them, but only when that is safe (upright within rearm_tilt_deg, every servo answering,
the IMU working); otherwise it refuses and the faults stay. So `balbot mode balance` is
also the way to clear latched faults. host_timeout clears with any command. teleop and
track need a host that keeps sending (teleop / track): without one the robot's host
timeout stops it."""

from __future__ import annotations

import argparse

from balbot.cli.commands.info import add_port_arguments
from balbot.common import protocol as P
from balbot.host.link import CommandRefused, Robot, default_port

MODES = tuple(v.name for v in P.SPEC.enums["mode"].values)
CONTROLLERS = tuple(v.name for v in P.SPEC.enums["controller"].values)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("mode", help="switch mode (idle, balance, ...); re-arms and "
                              "clears latched faults when safe", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("mode", choices=MODES, help="the firmware's modes (codegen/protocol.toml)")
    p.add_argument("--controller", choices=CONTROLLERS, default=None,
                   help="also switch the controller (default: keep the robot's)")
    add_port_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    with Robot.connect(default_port(args.port), timeout=args.timeout) as robot:
        before = P.fault_names(robot.info.faults)
        try:
            robot.set_mode(args.mode, controller=args.controller, timeout=args.timeout)
        except CommandRefused as exc:
            hint = ("stand the robot upright and check `balbot info` for servo or IMU "
                    "faults" if exc.code == "refused" else "")
            raise CommandRefused(f"{exc}{'; ' + hint if hint else ''} (faults: "
                                 f"{', '.join(before) or 'none'})", exc.code,
                                 exc.reason) from None
        info = robot.handshake(args.timeout)      # the hello_reply carries mode and faults
        ctrl = P.enum_name("controller", robot.current_controller(args.timeout))
    faults = P.fault_names(info.faults)
    print(f"mode {P.enum_name('mode', info.mode)}, controller {ctrl}, faults "
          f"{', '.join(faults) or 'none'}")
    return 0
