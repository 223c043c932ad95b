"""`balbot telemetry --port P [--record FILE.csv|FILE.mcap] [--duration S]`: live view of
the robot's telemetry; with --record every frame is written (CSV with units, or MCAP with
the Foxglove channels and the robot's identity and parameters), and frames lost on the way
(sequence gaps, CRC errors) are counted and reported at the end."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

from balbot.cli.commands.info import add_port_arguments, positive_float
from balbot.common import protocol as P
from balbot.host.checks import positive_int
from balbot.host.link import LinkStats, Robot, default_port
from balbot.host.recording import attach, check_writable
from balbot.host.robot_clock import RobotClock
from rich.console import Console
from rich.live import Live
from rich.table import Table

_VIEW_HZ = 10.0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("telemetry", help="live telemetry view and CSV recording",
                              description=__doc__)
    add_port_arguments(p)
    add_record_argument(p)
    p.add_argument("--duration", type=positive_float, default=None, metavar="S",
                   help="stop after S seconds of robot time (the robot's clock, telemetry "
                        "t_ms, as track --duration; an emulator at --speed 10 takes a "
                        "tenth of the wall time) (default: until Ctrl-C)")
    p.add_argument("--frames", type=positive_int, default=None, metavar="N",
                   help="stop after N frames (N >= 1)")
    p.add_argument("--quiet", action="store_true", help="no live view, only the summary")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    console = Console(stderr=True)
    live_view = not args.quiet and console.is_terminal
    recorder = None
    frames, last = 0, None
    if args.record:
        check_writable(args.record)
    try:
        with Robot.connect(default_port(args.port), timeout=args.timeout) as robot:
            # Only now: opening the recording truncates it, and a failed connect must not
            # destroy an earlier one.
            recorder = attach(robot, args.record, timeout=args.timeout) if args.record \
                else None
            robot.on_log = lambda level, text: console.print(f"[dim]robot {level}:[/] {text}")
            live = Live(console=console, auto_refresh=False) if live_view else None
            shown = 0.0
            try:
                if live:
                    live.start()
                clock, t0 = RobotClock(), None
                for tel in robot.telemetry(timeout=max(args.timeout, 1.0)):
                    now_ms = clock.update(tel["t_ms"])
                    t0 = now_ms if t0 is None else t0
                    if args.duration is not None and now_ms - t0 >= 1000 * args.duration:
                        break
                    frames += 1
                    last = tel
                    if live and tel["host_time"] - shown >= 1.0 / _VIEW_HZ:
                        shown = tel["host_time"]
                        live.update(_view(tel, robot.stats, frames, _columns(console)),
                                    refresh=True)
                    if args.frames is not None and frames >= args.frames:
                        break
            except KeyboardInterrupt:
                pass
            finally:
                if recorder:    # stop the tap now: the file ends where the count ends
                    recorder.close()
                    frames = recorder.frames
                if live:
                    if last:
                        live.update(_view(last, robot.stats, frames, _columns(console)),
                                    refresh=True)
                    live.stop()
                stats = robot.stats
    finally:
        if recorder:
            recorder.close()
    _summary(console, frames, stats, args.record)
    return 0


def _columns(console: Console) -> int:
    """Name/value pairs per row: 3 on a wide terminal, 2 on 80 columns (each pair needs
    at most 36: a 15-character name and a 16-character value, with padding)."""
    return max(1, min(3, console.width // 38))


#: Angles are shown in degrees (as everywhere a person reads them); the wire stays rad.
_DEG_UNITS = {"rad": "deg", "rad/s": "deg/s"}
def add_record_argument(p: argparse.ArgumentParser) -> None:
    """--record, shared by telemetry, track, teleop and serve."""
    p.add_argument("--record", type=Path, default=None, metavar="FILE.mcap|FILE.csv",
                   help="record every telemetry frame: .mcap (Foxglove channels, parameters "
                        "and firmware identity in its metadata) or .csv (balbot plot reads it)")


def _view(tel: dict[str, Any], stats: LinkStats, frames: int, columns: int = 3) -> Table:
    """All fields in a compact grid (``columns`` name/value pairs per row) so the whole
    frame fits a 24-line terminal; angles and their rates in degrees."""
    t = Table(title=f"telemetry seq {tel['seq']}: {frames} frames, {stats.seq_gaps} lost, "
              f"{stats.crc_errors} CRC errors", show_header=False, box=None, padding=(0, 1))
    for _ in range(columns):
        t.add_column(style="cyan", justify="right")
        t.add_column(min_width=16)
    units = P.TelemetryMsg.UNITS
    cells: list[str] = []
    for name in P.TelemetryMsg.FIELDS:
        v = tel[name]
        if name == "mode":
            text = f"[bold]{P.enum_name('mode', v)}[/]"
        elif name == "faults":
            text = f"[yellow]{', '.join(P.fault_names(v))}[/]" if v else "none"
        else:
            unit = units.get(name, "")
            if unit in _DEG_UNITS:
                v, unit = math.degrees(v), _DEG_UNITS[unit]
            text = f"{v:.4g}" if isinstance(v, float) else str(v)
            text += f" [dim]{unit}[/]" if unit and " " not in unit else ""
        cells += [name, text]
    rows = -(-len(P.TelemetryMsg.FIELDS) // columns)
    for r in range(rows):
        row: list[str] = []
        for c in range(columns):
            i = c * rows + r
            row += cells[2 * i:2 * i + 2] if 2 * i < len(cells) else ["", ""]
        t.add_row(*row)
    return t


def _summary(console: Console, frames: int, stats: LinkStats, record: Path | None) -> None:
    lost = stats.seq_gaps
    bad = stats.crc_errors + stats.malformed + stats.oversized + stats.unknown_id
    where = f", recorded to {record}" if record else ""
    style = "yellow" if lost or bad or stats.telemetry_overflow else "green"
    console.print(f"[{style}]{frames} telemetry frames{where}; {lost} frames missing by "
                  f"sequence number, {bad} bad frames ({stats.crc_errors} CRC), "
                  f"{stats.telemetry_overflow} dropped by a full host queue[/]", soft_wrap=True)
    sys.stderr.flush()
    time.sleep(0)   # let rich finish writing before the process exits
