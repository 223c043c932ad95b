"""The paper's step scenarios in a sweep (their figures and plots) and `balbot sweep
--replay DIR --row N`, which must reproduce every row exactly."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from balbot.hil.sweep.report import read_rows

pytestmark = pytest.mark.hil

SMALL = """
[sweep]
robots = 2
seed = 5
duration = 3.0
[[scenario]]
name = "yaw step"
paper = "yaw_step"
duration = 3.0
[[scenario]]
name = "speed step"
paper = "speed_step"        # its 10 s: the speed SMC settles (2 %) after ~6 s
[[scenario]]
name = "circle"
paper = "circle"
duration = 10.0             # judged over 5..10 s: the start's transient is over
[plant]
body_mass = { dist = "uniform", rel = 0.2 }
imu_pitch_bias_deg = { dist = "normal", mean = 0.0, sd = 0.3, low = -0.6, high = 0.6 }
"""
STEP_KEYS = ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error",
             "step_max_pitch_deg")


def balbot(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "balbot.cli.main", *args],
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("replay")
    (d / "s.toml").write_text(SMALL)
    r = balbot("sweep", str(d / "s.toml"), "--out", str(d / "out"))
    assert r.returncode == 0, r.stderr
    return d / "out"


def test_step_rows_have_their_figures_and_the_report_their_plots(sweep: Path) -> None:
    rows = read_rows(sweep / "runs.parquet")
    assert len(rows) == 6
    for r in rows:
        assert not r["fell"]
        if r["scenario"] == "circle":       # no step: NaN; the rate errors against v_r, w_r
            assert all(math.isnan(r[k]) for k in STEP_KEYS)
            # on the 0.5 m circle at 0.25 m/s: w_r = 0.5 rad/s, the robot turns at it
            assert r["final_yaw_rate_error"] < 0.1 * 0.5
        else:
            assert all(math.isfinite(r[k]) for k in STEP_KEYS), r
            assert math.isfinite(r["final_speed_error"]) and math.isfinite(
                r["final_yaw_rate_error"])
        assert r["final_speed_error"] < 0.1 * 0.25
    s = json.loads((sweep / "summary.json").read_text())
    html = (sweep / "report.html").read_text()
    for k, name in enumerate(("yaw step", "speed step")):      # one plot per step scenario
        assert f"step_{k}.png" in html and (sweep / f"step_{k}.png").stat().st_size > 10_000
        assert f"{name}: worst run" in html
    assert "model in the loop" in html
    w = s["worst_runs"][0]
    assert w["replay"] == f"balbot sweep --replay {sweep} --row {w['row']}"
    assert w["replay_sim"].startswith("balbot sim --trajectory")


def test_replay_reproduces_every_row_exactly(sweep: Path) -> None:
    rows = read_rows(sweep / "runs.parquet")
    for n, row in enumerate(rows):
        r = balbot("sweep", "--replay", str(sweep), "--row", str(n))
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout)
        assert out["row"] == n and out["scenario"] == row["scenario"]
        for k, v in out.items():
            if k in ("row", "robot", "scenario"):
                continue
            assert (v is None and math.isnan(row[k])) or v == row[k], (n, k)
        assert "reproduced" in r.stderr


def test_replay_says_when_a_row_is_not_reproduced(sweep: Path, tmp_path: Path) -> None:
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(sweep, bad)
    rows = read_rows(bad / "runs.parquet")
    rows[0]["rise_time_s"] += 1e-9          # one metric one ulp-ish off
    pq.write_table(pa.Table.from_pylist(rows), bad / "runs.parquet")
    r = balbot("sweep", "--replay", str(bad), "--row", "0")
    assert r.returncode == 1 and "differs: rise_time_s" in r.stderr
    for argv, match in ((["--row", "99"], "has rows 0..5"),
                        (["--row", "0", "--replay", str(tmp_path)], "not a finished sweep"),
                        (["--row", "0"], "go together")):
        args = argv if "--replay" in argv else ["--replay", str(sweep), *argv]
        if match == "go together":
            args = ["--row", "0"]
        r = balbot("sweep", *args)
        assert r.returncode == 2 and match in r.stderr, r.stderr
