"""`make bench`: run every tests/bench/bench_*.py ``run() -> dict`` and print the figures.

Figures only: nothing here passes or fails on speed. All keys go to one JSON file. A few
figures are correctness results, not speeds (GATES): when one is off, `make bench` still
writes every figure, then exits 1 (a fuzz run that found a crash fails the run)."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
import traceback
from pathlib import Path

# figure -> the only value it may have; anything else (or a missing figure) fails make bench.
GATES: dict[str, object] = {"fuzz_crashes": 0,
                            # issue 22: every fault run kept balancing or stopped safely
                            "fault_safe_rate": 1.0, "fault_runaway_runs": 0}
# the module that reports each gate's figure (missing only counts when it ran)
GATE_MODULES = {"fuzz_crashes": "bench_emulator", "fault_safe_rate": "bench_faults",
                "fault_runaway_runs": "bench_faults"}


def gate_failures(figures: dict[str, object], ran: list[str]) -> list[str]:
    """The GATES that the figures break (a gate's figure must be there when its module ran)."""
    out = []
    for key, want in GATES.items():
        if key not in figures:
            if GATE_MODULES[key] in ran:
                out.append(f"{key} missing (want {want})")
        elif figures[key] != want:
            out.append(f"{key} = {figures[key]} (want {want})")
    return out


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
    rc = 0
    if failed:
        print(f"benchmarks that failed to run: {', '.join(failed)}", file=sys.stderr)
        rc = 1
    for msg in gate_failures(figures, [m for m in mods if m not in failed]):
        print(f"bench gate failed: {msg} (see build/bench-fuzz/ for crash-* inputs)",
              file=sys.stderr)
        rc = 1
    return rc


if __name__ == "__main__":
    sys.exit(main())
