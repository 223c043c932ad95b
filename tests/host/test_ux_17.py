"""Everyday UX of issue 17: `balbot calibrate`'s summary for a person (it dumped raw JSON;
--json keeps that), `balbot tune`'s progress bar."""

from __future__ import annotations

import pytest
from balbot.cli.commands.calibrate import summary


def test_the_summary_reads_the_result_by_hand_values() -> None:
    report = {"passes": [{"cw_error_m": [(0.003, 0.004)], "ccw_error_m": [(-0.006, 0.008)],
                          "alpha_deg": 0.1234, "beta_deg": -0.05, "scale": 1.01}],
              "odo_radius_left": 0.101, "odo_radius_right": 0.1, "odo_half_track": 0.103}
    before = {"odo_radius_left": 0.1, "odo_radius_right": 0.1, "odo_half_track": 0.1}
    lines = summary(report, before).splitlines()
    # 3-4-5 and 6-8-10 triangles: 5 mm and 10 mm from the start mark
    assert lines[0] == ("pass 1: end error clockwise 5.0 mm, counter-clockwise 10.0 mm; turns "
                        "off by alpha +0.123 deg, legs curve by beta -0.050 deg, scale 1.01000")
    assert lines[1] == "odo_radius_left   0.101000 m (was 0.100000, +1.00 %)"
    assert lines[2] == "odo_radius_right  0.100000 m (was 0.100000, +0.00 %)"
    assert lines[3] == "odo_half_track    0.103000 m (was 0.100000, +3.00 %)"
    assert len(lines) == 4


def test_tunes_progress_bar_counts_trials_not_a_sweep(monkeypatch) -> None:
    """Issue 17: `balbot tune`'s bar said "sweep"; it says "tune" and counts trials."""
    import io
    import sys

    from balbot.cli.commands.sweep import progress

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    err = Tty()
    monkeypatch.setattr(sys, "stderr", err)
    with progress(3, "trials", label="tune") as cb:
        cb(0, {"fell": False})
        cb(1, {"fell": True})
        cb(2, {"fell": False})
    text = err.getvalue()
    assert "tune" in text and "3/3" in text and "trials/s" in text and "sweep" not in text


def test_tune_names_its_bar_tune(monkeypatch, tmp_path) -> None:
    """The label tune hands to the bar (the engine and the bar stubbed: no run starts)."""
    import contextlib

    import balbot.cli.commands.sweep as sweep
    from balbot.cli.main import main

    seen: list[tuple] = []

    class Stop(Exception):
        pass

    @contextlib.contextmanager
    def bar(total, what="runs", label="sweep"):
        seen.append((total, what, label))
        raise Stop
        yield

    spec = tmp_path / "s.toml"
    spec.write_text('[sweep]\nrobots = 2\n[[scenario]]\nname = "c"\ntrajectory = "circle"\n')
    monkeypatch.setattr(sweep, "engine", lambda args: contextlib.nullcontext())
    monkeypatch.setattr(sweep, "progress", bar)
    monkeypatch.setenv("BALBOT_DEBUG", "1")       # main re-raises Stop
    with pytest.raises(Stop):
        main(["tune", str(spec), "--trials", "4", "--out", str(tmp_path / "g.toml")])
    assert seen == [(4, "trials", "tune")]


def test_casadis_numpy_notice_is_hidden_and_nothing_else() -> None:
    """Issue 17: casadi printed its long FutureWarning at every start. The CLI's filter
    hides that one notice (casadi's own, raised by a numpy function on a DM) and no other
    FutureWarning, not even one from casadi's module with another text."""
    import warnings

    import casadi as ca
    import numpy as np
    from balbot.cli.main import quiet_casadi_notice

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        np.ravel(ca.DM([1.0, 2.0]))                    # casadi's notice, unfiltered
        assert [w.category for w in seen] == [FutureWarning]
        assert "issue #2959" in str(seen[0].message)
        quiet_casadi_notice()
        seen.clear()
        np.ravel(ca.DM([1.0, 2.0]))
        warnings.warn("another", FutureWarning, stacklevel=1)
        warnings.warn_explicit("other casadi news", FutureWarning, "casadi.py", 1,
                               module="casadi.casadi")
        same = "\ncasadi: a numpy function was called on a casadi value (issue #2959)."
        warnings.warn_explicit(same, FutureWarning, "mine.py", 1, module="mine")
        warnings.warn_explicit(same, DeprecationWarning, "casadi.py", 2, module="casadi.casadi")
    assert [(str(w.message), w.category) for w in seen] == [
        ("another", FutureWarning), ("other casadi news", FutureWarning),
        (same, FutureWarning), (same, DeprecationWarning)]


@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_help_offers_only_the_engines_that_are_built_in(capsys, command: str) -> None:
    """Issue 17: `sweep --help` listed ray, which is not built in (hil/sweep/engines.py has
    local and dask)."""
    import re

    from balbot.cli.main import main

    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    text = capsys.readouterr().out
    assert exc.value.code == 0
    assert "--engine {local,dask}" in text and not re.search(r"\bray\b", text, re.I), text
