"""`balbot dxl scan|info|set-id|set-baud|reboot|setup`: the robot's Dynamixel servos, through a USB
adapter or the OpenCR's USB-to-Dynamixel bridge (or the emulator's DXL pty)."""

from __future__ import annotations

import argparse

from balbot.codegen.robot import load
from balbot.host import dxl

EPILOG = """\
A port is never opened at 1200 bit/s (that resets an OpenCR into its bootloader).
New servos come at ID 1, 57600 bit/s: connect them one at a time and run
`balbot dxl setup --port P --role wheel_left` (then wheel_right, knee_left, knee_right)."""


def _baud(text: str) -> int:
    try:
        return dxl.parse_baud(text)
    except dxl.BaudError as exc:          # argparse shows only ArgumentTypeError's text
        raise argparse.ArgumentTypeError(str(exc)) from None


def _ids(text: str) -> list[int]:
    try:
        return dxl.parse_ids(text)
    except dxl.ServoError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _id(text: str) -> int:
    """argparse type: one Dynamixel ID, 0..252 (253 is reserved, 254 is broadcast)."""
    try:
        ids = dxl.parse_ids(text)
    except dxl.ServoError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if len(ids) != 1:
        raise argparse.ArgumentTypeError(f"one Dynamixel ID 0..252, not {text!r}")
    return ids[0]


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "dxl", help="scan and set up the Dynamixel servos",
        description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="dxl_command", required=True, metavar="ACTION")

    def action(name: str, help: str) -> argparse.ArgumentParser:
        a = sub.add_parser(name, help=help, description=help)
        a.add_argument("--port", default=None,
                       help="serial port of the servo bus (e.g. /dev/ttyACM0); required")
        return a

    a = action("scan", "find servos: ID, model, firmware at each baud")
    a.add_argument("--baud", type=_baud, action="append",
                   help="baud to try (repeatable; default: "
                        + ", ".join(str(b) for b in dxl.COMMON_BAUDS) + ")")
    a.add_argument("--ids", type=_ids,
                   help="ping only these IDs (e.g. 1-4,7) instead of a broadcast ping")

    a = action("info", "read one servo's model, firmware, mode, baud, voltage, errors")
    a.add_argument("--baud", type=_baud, help="default: the robot's dxl_baud")
    a.add_argument("--id", type=_id, action="append", dest="ids",
                   help="servo ID (repeatable; default: the robot's four)")

    a = action("set-id", "give a servo a new ID")
    a.add_argument("--baud", type=_baud, help="default: the robot's dxl_baud")
    a.add_argument("--id", type=_id, required=True, help="present ID")
    a.add_argument("new_id", type=_id, metavar="NEW_ID")

    a = action("set-baud", "switch a servo to a new baud")
    a.add_argument("--baud", type=_baud, help="present baud (default: dxl_baud)")
    a.add_argument("--id", type=_id, required=True, help="servo ID")
    a.add_argument("new_baud", type=_baud, metavar="NEW_BAUD")

    a = action("reboot", "reboot a servo: clears a latched hardware error (overload, ...)")
    a.add_argument("--baud", type=_baud, help="default: the robot's dxl_baud")
    a.add_argument("--id", type=_id, required=True, help="servo ID")

    a = action("setup", "set IDs, modes, return delay and baud as robot.toml says")
    a.add_argument("--baud", type=_baud, action="append",
                   help="where to look for the servos (repeatable; default: all common)")
    a.add_argument("--role", choices=sorted(dxl.ROLES),
                   help="exactly one servo connected: give it this role's ID")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    robot = load()
    if args.dxl_command == "setup":
        dxl.setup(args.port, robot, bauds=args.baud, role=args.role, log=print)
        return 0
    if args.dxl_command == "scan":
        return _scan(args)
    baud = args.baud or int(robot["dxl_baud"])
    with dxl.DxlPort(args.port, baud) as port:
        if args.dxl_command == "info":
            ids = args.ids or [int(robot[key]) for key, _ in dxl.ROLES.values()]
            for i, dxl_id in enumerate(ids):
                rows = dxl.info(port, dxl_id).rows()
                width = max(len(k) for k, _ in rows)
                print(("\n" if i else "") + "\n".join(f"{k:<{width}}  {v}" for k, v in rows))
        elif args.dxl_command == "set-id":
            dxl.set_id(port, args.id, args.new_id)
            print(f"servo {args.id} is now ID {args.new_id} ({baud} bit/s)")
        elif args.dxl_command == "reboot":
            errors = dxl.reboot(port, args.id)
            print(f"servo {args.id} rebooted"
                  + (f" (it had: {', '.join(errors)})" if errors else ""))
        elif args.dxl_command == "set-baud":
            dxl.set_baud(port, args.id, args.new_baud)
            print(f"servo {args.id} now talks at {args.new_baud} bit/s")
    return 0


def _scan(args: argparse.Namespace) -> int:
    bauds = args.baud or list(dxl.COMMON_BAUDS)
    with dxl.DxlPort(args.port, bauds[0]) as port:
        found = dxl.scan(port, bauds, ids=args.ids,
                         progress=lambda b: print(f"scanning {b} bit/s ...", flush=True))
    if not found:
        print(f"no servo answered on {args.port} at {', '.join(map(str, bauds))} bit/s "
              "(powered? wired? for the OpenCR: is the USB-to-Dynamixel bridge sketch "
              "running?)")
        return 1
    print(f"{'baud':>8}  {'id':>3}  model               firmware")
    for f in found:
        print(f"{f.baud:>8}  {f.id:>3}  {f.model_name:<18}  {f.firmware}")
    return 0
