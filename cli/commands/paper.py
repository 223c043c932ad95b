"""`balbot paper`: the paper's four simulations (examples/paper.toml: yaw-rate and speed
SMC steps, the motion generator on the line and on the circle) on the C firmware + plant,
SMC, SMC + FBFN and LQR side by side: four figures and a table of their metrics in --out."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from balbot.host.errors import BalbotError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("paper", help="the paper's four simulations, SMC, FBFN and LQR: figures "
                                     "and a metrics table", description=__doc__)
    p.add_argument("--spec", help="scenario spec (default examples/paper.toml)")
    p.add_argument("--out", default="build/paper", help="output folder (default build/paper)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from balbot.codegen.robot import RobotDescriptionError
    from balbot.hil.paper import run_paper
    from balbot.hil.sweep.spec import SpecError, load_spec
    from balbot.host.checks import writable_file

    from balbot.paths import PACKAGE_ROOT

    spec_path = Path(args.spec) if args.spec else PACKAGE_ROOT / "examples" / "paper.toml"
    if not spec_path.is_file():
        raise BalbotError(f"{spec_path}: no such spec; give one with --spec FILE.toml "
                          f"(examples/paper.toml of the checkout)")
    out = Path(args.out)
    writable_file(out / "metrics.md", "--out")
    try:
        spec = load_spec(spec_path)
        doc = run_paper(spec, out)
    except SpecError as exc:
        raise BalbotError(str(exc)) from None
    except RobotDescriptionError as exc:
        raise BalbotError(str(exc)) from None
    print((out / "metrics.md").read_text().split("\n\n")[2])
    print(f"figures: {', '.join(str(out / f) for f in doc['figures'])}\n"
          f"table: {out / 'metrics.md'}, {out / 'metrics.json'}", file=sys.stderr)
    return 0
