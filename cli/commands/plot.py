"""`balbot plot FILE.csv -o FILE.png`: plot a telemetry recording (balbot telemetry
--record): path vs reference, attitude, speeds, tracking errors, controls, faults."""

from __future__ import annotations

import argparse
from pathlib import Path

from balbot.host import telemetry_io
from balbot.host.errors import BalbotError


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("plot", help="plot a telemetry recording", description=__doc__)
    p.add_argument("csv", type=Path, help="recording from balbot telemetry --record")
    p.add_argument("-o", "--output", type=Path, default=None,
                   help="image to write (default: FILE.png next to the recording)")
    p.set_defaults(func=run)


#: Columns the figure cannot do without (the other panels skip what is missing).
REQUIRED = ("t_us", "x", "y", "x_ref", "y_ref", "faults", "mode")


def run(args: argparse.Namespace) -> int:
    try:
        cols = telemetry_io.read_csv(args.csv)
    except UnicodeDecodeError as exc:
        raise BalbotError(f"{args.csv}: not UTF-8 text (byte {exc.start}): not a balbot "
                          "telemetry recording") from None
    if not len(cols["seq"]):
        raise BalbotError(f"{args.csv}: the recording has no frames")
    missing = [c for c in REQUIRED if c not in cols]
    if missing:
        raise BalbotError(f"{args.csv}: not a complete balbot telemetry recording (no "
                          f"{', '.join(missing)} column{'s' if len(missing) > 1 else ''})")
    out = args.output or args.csv.with_suffix(".png")
    if not out.parent.is_dir():
        raise BalbotError(f"cannot write {out}: no directory {out.parent}")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    formats = FigureCanvasAgg(Figure()).get_supported_filetypes()
    if out.suffix.lstrip(".").lower() not in formats:
        raise BalbotError(f"cannot write {out}: unknown image type {out.suffix or '(none)'!r}"
                          f"; one of {', '.join('.' + f for f in sorted(formats))}")
    try:
        telemetry_io.plot(cols, out, title=str(args.csv.name))
    except OSError as exc:
        raise BalbotError(f"cannot write {out}: {exc.strerror or exc}") from None
    print(f"{out} ({len(cols['seq'])} frames, {telemetry_io.seq_gaps(cols)} missing "
          "by sequence number)")
    return 0
