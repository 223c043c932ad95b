"""Client of the emulator's truth socket (the side channel the firmware cannot see), and a
helper that starts ``balbot emulate`` in its own process and reads its banner.

    with EmulatorProcess(speed="max", seed=1, faults=["push:force=30,at=2"]) as emu:
        robot = host.link.Robot.connect(emu.port)
        truth = emu.truth                        # TruthClient
        truth.snapshot()["pitch"]                # rad, now
        for rec in truth.records(every_us=5000, until_us=3_000_000): ...
        truth.fault("servo-missing:id=2")        # now

Commands (JSON lines): truth, subscribe{every_us}, fault{spec}, place{x,y,yaw,pitch,stand},
tilt{pitch} (on the stand), hand{what: wheel|knee, side, seconds, rate}, pause, resume,
run_until{t_us} (while paused; an event "reached" follows), speed{value}, stats, quit.
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
import time
from collections import deque
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

__all__ = ["TruthClient", "EmulatorProcess", "EmulatorError"]


class EmulatorError(RuntimeError):
    """The emulator did not start, or stopped answering."""


class TruthClient:
    def __init__(self, path: str | Path, timeout: float = 30.0) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.connect(str(path))
        self.timeout = timeout
        self._buf = b""
        self._events: deque[dict[str, Any]] = deque()
        self.kept: list[dict[str, Any]] = []   # records that arrived while stepping

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> TruthClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _line(self, timeout: float) -> dict[str, Any] | None:
        deadline = time.monotonic() + timeout
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            r, _, _ = select.select([self.sock], [], [], left)
            if not r:
                return None
            data = self.sock.recv(1 << 20)
            if not data:
                raise EmulatorError("the emulator closed the truth socket")
            self._buf += data
        line, self._buf = self._buf.split(b"\n", 1)
        return json.loads(line)

    def request(self, cmd: str, **kw: Any) -> dict[str, Any]:
        self.sock.sendall(json.dumps({"cmd": cmd, **kw}).encode() + b"\n")
        deadline = time.monotonic() + self.timeout
        while True:
            msg = self._line(deadline - time.monotonic())
            if msg is None:
                raise EmulatorError(f"no answer to {cmd!r} within {self.timeout} s")
            if "event" in msg:
                self._events.append(msg)
                continue
            if not msg.get("ok"):
                raise EmulatorError(f"{cmd}: {msg.get('error')}")
            return msg

    def event(self, timeout: float | None = None) -> dict[str, Any] | None:
        if self._events:
            return self._events.popleft()
        return self._line(self.timeout if timeout is None else timeout)

    # conveniences -------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        return self.request("truth")

    def t_us(self) -> int:
        return int(self.snapshot()["t_us"])

    def fault(self, spec: str) -> dict[str, Any]:
        return self.request("fault", spec=spec)

    def stats(self) -> dict[str, Any]:
        return self.request("stats")

    def subscribe(self, every_us: int = 5000) -> None:
        self.request("subscribe", every_us=every_us)

    def records(self, every_us: int = 5000, until_us: int | None = None,
                wall_timeout: float = 120.0) -> Iterator[dict[str, Any]]:
        """Subscribe and yield records (robot time order) until ``until_us``."""
        self.subscribe(every_us)
        deadline = time.monotonic() + wall_timeout
        while True:
            msg = self.event(timeout=max(0.0, deadline - time.monotonic()))
            if msg is None:
                raise EmulatorError(f"no truth record within {wall_timeout} s (wall)")
            if msg.get("event") != "record":
                continue
            yield msg
            if until_us is not None and msg["t_us"] >= until_us:
                self.request("subscribe", every_us=0)
                self.kept.extend(m for m in self._events if m.get("event") == "record")
                self._events = deque(m for m in self._events if m.get("event") != "record")
                return

    def pause(self) -> int:
        return int(self.request("pause")["t_us"])

    def resume(self) -> int:
        return int(self.request("resume")["t_us"])

    def step_to(self, t_us: int, wall_timeout: float = 60.0) -> int:
        """While paused: run the emulator to robot time t_us; returns the time reached.
        Records streamed meanwhile (after :meth:`subscribe`) collect in ``kept``."""
        self.request("run_until", t_us=int(t_us))
        deadline = time.monotonic() + wall_timeout
        while True:
            while self._events:
                msg = self._events.popleft()
                if msg.get("event") == "reached":
                    return int(msg["t_us"])
                self.kept.append(msg)
            msg = self._line(max(0.0, deadline - time.monotonic()))
            if msg is None:
                raise EmulatorError(f"run_until {t_us}: not reached in {wall_timeout} s")
            self._events.append(msg)

    def wait_until(self, t_us: int, wall_timeout: float = 120.0) -> dict[str, Any]:
        """Block until robot time t_us (the emulator keeps its pace); returns that record."""
        last: dict[str, Any] = {}
        for rec in self.records(every_us=10_000, until_us=t_us, wall_timeout=wall_timeout):
            last = rec
        return last


def _die_with_parent() -> None:
    """In the child: SIGTERM when the parent dies (a killed test run leaves no emulator
    spinning at full speed). Linux prctl(PR_SET_PDEATHSIG); elsewhere nothing."""
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass


class EmulatorProcess:
    """``balbot emulate`` in its own process; ``port``, ``dxl_port`` and ``truth`` once up."""

    def __init__(self, *, speed: str = "max", seed: int = 0, faults: Sequence[str] = (),
                 extra: Sequence[str] = (), lib: Path | None = None,
                 start_timeout: float = 120.0) -> None:
        cmd = [sys.executable, "-m", "balbot.cli.main", "emulate", "--speed", speed, "--seed",
               str(seed)]
        for f in faults:
            cmd += ["--fault", f]
        if lib is not None:
            cmd += ["--lib", str(lib)]
        cmd += list(extra)
        self.cmd = cmd
        self.start_timeout = start_timeout
        self.proc: subprocess.Popen[bytes] | None = None
        self.port = self.dxl_port = self.truth_path = ""
        self.truth: TruthClient | None = None
        self.banner: list[str] = []

    def start(self) -> EmulatorProcess:
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     cwd=Path(__file__).resolve().parents[1],
                                     preexec_fn=_die_with_parent)
        assert self.proc.stdout is not None
        deadline = time.monotonic() + self.start_timeout
        fd = self.proc.stdout.fileno()
        buf = b""
        while buf.count(b"\n") < 3:
            left = deadline - time.monotonic()
            r, _, _ = select.select([fd], [], [], max(0.0, left))
            chunk = os.read(fd, 4096) if r else b""
            if not chunk:
                err = self.stop()
                raise EmulatorError(f"emulator did not start: {buf!r} {err}")
            buf += chunk
        self.banner = buf.decode().splitlines()[:3]
        fields = dict(line.split(": ", 1) for line in self.banner)
        self.port, self.dxl_port = fields["port"], fields["dxl-port"]
        self.truth_path = fields["truth"]
        self.truth = TruthClient(self.truth_path)
        return self

    def stop(self, timeout: float = 10.0) -> str:
        """SIGTERM, wait; returns stderr. Kills only our own child if it hangs."""
        if self.truth is not None:
            self.truth.close()
            self.truth = None
        if self.proc is None:
            return ""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            _, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        return err.decode(errors="replace")

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
