"""`make bench`: run every tests/bench/bench_*.py ``run() -> dict`` and print the figures.

Figures only: nothing here passes or fails on speed. All keys go to one JSON file."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
import traceback
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.bench")
    ap.add_argument("--out", default="build/bench.json")
    ap.add_argument("--only", action="append", default=[], help="module name, e.g. bench_sim")
    args = ap.parse_args(argv)
    here = Path(__file__).parent
    mods = sorted(p.stem for p in here.glob("bench_*.py"))
    if args.only:
        mods = [m for m in mods if m in args.only]
    figures: dict[str, object] = {}
    failed: list[str] = []
    for name in mods:
        t0 = time.perf_counter()
        print(f"== {name}", flush=True)
        try:
            res = importlib.import_module(f"tests.bench.{name}").run()
        except Exception:  # a broken benchmark is reported, the others still run
            traceback.print_exc()
            failed.append(name)
            continue
        for k, v in res.items():
            if k in figures:
                raise SystemExit(f"bench key {k!r} from {name} is already used")
            figures[k] = v
            print(f"{k:40s} {v}")
        print(f"   ({time.perf_counter() - t0:.1f} s)", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(figures, indent=2, sort_keys=True) + "\n")
    print(f"wrote {out} ({len(figures)} figures)")
    if failed:
        print(f"benchmarks that failed to run: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
