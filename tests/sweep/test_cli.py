"""`balbot sweep` and `balbot tune` end to end (their own processes)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from balbot.hil.sweep import run_sweep
from balbot.hil.sweep.engines import LocalEngine
from balbot.hil.sweep.report import read_rows
from balbot.hil.sweep.spec import load_spec

pytestmark = pytest.mark.hil

SMALL = """
[sweep]
robots = 3
seed = 8
duration = 4.0
[[scenario]]
name = "circle"
trajectory = "circle"
[[scenario]]
name = "speed step"
paper = "speed_step"
duration = 3.0
[plant]
body_mass = { dist = "uniform", rel = 0.3 }
[plant.pending]
tyre_wear = { dist = "uniform", low = 0.0, high = 1.0 }   # no plant has it (test only)
"""


def balbot(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "balbot.cli.main", *args],
                          capture_output=True, text=True, timeout=600)


def test_sweep_writes_rows_summary_and_report(tmp_path: Path) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text(SMALL)
    r = balbot("sweep", str(spec), "--robots", "2", "--out", str(tmp_path / "out"))
    assert r.returncode == 0, r.stderr
    assert "tyre_wear skipped" in r.stderr
    rows = read_rows(tmp_path / "out" / "runs.parquet")
    assert len(rows) == 2 * 2                                   # --robots overrides 3
    assert {"body_mass", "fell", "final_position_error_m", "odometry_position_error_m",
            "max_pitch_deg", "saturation_s", "faults"} <= set(rows[0])
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["runs"] == 4 and s["skipped_parameters"] == ["tyre_wear"]
    assert s["survival_rate"] == sum(not r["fell"] for r in rows) / 4
    w = s["worst_runs"][0]
    assert w["replay"] == f"balbot sweep --replay {tmp_path / 'out'} --row {w['row']}"
    assert w["replay_sim"].startswith("balbot sim ") and "--plant-param body_mass=" in \
        w["replay_sim"]
    html = (tmp_path / "out" / "report.html").read_text()
    for png in ("survival_vs_params.png", "error_distribution.png", "worst_run.png"):
        assert png in html and (tmp_path / "out" / png).stat().st_size > 1000


def test_a_sweep_compares_the_controllers_on_the_same_robots(tmp_path: Path) -> None:
    """[sweep] controller = [...] (issue 18): each robot and scenario under SMC, SMC + FBFN
    and LQR, the same plant and seed, side by side in the summary and the report."""
    spec = tmp_path / "s.toml"
    spec.write_text('[sweep]\nrobots = 1\nseed = 8\nduration = 3.0\n'
                    'controller = ["smc", "fbfn", "lqr"]\n[[scenario]]\nname = "circle"\n'
                    'trajectory = "circle"\n[plant]\nbody_mass = { dist = "uniform", rel = 0.3 }\n')
    r = balbot("sweep", str(spec), "--robots", "1", "--out", str(tmp_path / "out"))
    assert r.returncode == 0, r.stderr
    rows = read_rows(tmp_path / "out" / "runs.parquet")
    assert sorted(x["controller"] for x in rows) == ["fbfn", "lqr", "smc"]
    assert len({(x["seed"], x["body_mass"]) for x in rows}) == 1
    printed = json.loads(r.stdout)
    assert set(printed["per_controller"]) == {"smc", "fbfn", "lqr"}
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert set(s["per_scenario"]) == {"circle [smc]", "circle [fbfn]", "circle [lqr]"}
    for x in rows:
        assert s["per_scenario"][f"circle [{x['controller']}]"]["survival_rate"] == \
            (0.0 if x["fell"] else 1.0)
    assert "Controllers side by side" in (tmp_path / "out" / "report.html").read_text()


@pytest.mark.parametrize("text, words", [
    ("[sweep]\nrobots = 2\n", "[[scenario]]"),
    (SMALL.replace("[plant.pending]\n", ""), "[plant] tyre_wear"),
    (SMALL.replace("rel = 0.3", "rel = -1"), "[plant.body_mass]"),
])
def test_a_bad_spec_is_one_clear_line(tmp_path: Path, text: str, words: str) -> None:
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    r = balbot("sweep", str(spec), "--out", str(tmp_path / "o"))
    assert r.returncode != 0 and words in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_an_engine_that_is_not_there_is_one_clear_line(tmp_path: Path) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text(SMALL)
    r = balbot("sweep", str(spec), "--engine", "ray", "--out", str(tmp_path / "o"))
    assert r.returncode != 0 and "dask" in r.stderr and "Traceback" not in r.stderr


TUNE = """
[sweep]
robots = 2
seed = 11
duration = 10.0
[[scenario]]
name = "circle"
trajectory = "circle"
[plant]
body_mass = { dist = "uniform", rel = 0.3 }
com_height = { dist = "uniform", rel = 0.2 }
actuation_latency = { dist = "uniform", low = 0.005, high = 0.02 }
[tune]
k1 = [0.5, 6.0]
k2 = [0.5, 6.0]
alpha = [0.5, 6.0]
"""


def test_tune_beats_the_defaults_on_held_out_robots_or_says_so(tmp_path: Path) -> None:
    spec = tmp_path / "t.toml"
    spec.write_text(TUNE)
    out = tmp_path / "gains.toml"
    r = balbot("tune", str(spec), "--trials", "30", "--seed", "1", "--out", str(out))
    assert r.returncode == 0, r.stderr
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert report["holdout"]["seed"] != 11 and len(report["trials_log"]) == 30
    if not report["beaten"]:
        assert "could not be beaten" in r.stdout and not out.exists()
        return
    params = tomllib.loads(out.read_text())["params"]
    assert set(params) == {"k1", "k2", "alpha"}
    # independent check: sweep the held-out robots with the file's gains and the defaults
    held = load_spec(spec).with_seed(report["holdout"]["seed"])
    def by_hand(rows: list[dict]) -> tuple[float, float]:
        # survival rate, then the P95 true error of the runs that stood (numpy's default
        # linear interpolation, as the report states); inf when none stood
        up = [r["final_position_error_m"] for r in rows if not r["fell"]]
        return len(up) / len(rows), float(np.percentile(up, 95)) if up else math.inf

    with LocalEngine(2) as eng:
        tuned, default = (by_hand(run_sweep(held, eng, params=p)) for p in (params, {}))
    assert tuned[0] >= default[0] and tuned[1] < default[1]
    assert tuned == pytest.approx((report["holdout"]["best"]["survival_rate"],
                                   report["holdout"]["best"]["p95_true_error_m"]))
