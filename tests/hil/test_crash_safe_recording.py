"""Recordings survive a crash (issue 17): `balbot telemetry --record` killed with SIGKILL
(no cleanup runs) after 8 s of robot time keeps all but the last second, readable by the
`mcap` package's own non-seeking reader (the file has no footer: it was never closed); the
CSV keeps every line written before the kill."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from balbot.hil.truth import EmulatorProcess
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader

pytestmark = pytest.mark.hil

RECORD_S = 8.0       # robot seconds recorded before the kill (issue 17)


def _record_then_kill(emu: EmulatorProcess, path: Path) -> float:
    """Start the recorder, SIGKILL it RECORD_S robot seconds after its file appears;
    returns the robot time of the kill [s]."""
    assert emu.truth is not None
    p = subprocess.Popen([sys.executable, "-m", "balbot.cli.main", "telemetry", "--port",
                          emu.port, "--record", str(path), "--quiet"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120          # only a guard against a hang
        while not path.exists():
            assert p.poll() is None, p.communicate()[1]
            assert time.monotonic() < deadline
            time.sleep(0.02)
        start = emu.truth.t_us()
        while emu.truth.t_us() < start + RECORD_S * 1e6:
            assert p.poll() is None, p.communicate()[1]
            assert time.monotonic() < deadline
            time.sleep(0.02)
        killed_at = emu.truth.t_us() / 1e6
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
        assert p.returncode == -signal.SIGKILL
        return killed_at
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


def _mcap_robot_times(path: Path) -> list[float]:
    """Robot time of every /balbot/telemetry message the reader gets out of the file;
    the unfinished tail (a chunk cut by the kill) ends the stream."""
    times: list[float] = []
    with open(path, "rb") as f:
        try:
            for _, channel, msg in NonSeekingReader(f).iter_messages(log_time_order=False):
                if channel.topic == "/balbot/telemetry":
                    times.append(json.loads(msg.data)["t"])
        except (McapError, EOFError):   # the tail the kill cut: mcap's EndOfFile et al.
            pass
    return times


def test_kill_9_of_an_mcap_recording_keeps_all_but_the_last_second(emu_lib: Path,
                                                                   tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    with EmulatorProcess(speed="2", seed=1, lib=emu_lib) as emu:
        killed_at = _record_then_kill(emu, path)
    times = _mcap_robot_times(path)
    assert times, f"nothing readable in {path.stat().st_size} bytes"
    span = times[-1] - times[0]
    assert span >= 6.0, f"only {span:.2f} s of {RECORD_S} s readable"
    # at most one flush interval (1 s) lost, plus what was still in the pipe at the kill
    assert killed_at - times[-1] <= 1.5, (killed_at, times[-1])


def test_kill_9_of_a_csv_recording_keeps_its_lines(emu_lib: Path, tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    with EmulatorProcess(speed="2", seed=1, lib=emu_lib) as emu:
        killed_at = _record_then_kill(emu, path)
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    t = [float(r[header.index("t [s]")]) for r in body if len(r) == len(header)]
    assert t and t[-1] - t[0] >= RECORD_S - 0.5, (t[:1], t[-1:])
    # line-flushed: only the frames still in the pipe (measured 15 ms; 8 KB of buffered
    # rows would be ~16 frames, 0.3 s)
    assert killed_at - t[-1] <= 0.25, (killed_at, t[-1])
