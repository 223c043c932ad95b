"""`balbot ports`: the serial ports of this machine, OpenCR boards (USB 0483:5740) marked,
and the emulators running now (`balbot emulate`: its port, dxl-port and truth socket)."""

from __future__ import annotations

import argparse
import json

from balbot.hil.registry import running
from balbot.host.link import list_ports
from rich.console import Console
from rich.table import Table


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("ports", help="list serial ports (OpenCR marked) and emulators",
                              description=__doc__)
    p.add_argument("--json", action="store_true",
                   help="print JSON: {\"ports\": [...], \"emulators\": [...]}")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    ports = list_ports()
    emulators = running()
    if args.json:
        print(json.dumps({
            "ports": [{"device": p.device, "vid": p.vid, "pid": p.pid,
                       "description": p.description, "serial_number": p.serial_number,
                       "opencr": p.is_opencr} for p in ports],
            "emulators": [{k: e.get(k) for k in ("pid", "port", "dxl_port", "truth")}
                          for e in emulators]}, indent=2))
        return 0
    console = Console()
    if not ports:
        console.print("no serial ports found (is the robot plugged in? the OpenCR shows up "
                      "as /dev/ttyACM*)")
    else:
        table = Table("port", "USB id", "description", "serial number", "board")
        for p in ports:
            usb = f"{p.vid:04x}:{p.pid:04x}" if p.vid is not None and p.pid is not None else "-"
            table.add_row(p.device, usb, p.description, p.serial_number or "-",
                          "[bold green]OpenCR[/]" if p.is_opencr else "")
        console.print(table)
    if emulators:
        table = Table("emulator pid", "port", "dxl-port", "truth socket",
                      title="running emulators (balbot emulate)")
        for e in emulators:
            table.add_row(str(e.get("pid")), str(e.get("port")), str(e.get("dxl_port")),
                          str(e.get("truth")))
        console.print(table)
    return 0
