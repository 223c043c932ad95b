"""Keyboard teleoperation: keys -> (v, w, knee height) setpoints streamed at a steady rate.

    state = Setpoint()
    state = apply_key(state, "up", limits)          # pure: the whole key map lives here
    drive(robot, keys, limits)                      # the loop: sends, shows status, stops

Layers: :func:`apply_key` and :func:`decode_keys` are pure; :class:`TtyKeys` puts a terminal
in cbreak mode (only while it runs); :class:`LineKeys` reads key names line by line when
stdin is not a terminal (tests, scripts: ``printf 'up\\nup\\nq\\n' | balbot teleop``).

Safety stays on the robot: if this program dies, the setpoints stop and the firmware's host
timeout stops the wheels. On quit (``q``, end of input, Ctrl-C) a zero setpoint and mode
``balance`` are sent.
"""

from __future__ import annotations

import math
import os
import queue
import select
import sys
import termios
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import IO, Any, Protocol

from balbot.common import protocol as P

__all__ = ["Setpoint", "Limits", "apply_key", "decode_keys", "format_status", "KEYS",
           "STATUS_WIDTH",
           "TtyKeys", "LineKeys", "KeySource", "drive", "open_keys", "HELP"]

#: Key names understood by :func:`apply_key` (what :func:`decode_keys` produces).
KEYS = ("up", "down", "left", "right", "space", "pgup", "pgdn", "u", "d", "q")
HELP = ("arrows: speed / turn   space: stop   PgUp/PgDn or u/d: knees up/down   q: quit\n"
        "status: asked v m/s, w rad/s, knee mm | robot mode, pitch deg, v m/s, battery")
#: The status line fits an 80-column terminal (one column spare: no wrap at the edge).
STATUS_WIDTH = 79
_QUIT = {"q", "Q", "ctrl-c", "ctrl-d", "eof", "quit"}


@dataclass(frozen=True)
class Setpoint:
    v: float = 0.0          # m/s, forward +
    w: float = 0.0          # rad/s, counter-clockwise (left) +
    knee: float = 0.0       # m, leg-length offset from nominal
    quit: bool = False


@dataclass(frozen=True)
class Limits:
    v_step: float = 0.05
    w_step: float = 0.25
    knee_step: float = 0.005
    v_max: float = 0.45
    w_max: float = 2.0
    knee_min: float = -0.05
    knee_max: float = 0.05

    @classmethod
    def from_robot(cls, robot: Any) -> Limits:
        """Speed limits from [safety]; the knee range from the leg geometry: the leg length
        (hip to axle) at knee_min/knee_max minus the one at knee_nominal."""
        a, b = robot["thigh_length"], robot["shin_length"]

        def leg(knee: float) -> float:     # law of cosines over the interior knee angle
            return math.sqrt(a * a + b * b - 2 * a * b * math.cos(knee))

        nominal = leg(robot["knee_nominal"])
        return cls(v_max=robot["max_speed"], w_max=robot["max_yaw_rate"],
                   knee_min=leg(robot["knee_min"]) - nominal,
                   knee_max=leg(robot["knee_max"]) - nominal)


def _clamp(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


def apply_key(s: Setpoint, key: str, lim: Limits) -> Setpoint:
    """The setpoint after one key; unknown keys change nothing. Values are rounded to the
    step grid so repeated steps land exactly on zero again."""
    def step(x: float, d: float, lo: float, hi: float) -> float:
        return round(_clamp(x + d, lo, hi), 6)

    if key in _QUIT:
        return replace(s, quit=True)
    if key == "up":
        return replace(s, v=step(s.v, lim.v_step, -lim.v_max, lim.v_max))
    if key == "down":
        return replace(s, v=step(s.v, -lim.v_step, -lim.v_max, lim.v_max))
    if key == "left":
        return replace(s, w=step(s.w, lim.w_step, -lim.w_max, lim.w_max))
    if key == "right":
        return replace(s, w=step(s.w, -lim.w_step, -lim.w_max, lim.w_max))
    if key in ("space", " ", "stop", "s"):
        return replace(s, v=0.0, w=0.0)
    if key in ("pgup", "u"):
        return replace(s, knee=step(s.knee, lim.knee_step, lim.knee_min, lim.knee_max))
    if key in ("pgdn", "d"):
        return replace(s, knee=step(s.knee, -lim.knee_step, lim.knee_min, lim.knee_max))
    return s


_ESCAPES = {b"\x1b[A": "up", b"\x1b[B": "down", b"\x1b[C": "right", b"\x1b[D": "left",
            b"\x1bOA": "up", b"\x1bOB": "down", b"\x1bOC": "right", b"\x1bOD": "left",
            b"\x1b[5~": "pgup", b"\x1b[6~": "pgdn"}


def decode_keys(data: bytes) -> tuple[list[str], bytes]:
    """Terminal bytes -> key names, plus an unfinished escape sequence to prepend to the
    next read. Unknown escape sequences are dropped whole."""
    keys: list[str] = []
    i = 0
    while i < len(data):
        c = data[i:i + 1]
        if c == b"\x1b":
            rest = data[i:]
            match = next((seq for seq in _ESCAPES if rest.startswith(seq)), None)
            if match:
                keys.append(_ESCAPES[match])
                i += len(match)
                continue
            if any(seq.startswith(rest) for seq in _ESCAPES):
                return keys, rest              # the rest of the sequence is still coming
            j = i + 1                          # unknown: skip ESC [ params final-byte
            if j < len(data) and data[j:j + 1] in (b"[", b"O"):
                j += 1
                while j < len(data) and not 0x40 <= data[j] <= 0x7E:
                    j += 1
                j += 1
            i = j
            continue
        keys.append({b" ": "space", b"\x03": "ctrl-c", b"\x04": "ctrl-d"}.get(
            c, c.decode("latin-1")))
        i += 1
    return keys, b""


class KeySource(Protocol):
    def poll(self, timeout: float) -> list[str]:
        """Keys typed within ``timeout`` s (``["eof"]`` once input ends)."""
        ...


class TtyKeys:
    """Keys from a terminal in cbreak mode (no echo, no line buffering; Ctrl-C stays a
    signal). The terminal is restored on exit, whatever happens."""

    def __init__(self, stream: IO[str]) -> None:
        self.fd = stream.fileno()
        self._saved: list[Any] | None = None
        self._pending = b""

    def __enter__(self) -> TtyKeys:
        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._saved is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)

    def poll(self, timeout: float) -> list[str]:
        ready, _, _ = select.select([self.fd], [], [], max(0.0, timeout))
        if not ready:
            if self._pending:                   # a lone ESC: nothing followed it
                self._pending = b""
            return []
        data = os.read(self.fd, 64)
        if not data:
            return ["eof"]
        keys, self._pending = decode_keys(self._pending + data)
        return keys


class LineKeys:
    """Key names from a text stream, whitespace-separated, any number per line (``up``,
    ``left``, ``space``, ``u``, ``q`` ...); end of input counts as ``eof`` (quit). A thread
    reads, so this works on pipes and files alike. ``paced``: :func:`drive` applies them
    one per setpoint period (a pipe delivers them all at once)."""

    paced = True

    def __init__(self, stream: IO[str]) -> None:
        self._q: queue.Queue[str] = queue.Queue()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def __enter__(self) -> LineKeys:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def _read(self, stream: IO[str]) -> None:
        for line in stream:
            for word in line.split():
                self._q.put(word)
        self._q.put("eof")

    def poll(self, timeout: float) -> list[str]:
        keys: list[str] = []
        try:
            keys.append(self._q.get(timeout=max(0.0, timeout)))
            while True:
                keys.append(self._q.get_nowait())
        except queue.Empty:
            pass
        return keys


def format_status(tel: dict[str, Any] | None, s: Setpoint) -> str:
    """One status line of at most STATUS_WIDTH characters: what was asked, and what the
    robot says (units in HELP); faults that do not fit are counted (``tilt +2``)."""
    asked = f"v{s.v:+.2f} w{s.w:+.2f} knee{s.knee * 1000:+.0f}mm"
    if tel is None:
        return f"{asked} | no telemetry yet"
    head = (f"{asked} | {P.enum_name('mode', tel['mode'])} "
            f"pitch{math.degrees(tel['pitch']):+.1f}deg v{tel['v']:+.2f} "
            f"{tel['battery_mv'] / 1000:.1f}V ")
    names = P.fault_names(tel["faults"])
    room = STATUS_WIDTH - len(head)
    text = ""
    for shown in range(len(names), -1, -1):
        more = len(names) - shown
        text = (",".join(names[:shown]) + (f" +{more}" if more else "")).strip()
        if len(text) <= room:
            break
    return (head + (text or "ok"))[:STATUS_WIDTH]


def drive(robot: Any, keys: KeySource, limits: Limits, *, rate_hz: float = 20.0,
          show: Callable[[str], None] = lambda _: None,
          clock: Callable[[], float] = time.monotonic) -> Setpoint:
    """Run until quit: every key change is sent at once, and the setpoint is re-sent every
    1/rate_hz s (that also feeds the robot's host timeout). Keys from a source marked
    ``paced`` (piped key names) take effect one per period, as if typed, not all in the
    same instant. Always ends with a zero setpoint and mode balance. Returns the last
    setpoint asked for."""
    if robot.info is not None and robot.info.mode == P.Mode.IDLE:
        robot.set_mode("balance")
    robot.set_mode("teleop")
    state = Setpoint()
    tel: dict[str, Any] | None = None
    period = 1.0 / rate_hz
    next_key = next_send = clock()
    paced = bool(getattr(keys, "paced", False))
    pending: deque[str] = deque()
    try:
        while not state.quit:
            got = keys.poll(max(0.0, next_send - clock()))
            if paced:
                pending.extend(got)
                # one key per period: the first at once, the next a period later
                got = [pending.popleft()] if pending and clock() >= next_key else []
                if got:
                    next_key = clock() + period
            for key in got:
                new = apply_key(state, key, limits)
                if new.quit:
                    state = new
                    break
                if new != state:
                    state = new
                    robot.send_setpoint(state.v, state.w, state.knee)
                    next_send = clock() + period
            if state.quit:
                break
            while (t := robot.read_telemetry(timeout=0)) is not None:
                tel = t
            if clock() >= next_send:
                robot.send_setpoint(state.v, state.w, state.knee)
                next_send += period
                if next_send < clock():            # fell behind (suspended?): no burst
                    next_send = clock() + period
                show(format_status(tel, state))
    except BaseException:
        _stop(robot, quiet=True)                   # the original error is the one to see
        raise
    _stop(robot)
    show(format_status(tel, Setpoint()))
    return state


def _stop(robot: Any, quiet: bool = False) -> None:
    """Zero setpoint, then mode balance (the robot keeps standing)."""
    try:
        robot.send_setpoint(0.0, 0.0, 0.0)
        robot.set_mode("balance")
    except Exception:
        if not quiet:
            raise


def open_keys(stream: IO[str] = sys.stdin) -> TtyKeys | LineKeys:
    """Raw keys from a terminal, else key names line by line."""
    return TtyKeys(stream) if stream.isatty() else LineKeys(stream)
