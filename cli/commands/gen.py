"""`balbot gen --out DIR`: render the OpenCR Arduino sketch into DIR/balbot/.

The sketch (balbot.ino + src/) holds the portable core, the controller blocks generated as
float C from codegen/controllers.py, the protocol codec, the parameter table and constants
from the robot description, and the OpenCR board layer. Build it with `balbot flash`
or `arduino-cli compile --fqbn OpenCR:OpenCR:OpenCR DIR/balbot`.

--check also builds the sketch against the real OpenCR core without arduino-cli (the core's
platform.txt recipes; core from $BALBOT_OPENCR_CORE, ~/.arduino15 or ../shared/opencr-core)
into DIR/opencr-build and fails on any undefined symbol or an image too large for the board;
it also writes the raw image DIR/opencr-build/balbot.ino.bin that `balbot flash` uploads
with opencr_ld when arduino-cli is not installed."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from balbot.codegen import robot as robot_description
from balbot.host.checks import writable_dir
from balbot.host.errors import BalbotError

__all__ = ["add_parser", "run", "add_robot_arguments", "load_robot", "read_param_file"]


def add_robot_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", type=Path, default=None, metavar="TOML",
                   help="robot description (default: codegen/robot.toml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="override one robot parameter (repeatable), e.g. --set k_s1=0.8")
    p.add_argument("--params", type=Path, default=None, metavar="FILE.toml",
                   help="live-parameter defaults from a file with a flat [params] table "
                        "(name = value), e.g. the one `balbot calibrate` writes; --set wins")


def load_robot(args: argparse.Namespace) -> robot_description.Robot:
    """The description with the --set overrides, each checked: finite and, where the
    parameter has bounds (robot.toml min/max: the firmware's own), inside them, so no
    firmware is generated with a default it would refuse at run time."""
    try:
        base = robot_description.load(args.robot)
        from_file = read_param_file(args.params, base) if getattr(args, "params", None) else {}
        overrides = robot_description.parse_overrides(args.overrides)
        robot = base.with_overrides({**from_file, **overrides}) if (from_file or overrides) \
            else base
    except (OSError, ValueError) as exc:  # RobotDescriptionError is a ValueError
        raise BalbotError(str(exc)) from None
    check_overrides(robot, overrides)
    return robot


def check_overrides(robot: robot_description.Robot, overrides: dict[str, float],
                    option: str = "--set") -> None:
    for name, value in overrides.items():
        p = robot.params[name]
        if not math.isfinite(value):
            raise BalbotError(f"{option} {name}={value}: not a finite number")
        lo = -math.inf if p.min is None else p.min
        hi = math.inf if p.max is None else p.max
        if not lo <= value <= hi:
            raise BalbotError(f"{option} {name}={value:g} is outside its bounds [{lo:g}, {hi:g}]"
                              " (robot.toml); the firmware would refuse that value")


def read_param_file(path: Path, robot: robot_description.Robot) -> dict[str, float]:
    """The ``[params]`` of a parameter file (host.param_file: what `balbot param save`,
    `calibrate` and `tune` write), each a live parameter within its bounds."""
    from balbot.host import param_file

    params, _meta = param_file.read(Path(path))
    live = {p.name for p in robot.tunables()}
    for name in params:
        if name not in live:
            raise BalbotError(f"{path}: {name!r} is not a live parameter (see `balbot param "
                              "list` or codegen/robot.toml [gains.*]/[safety])")
    check_overrides(robot, params, option=f"{path}:")
    return params


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("gen", help="generate the OpenCR sketch (DIR/balbot/)",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("build/firmware"), metavar="DIR",
                   help="output folder; the sketch goes to DIR/balbot (default build/firmware)")
    p.add_argument("--check", action="store_true",
                   help="build against the real OpenCR core and check the linked image")
    add_robot_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from balbot.codegen import firmware

    robot = load_robot(args)
    writable_dir(args.out, "--out")
    try:
        sketch = firmware.render_sketch(robot, args.out)
    except (firmware.FirmwareError, ValueError) as exc:
        raise BalbotError(str(exc)) from None
    print(f"balbot gen: sketch written to {sketch} (robot digest {robot.digest()})")
    if getattr(args, "check", False):
        check_sketch(sketch, args.out / "opencr-build")
    return 0


def check_sketch(sketch: Path, out: Path) -> None:
    """The real-core build of ``sketch``; BalbotError saying why when it must not be flashed."""
    from balbot.codegen import opencr_build

    try:
        core = opencr_build.find_core()
        print(f"balbot gen --check: building against the OpenCR core in {core.path}", flush=True)
        image = opencr_build.build(core, sketch, out)
    except opencr_build.BuildError as exc:
        raise BalbotError(f"gen --check: {exc}") from None
    bad = image.problems()
    if bad:
        raise BalbotError("gen --check: this image must not be flashed: " + "; ".join(bad))
    print(f"balbot gen --check: {image.elf}: {image.summary()}")
    print(f"balbot gen --check: image for opencr_ld: {image.bin}")
