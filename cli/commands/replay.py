"""`balbot replay run.mcap [--plant-file robot-id.toml]`: a `balbot experiment` recording's
references and commands run again in the simulator (the same firmware law on the CasADi
plant `balbot sim` runs; hil/replay.py), and the robot compared with the simulation: RMS
differences printed (pitch, speed, yaw rate, pitch rate, the odometry's path), a
side-by-side plot, an MCAP with both. Without --plant-file the simulated robot is
robot.toml's."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from balbot.host.errors import BalbotError

__all__ = ["add_parser", "run"]


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("replay", help="replay a recorded experiment in the simulator "
                              "and compare", description=__doc__)
    p.add_argument("recording", metavar="RUN.mcap", help="from balbot experiment --record")
    p.add_argument("--plant-file", metavar="FILE.toml",
                   help="the simulated robot (`balbot identify --out`); default robot.toml")
    p.add_argument("--plant-param", action="append", default=[], metavar="NAME=VALUE",
                   help="change the simulated robot (on top of --plant-file)")
    p.add_argument("--nominal", action="store_true",
                   help="also replay robot.toml's robot, for comparison (plot and MCAP)")
    p.add_argument("--plot", metavar="FILE.png", help="robot against simulation")
    p.add_argument("--out", metavar="FILE.mcap", help="the robot and the simulation in one MCAP")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from balbot.cli.commands.sim import check_image_path
    from balbot.codegen.robot import RobotDescriptionError, load, parse_overrides
    from balbot.hil.plant_file import merged_overrides
    from balbot.hil.replay import (
        RecordingError,
        Replayer,
        compare,
        plot_comparison,
        read_recording,
        write_both,
    )
    from balbot.host.checks import writable_file

    if args.plot:
        check_image_path(args.plot, "--plot")
    if args.out:
        if not str(args.out).lower().endswith(".mcap"):
            raise BalbotError(f"--out {args.out}: an MCAP file name (FILE.mcap)")
        writable_file(args.out, "--out")
    nominal = load()
    try:
        plant = merged_overrides(args.plant_file, parse_overrides(args.plant_param), nominal)
        rec = read_recording(args.recording, nominal)
        outs = {"sim": Replayer(rec, nominal=nominal, base=plant).run()}
        if args.nominal and plant:
            outs["sim robot.toml"] = Replayer(rec, nominal=nominal).run()
    except (RobotDescriptionError, RecordingError) as exc:
        raise BalbotError(str(exc)) from None
    figures = {name: compare(rec, out) for name, out in outs.items()}
    if args.json:
        print(json.dumps(figures if len(figures) > 1 else figures["sim"], indent=2))
    else:
        for name, m in figures.items():
            label = args.plant_file if name == "sim" and plant else "robot.toml"
            print(f"{label}: RMS robot - simulation over {m['replayed_s']:.1f} s"
                  + (" (the simulated robot fell)" if m["fell"] else ""))
            for k, v in m.items():
                if k.startswith("rms_"):
                    print(f"  {k[4:]:28s} {v:.4f}")
    if args.plot:
        plot_comparison(rec, outs, args.plot,
                        f"{Path(args.recording).name}: robot against simulation"
                        + (f" ({args.plant_file})" if args.plant_file else ""))
        print(f"plot: {args.plot}", file=sys.stderr)
    if args.out:
        n = write_both(rec, outs, args.out, {"replay": {
            "recording": str(args.recording), "plant_file": str(args.plant_file or ""),
            "plant": ", ".join(f"{k}={v!r}" for k, v in plant.items()),
            **{f"{name}.{k}": repr(v) for name, m in figures.items() for k, v in m.items()}}})
        print(f"wrote {n} messages to {args.out}", file=sys.stderr)
    return 0
