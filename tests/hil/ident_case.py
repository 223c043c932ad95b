"""The CI identification case of issue 20, shared by tests/hil/test_identify.py and
tests/bench/bench_identify.py: an emulated robot with hidden parameters away from
robot.toml, its `balbot experiment` recording, `balbot identify` on it, `balbot replay`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from balbot.codegen.robot import load

from tests.hil.harness import Session

ROBOT = load()
#: The emulated robot's hidden plant (what identify must find): the issue's figures.
HIDDEN = {"com_height": 0.27, "body_mass": 3.0, "body_iyy": ROBOT["body_iyy"] * 1.3,
          "viscous_friction": ROBOT["viscous_friction"] * 2, "actuation_latency": 0.012}


def hidden_args() -> list[str]:
    return [a for n, v in HIDDEN.items() for a in ("--plant-param", f"{n}={v!r}")]


def cli(*argv: str, timeout: float = 3600) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "balbot.cli.main", *argv],
                          capture_output=True, text=True, timeout=timeout)


def record(lib: Path, out: Path, seed: int = 1) -> subprocess.CompletedProcess[str]:
    """`balbot experiment` on the hidden robot, in lockstep (robot time only runs while the
    host keeps up: it answers every frame)."""
    with Session(lib, seed=seed, extra=hidden_args()) as s:
        return s.host_process([sys.executable, "-m", "balbot.cli.main", "experiment",
                               "--port", s.emu.port, "--record", str(out)],
                              margin_s=0.2, wall_timeout=1800)


def identify(rec: Path, out: Path) -> dict[str, Any]:
    r = cli("identify", str(rec), "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def replay(rec: Path, *extra: str) -> dict[str, Any]:
    r = cli("replay", str(rec), "--json", *extra)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def rel_errors(values: dict[str, float]) -> dict[str, float]:
    """|identified / hidden - 1| of each hidden (or robot.toml, when not hidden) value; the
    latency in seconds and the IMU bias in degrees, absolute (their true values are 0-ish)."""
    out = {}
    for name, v in values.items():
        true = HIDDEN.get(name, ROBOT[name])
        out[name] = abs(v - true) if name in ("actuation_latency", "imu_pitch_bias_deg") \
            else abs(v / true - 1)
    return out
