"""`balbot bringup --port P [--dxl-port D] [--yes] [--truth SOCKET]`: a guided check of a
newly built robot on a stand (wheels off the floor), finding what was put together otherwise
than robot.toml says (host/bringup.py): the servo bus (IDs, models, firmware, bauds, modes),
each wheel's direction and ID, the knees' zeros, the OpenCR board's orientation, the battery
reading. Each step says what it does and what you must do. It fixes what it can: wheel
directions, knee zeros and the board's orientation become live parameters, committed to the
robot's EEPROM (`param commit`); wrong IDs, bauds and modes are rewritten on the servo bus
(the `balbot dxl` code) after you agree (`--yes`: agreed). Exit 0 on a robot built right
(or fixed), 1 naming what cannot be fixed: do not arm it then.

With the emulator's `--truth SOCKET` the emulator does your part: it puts the robot on its
stand, turns the wheels, holds the knees, tilts the body (the emulated body has no roll: the
left tilt is skipped), and puts the robot back on the floor at the end; `--dxl-port` defaults
to that emulator's Dynamixel port."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from balbot.cli.commands.info import add_port_arguments

__all__ = ["add_parser", "run"]


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("bringup", help="check a newly built robot and fix what can be",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_port_arguments(p)
    p.add_argument("--dxl-port", default=None, metavar="PORT",
                   help="the Dynamixel bus (U2D2, or the OpenCR's bridge); without it the "
                        "bus step is skipped (with --truth: the emulator's)")
    p.add_argument("--dxl-latency-ms", type=int, default=None, metavar="MS",
                   help="the Dynamixel adapter's latency timer (dynamixel-sdk default 16; "
                        "raise it for a slow adapter)")
    p.add_argument("--yes", action="store_true",
                   help="agree to every fix on the servo bus without asking")
    p.add_argument("--truth", metavar="SOCKET",
                   help="the emulator's truth socket: it performs your actions")
    p.set_defaults(func=run)


class _Person:
    """You, at the keyboard: each action is done when you press Enter."""

    def _enter(self, what: str) -> None:
        input(f"      {what}, then press Enter ")

    def stand(self) -> None:
        self._enter("put the robot on a stand with both wheels off the floor")

    def turn_wheel(self, side: str) -> None:
        self._enter(f"turn the {side} wheel forward by about a quarter turn")

    def hold_knees(self) -> None:
        self._enter("hold both knees at the nominal angle (keep holding)")

    def tilt(self, how: str) -> bool:
        self._enter("hold the robot upright" if how == "upright"
                    else f"tilt the robot {how} by about 30 degrees and hold it")
        return True

    def floor(self) -> None:
        print("      done: put the robot back on the floor", file=sys.stderr)


class _Emulator:
    """The emulator's truth socket does it (hil/world.py stand, hand, tilt)."""

    TURN_RATE = 1.0   # rad/s for 1 s: 0.1 m at the tyre, about a sixth of a turn
    TILT_DEG = 30.0

    def __init__(self, truth: Any) -> None:
        self.truth = truth

    def stand(self) -> None:
        s = self.truth.snapshot()
        self.truth.request("place", x=s["x"], y=s["y"], yaw=s["yaw"], pitch=0.0, stand=True)

    def turn_wheel(self, side: str) -> None:
        self.truth.request("hand", what="wheel", side=side, seconds=1.0, rate=self.TURN_RATE)

    def hold_knees(self) -> None:
        for side in ("left", "right"):
            self.truth.request("hand", what="knee", side=side, seconds=1.0)

    def tilt(self, how: str) -> bool:
        if how == "left":
            return False   # the plant's body has no roll of its own
        pitch = math.radians(self.TILT_DEG) if how == "forward" else 0.0
        self.truth.request("tilt", pitch=pitch)
        return True

    def floor(self) -> None:
        s = self.truth.snapshot()
        self.truth.request("place", x=s["x"], y=s["y"], yaw=s["yaw"], pitch=0.0)


def _emulator_dxl_port(truth_path: str) -> str | None:
    import os

    from balbot.hil.registry import running

    for e in running():
        if os.path.realpath(str(e.get("truth", ""))) == os.path.realpath(truth_path):
            return str(e["dxl_port"])
    return None


def run(args: argparse.Namespace) -> int:
    from balbot.cli.commands.track import open_truth
    from balbot.codegen.robot import load
    from balbot.host.bringup import bringup
    from balbot.host.link import Robot, default_port

    def log(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    def ask(question: str) -> bool:
        return input(f"      {question} [y/N] ").strip().lower() in ("y", "yes")

    if args.dxl_latency_ms is not None:
        from balbot.host.dxl import set_latency_timer
        set_latency_timer(args.dxl_latency_ms)
    truth = open_truth(args.truth) if args.truth else None
    dxl_port = args.dxl_port
    if dxl_port is None and args.truth:
        dxl_port = _emulator_dxl_port(args.truth)
    try:
        with Robot.connect(default_port(args.port), timeout=args.timeout) as robot:
            hands = _Emulator(truth) if truth is not None else _Person()
            rep = bringup(robot, hands, nominal=load(), dxl_port=dxl_port, yes=args.yes,
                          ask=ask, log=log, timeout=args.timeout)
    finally:
        if truth is not None:
            truth.close()
    print("found: " + ("; ".join(rep.found) if rep.found else "nothing: built as robot.toml "
                       "says"))
    print("changed: " + ("; ".join(rep.changed) if rep.changed else "nothing"))
    if rep.committed:
        print("live parameters committed: " + ", ".join(f"{k}={v:g}"
                                                      for k, v in rep.params.items()))
    if not rep.ok:
        print("cannot fix: " + "; ".join(rep.unfixable))
        print("do not arm this robot until that is put right (then run bringup again)")
        return 1
    return 0
