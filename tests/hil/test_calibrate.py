"""`balbot calibrate` (UMBmark) against the emulator of a robot built 1 % larger on the left
wheel and 3 % wider than its description (issue 8): before, the odometry is happy and the true
circle is off by about a decimetre; after, the true error of a 30 s circle is below 1 cm."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from balbot.codegen.robot import load

pytestmark = pytest.mark.slow
ROBOT = load()


def _plant_params() -> list[str]:
    # plant8's plant has each wheel's radius; today's only the common one (then both wheels
    # are 1 % larger: UMBmark's scale leg finds that instead of the diameter ratio)
    left = "wheel_radius_left" if "wheel_radius_left" in ROBOT else "wheel_radius"
    return ["--plant-param", f"{left}={ROBOT['wheel_radius'] * 1.01}",
            "--plant-param", f"half_track={ROBOT['half_track'] * 1.03}"]


def _cli(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "balbot.cli.main", *argv], capture_output=True,
                          text=True, timeout=600)


LOOKAHEAD_S = 0.6


def _circle(s) -> dict:
    # in lockstep (tests/hil/harness.py): robot time runs only as fast as track keeps up
    r = s.host_process([sys.executable, "-m", "balbot.cli.main", "track", "--port", s.emu.port,
                        "--truth", s.emu.truth_path, "--trajectory", "circle", "--duration",
                        "30", "--rate", "20", "--lookahead", str(LOOKAHEAD_S)],
                       lookahead_s=LOOKAHEAD_S, wall_timeout=900)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.timeout(2400)
def test_calibrate_makes_the_true_circle_error_small(tmp_path: Path, session) -> None:
    out = tmp_path / "odo.toml"
    s = session(seed=1, extra=_plant_params())
    before = _circle(s)
    assert before["odometry_position_error_m"] < 0.01
    assert before["final_position_error_m"] > 0.05  # odometry cannot see it
    # calibrate listens to telemetry between its legs without sending: lockstep on what it
    # has read (margin_s=None), robot time within a telemetry period of it
    r = s.host_process([sys.executable, "-m", "balbot.cli.main", "calibrate", "--port",
                        s.emu.port, "--truth", s.emu.truth_path, "--out", str(out), "--json"],
                       margin_s=None, wall_timeout=1200)
    assert r.returncode == 0, r.stderr
    # a line per leg and square (2 passes x (2 legs + 2 squares)), in robot time
    assert [ln.split("]")[0] for ln in r.stderr.splitlines() if ln.startswith("[")] == \
        [f"[{i}/8" for i in range(1, 9)], r.stderr
    assert r.stderr.count("done at robot time") == 8
    params = tomllib.loads(out.read_text())["params"]
    # the effective half-track: 3 % wider, within the calibration's residual
    assert params["odo_half_track"] == pytest.approx(0.103, rel=5e-3)
    assert json.loads(r.stdout)["odo_half_track"] == params["odo_half_track"]
    after = _circle(s)
    assert not after["fell"]
    assert after["final_position_error_m"] < 0.01
    assert after["odometry_position_error_m"] < 0.01


def test_calibrate_refuses_a_missing_truth_socket(tmp_path: Path) -> None:
    r = _cli("calibrate", "--port", "/dev/null", "--truth", str(tmp_path / "none.sock"))
    assert r.returncode != 0
    assert "Traceback" not in r.stderr and "truth socket" in r.stderr
