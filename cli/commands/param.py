"""`balbot param list|get|set|save|load|diff|commit|reset|status --port P`: live tuning of
the robot's parameters (the tunables of codegen/robot.toml). Values are checked against their
bounds here and again on the robot; a refused value leaves the parameter unchanged. Enum
parameters (controller) take their names: `balbot param set controller lqr`.

save/load/diff use a host-side TOML file ([params] name = value, [meta] informative);
load checks every value in the file before it sends any, and sends only those that differ.
`commit` writes the live table to the robot's EEPROM (mode idle only); the robot loads it
at every boot when it is valid, else it boots on the generated defaults and `status` says
why. `reset` sets the defaults live (`--commit`: and stores them)."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path
from typing import Any

from balbot.cli.commands.info import add_port_arguments
from balbot.codegen import robot as robot_description
from balbot.common import protocol as P
from balbot.host import param_file
from balbot.host.checks import writable_file
from balbot.host.errors import BalbotError, ParamError
from balbot.host.link import CommandRefused, ParamInfo, Robot, default_port
from rich.console import Console
from rich.table import Table


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("param", help="list, read, set, save and load live parameters",
                              description=__doc__)
    sub = p.add_subparsers(dest="param_command", required=True, metavar="ACTION")
    a = sub.add_parser("list", help="every parameter with value, bounds and unit")
    add_port_arguments(a)
    a.add_argument("--json", action="store_true", help="print JSON (a list of objects)")
    a = sub.add_parser("get", help="one parameter")
    a.add_argument("name", help="parameter name, as in codegen/robot.toml (e.g. k_alpha)")
    add_port_arguments(a)
    a.add_argument("--json", action="store_true", help="print JSON (one object)")
    a = sub.add_parser("set", help="set one parameter (bounds checked)")
    a.add_argument("name", help="parameter name, as in codegen/robot.toml (e.g. k_alpha)")
    a.add_argument("value", help="new value, within the parameter's [min, max]; an enum "
                                 "parameter also takes a name (controller lqr)")
    # argparse takes "-inf", "-nan" and "-1e5" for options (its negative-number pattern
    # knows only -1 and -.5), then says "arguments are required: value"; as values here
    # they reach the bounds check and its one-line error.
    a._negative_number_matcher = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)
    add_port_arguments(a)
    add_file_parsers(sub)
    add_store_parsers(sub)
    p.set_defaults(func=run)


def add_file_parsers(sub: argparse._SubParsersAction) -> None:
    """save / load / diff: the host-side parameter files."""
    a = sub.add_parser("save", help="write every live parameter to a TOML file")
    a.add_argument("file", type=Path, metavar="FILE.toml")
    add_port_arguments(a)
    a = sub.add_parser("load", help="set the parameters of a TOML file (all checked first)")
    a.add_argument("file", type=Path, metavar="FILE.toml")
    add_port_arguments(a)
    a = sub.add_parser("diff", help="parameters whose live value differs from a TOML file "
                                    "(exit 1 when any does)")
    a.add_argument("file", type=Path, metavar="FILE.toml")
    add_port_arguments(a)
    a.add_argument("--json", action="store_true", help="print JSON")


def run(args: argparse.Namespace) -> int:
    console = Console()
    if args.param_command in ("save", "load", "diff"):
        return run_file(args, console)
    value = None
    if args.param_command == "set":     # before connecting: a typo costs no handshake
        value = param_file.parse_value(args.name, args.value)
    with Robot.connect(default_port(args.port), timeout=args.timeout) as robot:
        if args.param_command in STORE_COMMANDS:
            return run_store(args, robot)
        if args.param_command == "list":
            _show(console, robot.param_list(timeout=args.timeout), args.json)
        elif args.param_command == "get":
            _show(console, [robot.param_get(args.name, timeout=args.timeout)], args.json,
                  one=True)
        elif args.param_command == "set":
            assert value is not None
            old = robot.param_get(args.name, timeout=args.timeout)
            new = robot.param_set(args.name, value, timeout=args.timeout)
            console.print(f"{new.name}: {param_file.display_value(new.name, old.value)} -> "
                          f"[bold]{param_file.display_value(new.name, new.value)}[/] "
                          f"(bounds [{new.min:g}, {new.max:g}])", highlight=False)
    return 0


def run_file(args: argparse.Namespace, console: Console) -> int:
    """save / load / diff (separate from run so the EEPROM actions merge cleanly)."""
    if args.param_command == "save":
        writable_file(args.file, "param save")
    else:
        wanted, _ = param_file.read(args.file)    # a bad file fails before connecting
    with Robot.connect(default_port(args.port), timeout=args.timeout) as robot:
        live = {p.name: p for p in robot.param_list(timeout=args.timeout)}
        if args.param_command == "save":
            info = robot.info
            meta: dict[str, str | int] = {
                "spec_hash": f"0x{info.spec_hash:08x}", "robot_digest": info.robot_digest,
                "firmware": info.firmware_version, "port": robot.name}
            param_file.write(args.file, {n: p.value for n, p in live.items()}, meta)
            console.print(f"{len(live)} parameters saved to {args.file}", highlight=False)
            return 0
        unknown = [n for n in wanted if n not in live]
        if unknown:
            import difflib
            close = difflib.get_close_matches(unknown[0], list(live), n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise ParamError(f"{args.file}: the robot has no parameter {unknown[0]}{hint}"
                             "; nothing was changed")
        differ = [n for n, v in wanted.items() if not _same(live[n].value, v)]
        if args.param_command == "diff":
            return _diff(console, args, live, wanted, differ)
        for name in differ:                      # every value checked before any is sent
            p = live[name]
            if not p.min <= wanted[name] <= p.max:
                raise ParamError(f"{args.file}: {name} = {wanted[name]:g} is outside its "
                                 f"bounds [{p.min:g}, {p.max:g}]; nothing was changed")
        for name in differ:
            old = live[name].value
            new = robot.param_set(name, wanted[name], timeout=args.timeout)
            console.print(f"{name}: {param_file.display_value(name, old)} -> "
                          f"{param_file.display_value(name, new.value)}", highlight=False)
        console.print(f"{len(differ)} of {len(wanted)} parameters changed from {args.file}",
                      highlight=False)
    return 0


def _same(live: float, wanted: float) -> bool:
    """Equal as the robot stores them (float32)."""
    return param_file.format_f32(live) == param_file.format_f32(wanted)


def _diff(console: Console, args: argparse.Namespace, live: dict[str, ParamInfo],
          wanted: dict[str, float], differ: list[str]) -> int:
    rows = [{"name": n, "robot": live[n].value, "file": wanted[n]} for n in differ]
    if args.json:
        print(json.dumps({"differ": rows, "same": len(wanted) - len(differ),
                          "not_in_file": [n for n in live if n not in wanted]}, indent=2))
    elif rows:
        t = Table("name", "robot", args.file.name)
        for r in rows:
            t.add_row(r["name"], param_file.display_value(r["name"], r["robot"]),
                      param_file.display_value(r["name"], r["file"]))
        console.print(t)
    else:
        console.print(f"the robot's parameters equal {args.file} ({len(wanted)} compared)",
                      highlight=False)
    return 1 if rows else 0


def _record(p: ParamInfo) -> dict[str, Any]:
    d = robot_description.load().params.get(p.name)
    rec: dict[str, Any] = {"id": p.id, "name": p.name,
                           "value": p.value if math.isfinite(p.value) else None,
                           "min": p.min, "max": p.max, "unit": d.unit if d else ""}
    enum = param_file.enum_of(p.name)
    if enum:
        rec["value_name"] = P.enum_name(enum, int(p.value))
    return rec


def _show(console: Console, params: list[ParamInfo], as_json: bool, one: bool = False) -> None:
    if as_json:
        recs = [_record(p) for p in params]
        json.dump(recs[0] if one else recs, sys.stdout, indent=2)
        print()
        return
    desc = robot_description.load().params
    t = Table("id", "name", "value", "min", "max", "unit", "description")
    for p in params:
        d = desc.get(p.name)
        t.add_row(str(p.id), p.name, param_file.display_value(p.name, p.value), f"{p.min:g}",
                  f"{p.max:g}", d.unit if d else "",
                  d.doc if d else "[yellow]not in this host's robot.toml[/]")
    console.print(t)


# --- persistent parameters (commit / reset / status): issue 9 ------------------------------
STORE_COMMANDS = ("commit", "reset", "status")


def add_store_parsers(sub: argparse._SubParsersAction) -> None:
    a = sub.add_parser("commit", help="store the live parameters in the robot's EEPROM "
                       "(mode idle); loaded at every boot")
    add_port_arguments(a)
    a = sub.add_parser("reset", help="every parameter back to its generated default")
    a.add_argument("--commit", action="store_true", help="also store the defaults in EEPROM")
    add_port_arguments(a)
    a = sub.add_parser("status", help="whether the live parameters came from EEPROM or are "
                       "the defaults, and why")
    add_port_arguments(a)


def store_line(st: Any) -> str:
    """One line for a param_store message, e.g. ``parameters: generated defaults (EEPROM:
    bad_crc, a table whose CRC does not match: corrupted)``."""
    source = P.enum_name("param_source", st.source)
    state = P.enum_name("param_store_state", st.state)
    what = "stored in EEPROM" if source == "stored" else "generated defaults"
    why = _STATE_DOC.get(state, "")
    mod = ", modified since" if st.modified else ""
    return (f"parameters: {what}{mod} (EEPROM: {state}{', ' + why if why else ''}; layout "
            f"{st.layout_version}, {st.count} parameters, {st.bytes} B)")


_STATE_DOC = {
    "ok": "a valid table", "empty": "nothing stored", "bad_crc": "corrupted (CRC)",
    "bad_layout": "another firmware's layout or robot", "bad_value": "a value out of bounds",
    "write_failed": "the last commit did not read back", "no_storage": "no EEPROM"}


def run_store(args: argparse.Namespace, robot: Robot) -> int:
    if args.param_command == "commit":
        try:
            st = robot.param_commit(timeout=max(args.timeout, 2.0))
        except CommandRefused as exc:
            raise BalbotError(f"param commit refused by the robot: {exc.reason} (switch to "
                              "mode idle first: `balbot stop`)") from None
        print(f"balbot param commit: written to EEPROM. {store_line(st)}")
    elif args.param_command == "reset":
        try:
            st = robot.param_reset(commit=args.commit, timeout=max(args.timeout, 2.0))
        except CommandRefused as exc:
            raise BalbotError(f"param reset refused by the robot: {exc.reason}") from None
        print(f"balbot param reset: defaults live{' and stored' if args.commit else ''}. "
              f"{store_line(st)}")
    else:
        print(store_line(robot.param_store(timeout=args.timeout)))
    return 0


__all__ = ["add_parser", "add_file_parsers", "add_store_parsers", "run", "run_file",
           "run_store"]
