"""`balbot identify run.mcap --out robot-id.toml`: grey-box identification of the robot from
a `balbot experiment` recording (hil/identify.py): com_height, body_mass, body_iyy,
viscous_friction, imu_pitch_bias_deg, the servos' velocity response (velocity_i_gain) and
actuation_latency, fitted so the CasADi plant `balbot sim` runs reproduces the recording in
closed loop. Prints each value with its 1-sigma uncertainty; writes them as a plant file
([plant] table) for `balbot sim / emulate / sweep / replay --plant-file`. Takes minutes: a
few dozen replays of the run."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from balbot.host.errors import BalbotError

__all__ = ["add_parser", "run"]


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("identify", help="fit the simulated robot to a recorded "
                              "experiment", description=__doc__)
    p.add_argument("recording", metavar="RUN.mcap", help="from balbot experiment --record")
    p.add_argument("--out", type=Path, default=Path("robot-id.toml"), metavar="FILE.toml",
                   help="the plant file to write (default robot-id.toml)")
    p.add_argument("--max-iterations", type=int, default=30,
                   help="Levenberg-Marquardt iterations at most (default 30)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from balbot.codegen.robot import load
    from balbot.hil.identify import identify
    from balbot.hil.plant_file import write_plant_file
    from balbot.hil.replay import RecordingError, read_recording
    from balbot.host.checks import writable_file

    writable_file(args.out, "--out")
    if args.max_iterations < 1:
        raise BalbotError("--max-iterations must be at least 1")
    nominal = load()
    try:
        rec = read_recording(args.recording, nominal)
    except RecordingError as exc:
        raise BalbotError(str(exc)) from None
    res = identify(rec, nominal=nominal, max_iterations=args.max_iterations,
                   progress=lambda s: print(s, file=sys.stderr, flush=True))
    write_plant_file(args.out, res.values, res.sigma,
                     note=f"balbot identify {Path(args.recording).name}: the robot's plant, "
                          f"fitted (hil/identify.py)",
                     info={"recording": str(args.recording), "cost": res.cost,
                           "cost_nominal": res.cost_nominal, "replays": res.replays,
                           "seconds": round(res.seconds, 1)})
    if args.json:
        print(json.dumps({"values": res.values, "sigma": res.sigma, "nominal": res.nominal,
                          "cost": res.cost, "cost_nominal": res.cost_nominal,
                          "replays": res.replays, "seconds": res.seconds}, indent=2))
    else:
        for name, v in res.values.items():
            nom = res.nominal[name]
            rel = f"{100 * (v / nom - 1):+6.1f} % of robot.toml" if nom else \
                f"robot.toml {nom:g}"
            print(f"{name:20s} {v:.6g} +- {res.sigma[name]:.2g}   ({rel})")
        print(f"cost {res.cost:.4g} (robot.toml's robot: {res.cost_nominal:.4g}); "
              f"{res.replays} replays, {res.seconds:.0f} s")
    print(f"plant file: {args.out}", file=sys.stderr)
    return 0
