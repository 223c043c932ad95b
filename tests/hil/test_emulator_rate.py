"""The control rate is one robot.toml value the whole chain follows: the firmware generated
with control_rate_hz=500 runs its loop at 500 Hz in the emulator, with the Dynamixel bus
timing model, without overruns, telemetry still at telemetry_rate_hz."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.hil.harness import Session
from tests.hil.rate import balance_for, build_rate_emulator

pytestmark = pytest.mark.hil
RATE = 500


@pytest.fixture(scope="module")
def lib500(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_rate_emulator(RATE, tmp_path_factory.mktemp("emu500"))


def test_the_loop_runs_at_500_hz_with_no_overrun(lib500: Path) -> None:
    run = balance_for(lib500, RATE, 10.0)
    # one group read per control step: 500 Hz x 9.9 s (the first 0.1 s chunk is the base)
    assert run.bus_reads == pytest.approx(500 * 9.9, abs=2)
    last = run.telemetry[-1]
    assert last.overruns == 0 and last.faults == 0 and last.mode == 1  # balancing
    # bus time per cycle at 1 Mbit/s, 10 bit times per byte: sync read of 8 B from 4 servos
    # 14 + 4 = 18 B instruction + 4 x (11 + 8) = 76 B status; two sync writes of 4 B to 2
    # servos, 14 + 2 x 5 = 24 B each: (18 + 76 + 48) x 10 us = 1420 us < 2000 us period;
    # every 4th step also reads one pair's Torque Enable back (issue 22): 14 + 2 = 16 B
    # instruction + 2 x (11 + 1) = 24 B status, 400 us more: 1820 us, still < 2000 us
    assert last.loop_time_us in (1420, 1820)
    # telemetry keeps telemetry_rate_hz (50 Hz) at the faster loop: ~50 frames per second
    assert len(run.telemetry) == pytest.approx(50 * 10.0, abs=6)


def test_emulate_set_reports_the_rate_it_was_built_for(lib500: Path) -> None:
    with Session(lib500, extra=["--set", f"control_rate_hz={RATE}"]) as s:
        assert s.connect().info.control_rate_hz == RATE
