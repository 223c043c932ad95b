"""Bounded libFuzzer run of the firmware's host-link input path (frame parser alone, then the
whole firmware on the emulated OpenCR; see firmware/hal/emu/fuzz_link.c).

    python -m balbot.hil.fuzz --runs 200000 --out build/fuzz      # `make fuzz`
    fuzz(runs=2000, out=tmp)  -> FuzzResult(executions, crashes, seconds, ...)

The corpus starts from one valid frame of every message the host sends (common.protocol, the
same spec as the firmware's codec) plus a few malformed ones, so the fuzzer starts past the
CRC. Crashes are left as ``crash-*`` files in ``out`` (reproduce: ``fuzz_link FILE``).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

__all__ = ["fuzz", "FuzzResult", "seed_corpus", "main"]


@dataclass(frozen=True)
class FuzzResult:
    executions: int
    crashes: int
    seconds: float
    exit_code: int
    binary: str
    crash_files: list[str]
    tail: str


def seed_corpus(corpus: Path) -> int:
    """Write one valid frame per host message, and a few broken ones; returns how many."""
    from balbot.common import protocol as P

    corpus.mkdir(parents=True, exist_ok=True)
    seeds: list[bytes] = []
    for cls in P.MESSAGES.values():
        if cls.SENDER != "host":
            continue
        frame = P.encode_payload(cls.ID, 1, bytes(cls.LENGTH))   # all-zero fields
        seeds += [frame, frame[:-3] + b"\x00", frame[:4] + b"\xff" + frame[5:]]
    seeds += [b"\x00" * 8, bytes(range(256)), b"\x01" * 300 + b"\x00"]
    for i, s in enumerate(seeds):
        (corpus / f"seed-{i:03d}").write_bytes(s)
    return len(seeds)


def fuzz(runs: int = 200_000, out: Path | str = "build/fuzz", *, max_len: int = 512,
         seed: int = 1, timeout_s: float = 1800.0) -> FuzzResult:
    from balbot.hil.build import build_emulator

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    binary = build_emulator(kind="fuzz").path
    corpus = out / "corpus"
    if not corpus.exists() or not any(corpus.iterdir()):
        seed_corpus(corpus)
    for old in out.glob("crash-*"):
        old.unlink()
    cmd = [str(binary), f"-runs={runs}", f"-max_len={max_len}", f"-seed={seed}",
           f"-artifact_prefix={out}/", "-print_final_stats=1", str(corpus)]
    t0 = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    dt = time.monotonic() - t0
    log = r.stderr + r.stdout
    (out / "fuzz.log").write_text(log)
    m = re.search(r"stat::number_of_executed_units:\s*(\d+)", log) or re.search(
        r"Done (\d+) runs", log)
    crash_files = sorted(str(p) for p in out.glob("crash-*"))
    crashes = len(crash_files) or (1 if r.returncode != 0 else 0)
    return FuzzResult(int(m.group(1)) if m else 0, crashes, round(dt, 2), r.returncode,
                      str(binary), crash_files, "\n".join(log.splitlines()[-15:]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m balbot.hil.fuzz", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=200_000)
    ap.add_argument("--out", type=Path, default=Path("build/fuzz"))
    ap.add_argument("--max-len", type=int, default=512)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    from balbot.hil.build import BuildError

    try:
        res = fuzz(args.runs, args.out, max_len=args.max_len, seed=args.seed)
    except BuildError as exc:   # no clang / no libFuzzer runtime: say what to install
        print(f"balbot fuzz: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    summary = {k: v for k, v in asdict(res).items() if k != "tail"}
    (args.out / "fuzz.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary))
    if res.crashes:
        print(res.tail, file=sys.stderr)
    return 1 if res.crashes else 0


if __name__ == "__main__":
    sys.exit(main())
