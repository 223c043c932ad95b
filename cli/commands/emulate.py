"""`balbot emulate`: the emulated OpenCR (firmware built natively against the emulation HAL,
plant generated from the CasADi model) on a pty, for every other command to talk to.

Prints ``port: /dev/pts/N`` first, ``dxl-port: /dev/pts/M`` second and ``truth: PATH``
third (ground truth + fault injection socket), then serves until Ctrl-C / SIGTERM."""

from __future__ import annotations

import argparse
from pathlib import Path

from balbot.cli.commands.gen import add_robot_arguments, load_robot
from balbot.codegen.emu_faults import help_examples
from balbot.host.errors import BalbotError

__all__ = ["add_parser", "run"]


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "emulate", help="run the emulated OpenCR (firmware + simulated robot) on a pty",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--speed", default="1",
                   help="robot seconds per wall second: 1 real time (teleop), 10 faster, "
                        "0 or max as fast as possible (default 1)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed (IMU noise, link faults)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help=f"inject a fault, e.g. {help_examples()} "
                        "(times in robot seconds; repeatable)")
    p.add_argument("--build-error", action="append", default=[], metavar="SPEC",
                   help="build the robot wrong (as a hand-built one may be; balbot bringup "
                        "finds it): wheel-ids-swapped  wheel-reversed:side=left|right  "
                        "board-rotated:yaw=90|180|270  board-rotated:roll=180  "
                        "knee-offset:side=left|right,ticks=N  servo-baud:id=N,baud=B  "
                        "servo-model:id=N,model=M (repeatable)")
    p.add_argument("--plant-param", action="append", default=[], metavar="NAME=VALUE",
                   help="change a robot.toml value of the simulated robot only (the firmware "
                        "keeps the nominal description, as on a real robot that differs)")
    p.add_argument("--plant-file", metavar="FILE.toml",
                   help="the simulated robot's [plant] table (`balbot identify --out`); "
                        "--plant-param on top")
    p.add_argument("--paused", action="store_true",
                   help="start paused (resume / step through the truth socket)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="exit by itself at this robot time")
    p.add_argument("--eeprom", type=Path, default=None, metavar="FILE",
                   help="keep the board's EEPROM (committed parameters) in FILE; created on "
                        "the first `balbot param commit` (default: lost at exit)")
    add_robot_arguments(p)  # --robot / --set: the firmware built as `balbot gen --set`
    p.add_argument("--lib", type=Path, default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from balbot.codegen.robot import RobotDescriptionError, parse_overrides
    from balbot.hil.build import BuildError
    from balbot.hil.emulator import EmulatorOptions, parse_speed, run_emulator
    from balbot.hil.world import FaultError, parse_build_error, parse_fault

    try:
        robot = load_robot(args)
        from balbot.hil.plant import validate_overrides
        from balbot.hil.plant_file import merged_overrides

        plant_ov = merged_overrides(args.plant_file, parse_overrides(args.plant_param), robot,
                                    emulator=True)
        validate_overrides(robot, plant_ov, emulator=True)
        plant = robot.with_overrides(plant_ov)
        if args.eeprom is not None and not args.eeprom.parent.is_dir():
            raise BalbotError(f"--eeprom {args.eeprom}: folder {args.eeprom.parent} does not "
                              "exist")
        if args.eeprom is not None and args.eeprom.is_dir():
            raise BalbotError(f"--eeprom {args.eeprom} is a folder: give a file name")
        opts = EmulatorOptions(speed=parse_speed(args.speed), seed=args.seed,
                               faults=[parse_fault(f, robot) for f in args.fault],
                               paused=args.paused, duration_s=args.duration,
                               eeprom=args.eeprom, build_errors=list(args.build_error))
        for spec in args.build_error:   # checked before the library is built
            parse_build_error(spec, robot)
        return run_emulator(robot, opts, lib=args.lib,
                            plant_robot=plant if plant_ov else None)
    except (ValueError, FaultError, RobotDescriptionError, BuildError) as exc:
        raise BalbotError(str(exc)) from None
