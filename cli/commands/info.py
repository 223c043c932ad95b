"""`balbot info --port P`: handshake with the robot and show what it runs."""

from __future__ import annotations

import argparse
import json
import math

from balbot.codegen import robot as robot_description
from balbot.common import protocol as P
from balbot.host.link import Robot, default_port
from rich.console import Console
from rich.table import Table


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("info", help="robot versions, mode and faults",
                              description=__doc__)
    add_port_arguments(p)
    p.add_argument("--no-spec-check", action="store_true",
                   help="show the robot even when its protocol spec differs from this host's")
    p.add_argument("--json", action="store_true", help="print JSON (the hello_reply fields, "
                   "mode and faults by name, and this host's spec)")
    p.set_defaults(func=run)


def add_port_arguments(p: argparse.ArgumentParser) -> None:
    """--port and --timeout, shared by the commands that talk to a robot."""
    p.add_argument("--port", default=None,
                   help="serial port or pyserial URL (default: the one OpenCR plugged in)")
    p.add_argument("--timeout", type=positive_float, default=2.0,
                   help="seconds to wait for the robot's answer (default 2)")
    p.add_argument("--token", default=None,
                   help="token for a `balbot serve` beyond loopback (socket:// ports); "
                        "shows in ps: prefer $BALBOT_TOKEN or --token-file")
    p.add_argument("--token-file", default=None, metavar="FILE",
                   help="read the token for a `balbot serve` from FILE (default: "
                        "$BALBOT_TOKEN)")
    p.add_argument("--take-control", action="store_true",
                   help="through a `balbot serve`: take control from the client that "
                        "holds it (it is told and stops); also before the command")


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (nan, inf, 0 and negatives are refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, not {text}")
    return value


def run(args: argparse.Namespace) -> int:
    port = default_port(args.port)
    with Robot.connect(port, timeout=args.timeout, check_spec=not args.no_spec_check) as robot:
        info = robot.info
    host_robot = robot_description.load()
    if args.json:
        print(json.dumps({
            "port": port, **P.to_dict(info), "spec_hash": f"0x{info.spec_hash:08x}",
            "mode": P.enum_name("mode", info.mode), "faults": P.fault_names(info.faults),
            "servo_setup": P.enum_name("servo_setup", info.servo_setup),
            "servos": P.servo_setup_summary(info),
            "host": {"protocol_version": P.PROTOCOL_VERSION,
                     "spec_hash": f"0x{P.SPEC_HASH:08x}",
                     "robot_digest": host_robot.digest()}}, indent=2))
        return 0
    same = "[green]same[/]"

    def compare(robot_value: object, host_value: object) -> str:
        return same if robot_value == host_value else f"[red]host: {host_value}[/]"

    t = Table("", "robot", "vs this host", title=f"robot on {port}", show_lines=False)
    t.add_row("protocol version", str(info.protocol_version),
              compare(info.protocol_version, P.PROTOCOL_VERSION))
    t.add_row("spec hash", f"0x{info.spec_hash:08x}",
              compare(f"0x{info.spec_hash:08x}", f"0x{P.SPEC_HASH:08x}"))
    t.add_row("robot description", info.robot_digest,
              compare(info.robot_digest, host_robot.digest()))
    t.add_row("firmware", info.firmware_version, "")
    t.add_row("control rate", f"{info.control_rate_hz} Hz",
              compare(info.control_rate_hz, int(host_robot["control_rate_hz"])))
    t.add_row("parameters", str(info.param_count),
              compare(info.param_count, len(host_robot.tunables())))
    t.add_row("mode", P.enum_name("mode", info.mode), "")
    servos = P.servo_setup_summary(info)
    t.add_row("servos", servos if info.servo_setup == 0 else f"[red]{servos}[/]", "")
    faults = P.fault_names(info.faults)
    t.add_row("faults", f"[yellow]{', '.join(faults)}[/]" if faults else "none", "")
    Console().print(t)
    return 0
