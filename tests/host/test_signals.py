"""SIGTERM / SIGHUP end a command like Ctrl-C: its cleanup runs (a recording keeps every
frame received, teleop stops the robot and leaves it balancing). The command runs in a
subprocess against the fake robot on a pty."""

from __future__ import annotations

import csv
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from balbot.common import protocol as P

from tests.host.fake_robot import FakeRobot

ROOT = Path(__file__).resolve().parents[2]


def _balbot(*argv: str, stdin: int | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "balbot.cli.main", *argv], cwd=ROOT, stdin=stdin,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait(cond: Callable[[], bool], what: str, proc: subprocess.Popen,
          guard_s: float = 20.0) -> None:
    deadline = time.monotonic() + guard_s
    while not cond():
        if proc.poll() is not None:
            raise AssertionError(f"balbot exited ({proc.returncode}) before {what}: "
                                 f"{proc.communicate()}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"no {what} within {guard_s} s")
        time.sleep(0.01)


def _rows(path: Path) -> int:
    if not path.exists():
        return 0
    with open(path, newline="") as f:
        return max(0, sum(1 for _ in csv.reader(f)) - 1)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_recording_stopped_by_a_signal_keeps_every_frame(tmp_path: Path, sig: int) -> None:
    rec = tmp_path / "run.csv"
    with FakeRobot() as fake:
        proc = _balbot("telemetry", "--port", fake.port, "--record", str(rec), "--quiet")
        _wait(lambda: any(isinstance(m, P.HelloMsg) for m in fake.received), "hello", proc)
        time.sleep(0.1)                   # the hello_reply is on its way
        fake.send_telemetry(120)          # the recorder flushes every 50 rows
        _wait(lambda: _rows(rec) >= 100, "100 flushed rows", proc)
        time.sleep(0.2)                   # the last 20 reach the host (the count is checked)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 128 + sig
    assert "Traceback" not in err
    summary = [line for line in err.splitlines() if "telemetry frames" in line]
    assert summary, err
    received = int(summary[-1].split()[0])
    assert received >= 100 and _rows(rec) == received


def test_teleop_stopped_by_sigterm_stops_the_robot() -> None:
    with FakeRobot() as fake:
        proc = _balbot("teleop", "--port", fake.port, "--rate", "50", stdin=subprocess.PIPE)
        assert proc.stdin is not None
        _wait(lambda: fake.mode == P.Mode.TELEOP, "mode teleop", proc)
        proc.stdin.write("up\nup\n")
        proc.stdin.flush()
        _wait(lambda: any(isinstance(m, P.SetpointMsg) and m.v > 0.09
                          for m in fake.received), "a setpoint of 0.1 m/s", proc)
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=20)
        sent = [m for m in fake.received if isinstance(m, (P.SetpointMsg, P.ModeMsg))]
    assert proc.returncode == 128 + signal.SIGTERM
    last_sp = [m for m in sent if isinstance(m, P.SetpointMsg)][-1]
    assert (last_sp.v, last_sp.w) == (0.0, 0.0)
    assert isinstance(sent[-1], P.ModeMsg) and sent[-1].mode == P.Mode.BALANCE
    assert fake.mode == P.Mode.BALANCE
