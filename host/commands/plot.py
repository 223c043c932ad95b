"""`balbot plot FILE.csv -o FILE.png`: plot a telemetry recording (balbot telemetry
--record): path vs reference, attitude, speeds, tracking errors, controls, faults."""

from __future__ import annotations

import argparse
from pathlib import Path

from host import telemetry_io


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("plot", help="plot a telemetry recording", description=__doc__)
    p.add_argument("csv", type=Path, help="recording from balbot telemetry --record")
    p.add_argument("-o", "--output", type=Path, default=None,
                   help="image to write (default: FILE.png next to the recording)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cols = telemetry_io.read_csv(args.csv)
    if not len(cols["seq"]):
        from host.errors import BalbotError
        raise BalbotError(f"{args.csv}: the recording has no frames")
    out = args.output or args.csv.with_suffix(".png")
    telemetry_io.plot(cols, out, title=str(args.csv.name))
    print(f"{out} ({len(cols['seq'])} frames, {telemetry_io.seq_gaps(cols)} missing "
          "by sequence number)")
    return 0
