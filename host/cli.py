"""`balbot` command line: a thin layer; each subcommand lives in host/commands/<name>.py
with ``add_parser(subparsers)`` that sets ``func(args) -> int``."""

from __future__ import annotations

import argparse
import importlib
import sys

from host.errors import BalbotError

COMMANDS = [
    "sim", "gen", "flash", "ports", "info", "teleop", "telemetry", "plot",
    "param", "track", "dxl", "emulate",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="balbot",
        description="Firmware generator and HIL harness for a knee-jointed self-balancing robot.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"host.commands.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except BalbotError as exc:
        print(f"balbot {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
