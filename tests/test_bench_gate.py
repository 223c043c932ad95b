"""`make bench` (python -m tests.bench) writes every figure and exits non-zero when the fuzz run
found a crash; speeds never fail it."""

from __future__ import annotations

import json
import types
from pathlib import Path

import pytest

import tests.bench.__main__ as bench


def _fake_modules(monkeypatch: pytest.MonkeyPatch, figures: dict[str, object]) -> None:
    real = bench.importlib.import_module

    def load(name: str) -> types.ModuleType:
        if name == "tests.bench.bench_emulator":
            return types.SimpleNamespace(run=lambda: dict(figures))  # type: ignore[return-value]
        return real(name)

    monkeypatch.setattr(bench.importlib, "import_module", load)


def test_a_fuzz_crash_fails_make_bench_and_the_figures_are_still_written(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    _fake_modules(monkeypatch, {"fuzz_crashes": 1, "emulator_realtime_factor": 3.0})
    out = tmp_path / "bench.json"
    assert bench.main(["--only", "bench_emulator", "--out", str(out)]) == 1
    assert json.loads(out.read_text())["fuzz_crashes"] == 1


def test_no_crash_and_any_speed_passes(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    _fake_modules(monkeypatch, {"fuzz_crashes": 0, "emulator_realtime_factor": 0.01})
    assert bench.main(["--only", "bench_emulator", "--out", str(tmp_path / "b.json")]) == 0


def test_a_missing_crash_count_fails(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    _fake_modules(monkeypatch, {"emulator_realtime_factor": 3.0})
    assert bench.main(["--only", "bench_emulator", "--out", str(tmp_path / "b.json")]) == 1


def test_the_sweep_rates_are_medians_and_the_efficiency_their_ratio_to_all_cores() -> None:
    from tests.bench.bench_sweep import throughput

    # 60 robot-s per window; the sweep's windows 0.1 / 0.3 / 0.2 s -> median 0.2 s: 300
    # robot-s/s (the best window would say 600); single runs 0.9 / 0.4 / 0.5 s -> median
    # 0.5 s: 120; on 2 cores 300 / (2 x 120) = 1.25
    f = throughput(60.0, [0.1, 0.3, 0.2], [0.9, 0.4, 0.5], cores=2)
    assert f == {"sweep_robot_seconds_per_s": 300.0,
                 "sweep_single_run_robot_seconds_per_s": 120.0,
                 "sweep_parallel_efficiency": 1.25}
