"""`balbot emulate-ctl ACTION`: the running emulator's controls, on its truth socket (the
side channel the firmware cannot see; `balbot emulate` prints it as `truth: PATH`).

  place [--x M --y M --yaw DEG --pitch DEG]   pick the robot up and put it down at rest
  place --stand                               ... on a bring-up stand: the body held, the
                                              wheels off the floor (they spin freely)
  reset                                       place it back at the origin, upright
  fault SPEC                                  inject a fault now (see balbot emulate --help)
  pause | resume                              stop / restart the emulator's clock
  state                                       the ground truth now (JSON)
  stats                                       emulator counters (JSON)

Without --truth: the one emulator `balbot ports` lists."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

from balbot.codegen.emu_faults import load as fault_kinds
from balbot.host.checks import finite_float
from balbot.host.errors import BalbotError
from balbot.host.jsonout import finite

TRUTH_ENV = "BALBOT_TRUTH"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("emulate-ctl", help="place, fault, pause, resume, reset a "
                              "running emulator", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--truth", default=None, metavar="SOCKET",
                   help=f"the emulator's truth socket (default: ${TRUTH_ENV}, else the one "
                        "running emulator)")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for an answer")
    sub = p.add_subparsers(dest="ctl", required=True, metavar="ACTION")
    a = sub.add_parser("place", help="put the robot down at rest at a pose")
    a.add_argument("--x", type=finite_float, default=0.0, help="m")
    a.add_argument("--y", type=finite_float, default=0.0, help="m")
    a.add_argument("--yaw", type=finite_float, default=0.0, help="deg")
    a.add_argument("--pitch", type=_pitch_deg, default=0.0,
                   help="deg (0: upright; at most +-90, lying on the floor)")
    a.add_argument("--stand", action="store_true",
                   help="on a bring-up stand: body held still, wheels free (balbot bringup); "
                        "a place without it puts the robot back on the floor")
    sub.add_parser("reset", help="place the robot at the origin, upright, at rest")
    a = sub.add_parser("fault", help="inject a fault now")
    a.add_argument("spec", help="e.g. push:force=30  servo-missing:id=2  imu-fail:until=2; "
                                f"kinds: {', '.join(fault_kinds())}")
    sub.add_parser("pause", help="stop the emulator's clock")
    sub.add_parser("resume", help="restart the emulator's clock")
    sub.add_parser("state", help="print the ground truth now as JSON")
    sub.add_parser("stats", help="print the emulator's counters as JSON")
    p.set_defaults(func=run)


def _pitch_deg(text: str) -> float:
    """argparse type: a finite pitch within the place range (hil.world)."""
    from balbot.hil.world import PLACE_PITCH_MAX_DEG

    value = finite_float(text)
    if abs(value) > PLACE_PITCH_MAX_DEG:
        raise argparse.ArgumentTypeError(f"{text} deg is beyond +-{PLACE_PITCH_MAX_DEG:g} deg "
                                         "(lying on the floor)")
    return value


def truth_socket(given: str | None) -> str:
    """--truth, $BALBOT_TRUTH, or the single running emulator's socket."""
    if given:
        return given
    if os.environ.get(TRUTH_ENV):
        return os.environ[TRUTH_ENV]
    from balbot.hil.registry import running

    emus = running()
    if len(emus) == 1:
        return str(emus[0]["truth"])
    if not emus:
        raise BalbotError("no --truth given and no emulator running (start one with "
                          "balbot emulate; it prints truth: PATH)")
    raise BalbotError(f"no --truth given and {len(emus)} emulators running: pick one with "
                      f"--truth ({', '.join(str(e['truth']) for e in emus)})")


def run(args: argparse.Namespace) -> int:
    from balbot.hil.truth import EmulatorError, TruthClient
    from balbot.hil.world import FaultError, fault_values

    if args.ctl == "fault":     # what needs no robot: before asking the emulator
        try:
            fault_values(args.spec)
        except FaultError as exc:
            raise BalbotError(f"fault {args.spec}: {exc}") from None
    path = truth_socket(args.truth)
    if not os.path.exists(path):
        raise BalbotError(f"no truth socket {path}: is the emulator running? (balbot ports "
                          "lists the running emulators)")
    try:
        client = TruthClient(path, timeout=args.timeout)
    except OSError as exc:
        raise BalbotError(f"cannot connect to {path}: {exc.strerror or exc} (is the emulator "
                          "running?)") from None
    try:
        with client:
            return _act(client, args)
    except EmulatorError as exc:
        raise BalbotError(f"emulator: {exc}") from None
    except OSError as exc:
        raise BalbotError(f"{path}: {exc.strerror or exc}") from None


def _act(client: object, args: argparse.Namespace) -> int:
    req = client.request  # type: ignore[attr-defined]
    if args.ctl in ("place", "reset"):
        pose = ((args.x, args.y, args.yaw, args.pitch) if args.ctl == "place"
                else (0.0, 0.0, 0.0, 0.0))
        stand = args.ctl == "place" and args.stand
        r = req("place", x=pose[0], y=pose[1], yaw=math.radians(pose[2]),
                pitch=math.radians(pose[3]), stand=stand)
        print(f"placed at x {pose[0]:g} m, y {pose[1]:g} m, yaw {pose[2]:g} deg, pitch "
              f"{pose[3]:g} deg{' on the stand (wheels off the floor)' if stand else ''} "
              f"(robot time {r['t_us'] / 1e6:.3f} s)")
    elif args.ctl == "fault":
        r = req("fault", spec=args.spec)
        print(f"fault {r.get('fault', args.spec)} injected at robot time "
              f"{r['t_us'] / 1e6:.3f} s")
    elif args.ctl in ("pause", "resume"):
        r = req(args.ctl)
        print(f"{args.ctl}d at robot time {r['t_us'] / 1e6:.3f} s")
    else:
        r = req("truth" if args.ctl == "state" else "stats")
        r.pop("ok", None)
        bad: list[str] = []
        # JSON has no NaN/Infinity: a diverged state prints null there, and says so
        print(json.dumps(finite(r, "", bad), indent=2, allow_nan=False))
        if bad:
            print(f"balbot emulate-ctl: the emulator's {', '.join(bad)} are not finite "
                  "(shown as null): the simulation diverged; balbot emulate-ctl reset",
                  file=sys.stderr)
            return 1
    return 0
