"""Interrupted sweeps (issue 17): finished runs are on disk as they come, SIGINT keeps them
and says how to resume, `--resume DIR` runs only the rest and ends with the rows of an
uninterrupted sweep; the report's files are replaced whole or not at all."""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from balbot.hil.sweep.parts import Parts, PartsError, atomic_path
from balbot.hil.sweep.report import read_rows

pytestmark = pytest.mark.hil

SPEC = """
[sweep]
robots = 4
seed = 8
duration = 2.0
[[scenario]]
name = "line"
trajectory = "line"
[[scenario]]
name = "speed step"
paper = "speed_step"
duration = 2.0
[plant]
body_mass = { dist = "uniform", rel = 0.3 }
"""
RUNS = 8


def _cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "balbot.cli.main", "sweep", *args, "--workers", "1"]


def _same(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> bool:
    """Equal rows, NaN equal to NaN (the step scenarios' NaN tracking errors)."""
    def eq(x: Any, y: Any) -> bool:
        both_nan = isinstance(x, float) and isinstance(y, float) and math.isnan(x) \
            and math.isnan(y)
        return both_nan or (type(x) is type(y) and x == y)

    return len(a) == len(b) and all(list(r) == list(s) and all(eq(r[k], s[k]) for k in r)
                                    for r, s in zip(a, b, strict=True))


def test_sigint_after_half_the_runs_then_resume_gives_the_uninterrupted_rows(
        tmp_path: Path) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    full = subprocess.run(_cmd(str(spec), "--out", str(tmp_path / "full")),
                          capture_output=True, text=True, timeout=600)
    assert full.returncode == 0, full.stderr
    assert not (tmp_path / "full" / "parts").exists()     # removed once the report is out

    out = tmp_path / "cut"
    p = subprocess.Popen(_cmd(str(spec), "--out", str(out)), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 600                     # a guard against a hang only
    while len(list((out / "parts").glob("run-*.parquet"))) < RUNS // 2:
        assert p.poll() is None, p.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.01)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    kept = len(list((out / "parts").glob("run-*.parquet")))
    assert p.returncode == 128 + signal.SIGINT, err
    assert RUNS // 2 <= kept < RUNS, "the sweep ended before the signal: no test"
    last = err.strip().splitlines()[-1]
    assert last == (f"interrupted: {kept} of {RUNS} runs kept in {out / 'parts'}; finish "
                    f"with: balbot sweep --resume {out}"), err
    assert "Traceback" not in err and not (out / "runs.parquet").exists()
    assert not list((out / "parts").glob(".*tmp"))        # no half-written part

    res = subprocess.run(_cmd("--resume", str(out)), capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr
    assert f"resuming: {kept} of {RUNS} runs already done" in res.stderr
    ran = [int(m.group(1)) for m in re.finditer(r"^(\d+)/\d+ runs", res.stderr, re.M)]
    assert ran == list(range(1, RUNS - kept + 1)), res.stderr      # only the rest ran
    assert _same(read_rows(out / "runs.parquet"), read_rows(tmp_path / "full" / "runs.parquet"))
    a, b = (json.loads((d / "summary.json").read_text()) for d in (out, tmp_path / "full"))
    # the worst runs' replay lines name their own folder
    moved = [{**r, "replay": r["replay"].replace(str(tmp_path / "full"), str(out))}
             for r in b["worst_runs"]]
    assert a["survival_rate"] == b["survival_rate"] and _same(a["worst_runs"], moved)
    assert not (out / "parts").exists()


def test_a_new_sweep_does_not_overwrite_an_interrupted_one(tmp_path: Path) -> None:
    parts = Parts(tmp_path)
    parts.start({"spec": "a.toml"})
    parts.write(3, {"robot": 1, "fell": False})
    with pytest.raises(PartsError, match="holds an interrupted sweep \\(1 runs done\\)"):
        Parts(tmp_path).start({"spec": "a.toml"})
    with pytest.raises(PartsError, match="other spec"):
        Parts(tmp_path).check({"spec": "b.toml"})
    assert Parts(tmp_path).done() == {3: {"robot": 1, "fell": False}}


def test_an_interrupted_write_leaves_the_previous_file(tmp_path: Path) -> None:
    path = tmp_path / "report.html"
    path.write_text("the previous report")
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(path) as tmp:
            tmp.write_text("half of the ne")
            raise KeyboardInterrupt
    assert path.read_text() == "the previous report"
    assert [f.name for f in tmp_path.iterdir()] == ["report.html"]     # no temporary left
    with atomic_path(path) as tmp:
        tmp.write_text("the new report")
    assert path.read_text() == "the new report"
    assert (path.stat().st_mode & 0o044) == 0o044       # readable as a plain open() makes


def test_ctrl_c_while_the_report_is_written_keeps_the_previous_report(
        tmp_path: Path, monkeypatch) -> None:
    from balbot.hil.sweep import report

    rows = [{"robot": i, "scenario": "line", "fell": i == 0, "body_mass": 1.0 + i,
             "final_position_error_m": 0.01 * i, "odometry_position_error_m": 0.001,
             "max_pitch_deg": 3.0, "status": "ok"} for i in range(6)]
    summary = {"spec": "s.toml", "robots": 6, "scenarios": ["line"], "runs": 6, "seed": 1,
               "controller": "smc", "survival_rate": 5 / 6, "fell": 1, "not_ok": 0,
               "parameters": ["body_mass"], "skipped_parameters": [],
               "percentiles": {k: {"p50": 0.02, "p95": 0.04} for k in
                               ("final_position_error_m", "odometry_position_error_m")},
               "worst_runs": []}
    report.write_report(tmp_path, rows, summary, None)
    before = {f.name: f.read_bytes() for f in tmp_path.iterdir()}

    def interrupted(*a: Any, **k: Any) -> Any:
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "_error_plot", interrupted)
    with pytest.raises(KeyboardInterrupt):
        report.write_report(tmp_path, rows, {**summary, "runs": 7}, None)
    after = {f.name: f.read_bytes() for f in tmp_path.iterdir()}
    assert set(after) == set(before)                          # no temporary file left
    assert after["report.html"] == before["report.html"]
    assert json.loads(after["summary.json"])["runs"] in (6, 7)     # whole, old or new


def test_survival_against_a_parameter_has_no_empty_bin() -> None:
    """Issue 17: report.html's survival lines had gaps (empty equal-width bins, NaN) where
    the draws were sparse. Quartile bins of two gapped clusters, by hand: edges 0, 0.175,
    4.95, 9.825, 10; two runs in each bin."""
    import numpy as np
    from balbot.hil.sweep.report import survival_bins

    x = np.array([0.0, 0.1, 0.2, 0.3, 9.7, 9.8, 9.9, 10.0])
    fell = np.array([False, False, True, False, True, True, False, False])
    centre, rate, count = survival_bins(x, fell, bins=4)
    assert list(count) == [2, 2, 2, 2]
    assert list(rate) == [1.0, 0.5, 0.0, 1.0]
    assert np.allclose(centre, [0.05, 0.25, 9.75, 9.95])
    one = survival_bins(np.full(5, 2.0), np.array([True, False, False, False, False]))
    assert [list(v) for v in one] == [[2.0], [0.8], [5]]
