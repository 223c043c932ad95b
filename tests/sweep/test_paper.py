"""`balbot paper`: the figures and the table, SMC, SMC + FBFN and LQR; the table is the
sweep's rows."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest
from balbot.cli.main import main
from balbot.hil.sweep import run_sweep
from balbot.hil.sweep.engines import LocalEngine
from balbot.hil.sweep.spec import load_spec

pytestmark = pytest.mark.hil

SHORT = """
[sweep]
robots = 1
seed = 1
[[scenario]]
name = "yaw step"
paper = "yaw_step"
duration = 3.0
[[scenario]]
name = "line"
paper = "line"
duration = 3.0
"""


def test_paper_writes_figures_and_a_table_that_are_the_sweeps(tmp_path: Path, capsys) -> None:
    spec_file = tmp_path / "p.toml"
    spec_file.write_text(SHORT)
    out = tmp_path / "paper"
    assert main(["paper", "--spec", str(spec_file), "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["figures"] == ["fig1_yaw_step.png", "fig2_line.png"]
    for f in doc["figures"]:
        assert (out / f).stat().st_size > 20_000
    md = (out / "metrics.md").read_text()
    assert "| yaw step | smc |" in md and "| line | lqr |" in md and "| line | fbfn |" in md
    assert "| scenario | controller |" in capsys.readouterr().out
    got = {(r["scenario"], r["controller"]): r for r in doc["rows"]}
    assert len(got) == 6
    spec = load_spec(spec_file)
    with LocalEngine(1) as eng:
        for ctrl in ("smc", "fbfn", "lqr"):
            for row in run_sweep(replace(spec, controllers=(ctrl,)), eng):
                mine = got[(row["scenario"], ctrl)]
                for k, v in mine.items():
                    if k in ("scenario", "controller"):
                        continue
                    assert (v is None and math.isnan(row[k])) or v == row[k], (k, ctrl)
    step = got[("yaw step", "lqr")]
    assert all(step[k] is not None for k in ("rise_time_s", "overshoot_pct",
                                             "settling_time_s", "steady_state_error"))
    assert got[("line", "smc")]["rise_time_s"] is None     # no step: does not apply


def test_paper_without_a_spec_says_what_to_do(tmp_path: Path, capsys) -> None:
    assert main(["paper", "--spec", str(tmp_path / "none.toml"), "--out",
                 str(tmp_path)]) == 2
    assert "--spec FILE.toml" in capsys.readouterr().err
