"""The emulated OpenCR as a process: the C world (hil/world.py) behind two ptys and a truth
socket, paced against the wall clock by a speed factor.

    port: /dev/pts/N         host link (USB CDC of the OpenCR): balbot teleop/track/... --port
    dxl-port: /dev/pts/M     Dynamixel Protocol 2.0 (the OpenCR's USB-to-Dynamixel bridge)
    truth: /tmp/balbot-emu-XXXX/truth.sock   ground truth + fault injection (hil/truth.py)

Why Python here and C below: the hot path (firmware poll loop, 1 kHz plant, bus, IMU, PRNG)
runs in C in chunks of simulated time, so the ctypes cost is per chunk, not per step; the
ptys, the socket, the Protocol 2.0 slave (hil/dxl_bus.py) and the CLI are simpler and
safer in Python. Pacing only decides *when* a chunk runs, never what happens in it: the
firmware sees simulated time only, so a run without host input is identical at any speed
and across pauses, and host bytes take effect at the robot time they arrived.

The truth socket speaks JSON lines; see :class:`hil.truth.TruthClient` for the commands.
"""

from __future__ import annotations

import errno
import json
import math
import os
import select
import signal
import socket
import sys
import tempfile
import termios
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from balbot.codegen.robot import Robot
from balbot.common import protocol as P
from balbot.hil import registry
from balbot.hil.pty import Pty, open_pty
from balbot.hil.world import Fault, FaultError, World, parse_fault, record_dict

__all__ = ["Emulator", "EmulatorOptions", "parse_speed"]

_STALE_TX_BYTES = 8192   # unread bytes in the host pty beyond which nobody is listening
_CLIENT_BACKLOG = 16 << 20   # a subscriber this far behind is unsubscribed (memory bound)


def parse_speed(text: str) -> float:
    """``1`` real time, ``10`` ten times faster, ``0`` / ``max``: as fast as possible (inf)."""
    if text.strip().lower() in ("0", "max", "inf"):
        return math.inf
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"speed must be a number or 'max', got {text!r}") from None
    if not v > 0:
        raise ValueError(f"speed must be > 0 (or 0 / max for as fast as possible), got {v}")
    return v


@dataclass
class EmulatorOptions:
    speed: float = 1.0                    # simulated s per wall s (inf: as fast as possible)
    seed: int = 0
    faults: list[Fault] = field(default_factory=list)
    paused: bool = False                  # start paused (the truth socket resumes / steps)
    duration_s: float | None = None       # stop by itself at this robot time
    poll_us: int = 50
    bus_timeout_us: int = 1000
    record_every_us: int = 1000
    eeprom: Path | None = None            # the board's EEPROM as a file (None: RAM only)
    build_errors: list[str] = field(default_factory=list)   # World.build_error specs


class _Client:
    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.buf = b""
        self.out = bytearray()
        self.every_us = 0          # 0: not subscribed
        self.next_us = 0


class Emulator:
    """One emulated robot. ``open()`` creates the ptys and socket; ``serve()`` runs until
    ``stop()`` (or a signal); ``close()`` removes what ``open()`` created."""

    def __init__(self, world: World, robot: Robot, opts: EmulatorOptions) -> None:
        self.world, self.robot, self.opts = world, robot, opts
        self.world.faults(opts.faults)
        self.host: Pty | None = None
        self.dxl: Pty | None = None
        self.bus: Any = None
        self.servos: list[Any] = []
        self.tmpdir: Path | None = None
        self.sock_path: Path | None = None
        self.server: socket.socket | None = None
        self.clients: list[_Client] = []
        self.running = False
        # Set by stop() (a signal handler, another thread) and the truth socket's quit;
        # kept apart from ``running`` so a stop that comes before serve() starts is not
        # lost when serve() sets ``running``.
        self.stop_requested = False
        self.paused = opts.paused
        self.speed = opts.speed
        self.host_tx_dropped = 0
        # What the hosts stream, read off their bytes (a pacing hint for lockstep drivers;
        # the firmware parses the same bytes itself): the newest traj_point's robot time
        # (t_ms of the robot's clock, which starts at 0 here), and whether points are what
        # the host sends now (a mode request ends a stream until the next point).
        self._host_frames = P.Decoder()
        self.last_point_us = 0
        self.points_streaming = False
        self._base_wall = 0.0
        self._base_sim = 0
        self._step_target: int | None = None      # run_until requested while paused

    # lifecycle ----------------------------------------------------------------------------
    def open(self) -> None:
        self.host = open_pty(nonblocking=True)
        self.dxl = open_pty(nonblocking=True)
        self._open_bus()
        self.tmpdir = Path(tempfile.mkdtemp(prefix="balbot-emu-"))
        self.sock_path = self.tmpdir / "truth.sock"
        self.server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.server.bind(str(self.sock_path))
        self.server.listen(8)
        self.server.setblocking(False)
        registry.announce(self.tmpdir, port=self.host.path, dxl_port=self.dxl.path,
                          truth=str(self.sock_path))

    def close(self) -> None:
        for c in self.clients:
            c.sock.close()
        self.clients.clear()
        if self.server is not None:
            self.server.close()
            self.server = None
        for p in (self.host, self.dxl):
            if p is not None:
                p.close()
        self.host = self.dxl = None
        if self.sock_path is not None and self.sock_path.exists():
            self.sock_path.unlink()
        if self.tmpdir is not None:
            (self.tmpdir / registry.FILE_NAME).unlink(missing_ok=True)
            try:
                self.tmpdir.rmdir()
            except OSError:
                pass
            self.tmpdir = None

    def banner(self) -> list[str]:
        assert self.host and self.dxl and self.sock_path
        return [f"port: {self.host.path}", f"dxl-port: {self.dxl.path}",
                f"truth: {self.sock_path}"]

    def stop(self, *_: object) -> None:
        """End serve() (also when called before it starts); a signal handler."""
        self.stop_requested = True
        self.running = False

    # the Dynamixel bridge -----------------------------------------------------------------
    def _open_bus(self) -> None:
        """hil/dxl_bus.py serves the Protocol 2.0 side with the servo's access rules; the C
        world owns the tables the firmware uses. The Python tables start as the C defaults
        are replaced by them (one source of the defaults: dxl_control_table), are refreshed
        from C before every packet batch and written back after every accepted write."""
        from balbot.hil.dxl_bus import DxlBus
        from balbot.hil.dxl_servo import robot_servos

        self.servos = robot_servos(self.robot)
        for role, s in enumerate(self.servos):
            self.world.servo_poke(role, 0, bytes(s.table))
            s.on_write = self._servo_written
        self.bus = DxlBus(self.servos, fd=self.dxl.master if self.dxl else None)
        # built wrong from the start: after the bridge loaded the servo tables, before the
        # power-on (cIMU calibrates the gyro in the board's own axes)
        for spec in self.opts.build_errors:
            self.world.build_error(spec)
        self.world.boot()

    def _servo_written(self, servo: Any, addr: int, length: int) -> None:
        role = self.servos.index(servo)
        self.world.servo_poke(role, addr, bytes(servo.table[addr:addr + length]))

    def _sync_servos_from_world(self) -> None:
        for role, s in enumerate(self.servos):
            s.table[:] = self.world.servo_peek(role, 0, len(s.table))
            s.connected = self.world.servo_present(role)

    # pacing -------------------------------------------------------------------------------
    def _rebase(self) -> None:
        self._base_wall = time.monotonic()
        self._base_sim = self.world.t_us

    def _target_us(self) -> int:
        """Robot time the pacing allows now."""
        if self.paused:
            return self._step_target if self._step_target is not None else self.world.t_us
        if math.isinf(self.speed):
            return self.world.t_us + 10_000
        return self._base_sim + int((time.monotonic() - self._base_wall) * self.speed * 1e6)

    def _chunk_us(self) -> int:
        """Robot time per C call: ~1 ms of wall time, 1..10 ms of robot time, so host bytes
        are taken up within a millisecond at real time and the ctypes cost stays small."""
        if math.isinf(self.speed):
            return 5_000
        return int(min(10_000, max(1_000, self.speed * 1_000)))

    def serve(self) -> None:
        """Run until stop() (even one made before this call), a signal or
        opts.duration_s."""
        self.running = not self.stop_requested
        self._rebase()
        q = self.opts.poll_us
        end_us = None if self.opts.duration_s is None else int(self.opts.duration_s * 1e6)
        while self.running and not self.stop_requested:
            target = self._target_us()
            t = self.world.t_us
            if end_us is not None:
                target = min(target, end_us)
                if t >= end_us:
                    break
            if target > t:
                nxt = min(target, t + self._chunk_us())
                nxt = max((nxt // q) * q, t + q)          # aligned: chunking changes nothing
                self.world.run_until(nxt)
                if self._step_target is not None and self.world.t_us >= self._step_target:
                    self._step_target = None
                    self._broadcast({"event": "reached", "t_us": self.world.t_us})
                if not math.isinf(self.speed) and not self.paused:
                    lag = self._target_us() - self.world.t_us
                    if lag > 200_000:    # this machine cannot keep up: slip, don't burst
                        self._rebase()
            self._flush_host()
            self._flush_records()
            behind = self._target_us() > self.world.t_us
            timeout = 0.0 if behind else (0.05 if self.paused else
                                          min(0.002, self._chunk_us() / self.speed * 1e-6))
            self._wait_io(timeout)

    # I/O ----------------------------------------------------------------------------------
    def _wait_io(self, timeout: float) -> None:
        assert self.host and self.dxl and self.server
        rlist: list[Any] = [self.host.master, self.dxl.master, self.server]
        rlist += [c.sock for c in self.clients]
        wlist = [c.sock for c in self.clients if c.out]
        try:
            r, w, _ = select.select(rlist, wlist, [], timeout)
        except InterruptedError:
            return
        if self.host.master in r:
            self._read_host()
        if self.dxl.master in r:
            self._serve_dxl()
        if self.server in r:
            self._accept()
        for c in list(self.clients):
            if c.sock in r:
                self._read_client(c)
            if c.sock in w and c in self.clients:
                self._write_client(c)

    def _read_host(self) -> None:
        assert self.host
        try:
            data = os.read(self.host.master, 65536)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EIO):
                return
            raise
        self.world.host_rx(data)
        for f in self._host_frames.feed(data):
            if f.name == "traj_point":
                self.last_point_us = max(self.last_point_us, 1000 * int(f.msg.t_ms))
                self.points_streaming = True
            elif f.name == "mode":
                self.points_streaming = False

    def _flush_host(self) -> None:
        """Bytes the firmware sent: to the host pty. If no one reads it (host gone), the
        backlog is flushed so a host that (re)connects starts from fresh telemetry; the
        firmware never sees this (its USB buffer drains on the simulated clock)."""
        assert self.host
        data = self.world.host_tx()
        if not data:
            return
        if self.host.unread() > _STALE_TX_BYTES:
            termios.tcflush(self.host.slave, termios.TCIFLUSH)
        try:
            n = os.write(self.host.master, data)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EIO):
                raise
            n = 0
        self.host_tx_dropped += len(data) - n

    def _serve_dxl(self) -> None:
        self._sync_servos_from_world()
        self.bus.poll(0.0)

    # truth socket -------------------------------------------------------------------------
    def _accept(self) -> None:
        assert self.server
        try:
            sock, _ = self.server.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        self.clients.append(_Client(sock))

    def _drop(self, c: _Client) -> None:
        c.sock.close()
        self.clients.remove(c)

    def _read_client(self, c: _Client) -> None:
        try:
            data = c.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(c)
            return
        c.buf += data
        while b"\n" in c.buf:
            line, c.buf = c.buf.split(b"\n", 1)
            if line.strip():
                self._send(c, self._command(c, line))

    def _write_client(self, c: _Client) -> None:
        try:
            n = c.sock.send(c.out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop(c)
            return
        del c.out[:n]

    def _send(self, c: _Client, msg: dict[str, Any]) -> None:
        c.out += json.dumps(msg, separators=(",", ":")).encode() + b"\n"

    def _broadcast(self, msg: dict[str, Any]) -> None:
        for c in self.clients:
            self._send(c, msg)

    def _flush_records(self) -> None:
        recs = self.world.records()
        subs = [c for c in self.clients if c.every_us]
        if not subs:
            return
        for r in recs:
            for c in subs:
                if r.t_us >= c.next_us:
                    c.next_us = r.t_us - r.t_us % c.every_us + c.every_us
                    self._send(c, {"event": "record", **record_dict(r)})
        for c in subs:
            if len(c.out) > _CLIENT_BACKLOG:
                c.every_us = 0
                self._send(c, {"event": "unsubscribed", "reason": "client not reading"})
            if c.out:
                self._write_client(c)

    def _command(self, c: _Client, line: bytes) -> dict[str, Any]:
        try:
            req = json.loads(line)
            cmd = req["cmd"]
        except (ValueError, KeyError, TypeError):
            return {"ok": False, "error": "expected a JSON object with 'cmd'"}
        w = self.world
        try:
            if cmd == "truth":
                return {"ok": True, **record_dict(w.snapshot())}
            if cmd == "subscribe":      # every_us 0: unsubscribe
                every = int(req.get("every_us", self.opts.record_every_us))
                c.every_us = every and max(self.opts.record_every_us, every)
                c.next_us = w.t_us
                return {"ok": True, "every_us": c.every_us}
            if cmd == "fault":
                f = parse_fault(str(req["spec"]), self.robot)
                w.fault(f, now="at=" not in str(req["spec"]))
                return {"ok": True, "t_us": w.t_us, "fault": str(f)}
            if cmd == "place":       # stand the robot up (re-arm tests), at rest
                if w.on_stand and not req.get("stand"):
                    w.stand(False)   # taken off the stand, onto the floor
                w.place(*(float(req.get(k, 0.0)) for k in ("x", "y", "yaw", "pitch")))
                if req.get("stand"):
                    w.stand(True)
                return {"ok": True, "t_us": w.t_us, "stand": w.on_stand}
            if cmd == "tilt":        # on the stand: the body held at this pitch (rad)
                w.tilt(float(req.get("pitch", 0.0)))
                return {"ok": True, "t_us": w.t_us}
            if cmd == "hand":        # the tester's hand on the stand (World.hand)
                w.hand(str(req["what"]), str(req["side"]), float(req["seconds"]),
                       float(req.get("rate", 0.0)))
                return {"ok": True, "t_us": w.t_us}
            if cmd == "pause":
                self.paused = True
                return {"ok": True, "t_us": w.t_us}
            if cmd == "resume":
                self.paused = False
                self._step_target = None
                self._rebase()
                return {"ok": True, "t_us": w.t_us}
            if cmd == "run_until":   # while paused: run to t_us, then report "reached"
                target = int(req["t_us"])
                self._read_host()    # bytes the host wrote before asking arrive first
                if target <= w.t_us:
                    self._send(c, {"ok": True, "t_us": w.t_us})
                    return {"event": "reached", "t_us": w.t_us}
                self._step_target = target
                return {"ok": True, "t_us": w.t_us}
            if cmd == "speed":
                self.speed = parse_speed(str(req["value"]))
                self._rebase()
                return {"ok": True}
            if cmd == "stats":
                return {"ok": True, "t_us": w.t_us, **w.stats(),
                        "host_tx_dropped": self.host_tx_dropped,
                        "host_unread": self.host.unread() if self.host else 0,
                        "last_point_us": self.last_point_us,
                        "points_streaming": self.points_streaming,
                        **{f"dxl_{k}": v for k, v in vars(self.bus.stats).items()},
                        "dxl_line_baud": self.bus.line_baud()}
            if cmd == "quit":
                self.stop()
                return {"ok": True}
        except (FaultError, ValueError, KeyError) as exc:
            return {"ok": False, "error": str(exc)}
        return {"ok": False, "error": f"unknown command {cmd!r}"}


def run_emulator(robot: Robot, opts: EmulatorOptions, *, lib: Path | None = None,
                 plant_robot: Robot | None = None, out: Iterable[Any] = ()) -> int:
    """Build, open, print the banner (port first, flushed), serve until SIGINT/SIGTERM."""
    world = World.create(robot, lib=lib, plant_robot=plant_robot, seed=opts.seed,
                         poll_us=opts.poll_us,
                         bus_timeout_us=opts.bus_timeout_us,
                         record_every_us=opts.record_every_us, nv_file=opts.eeprom)
    emu = Emulator(world, robot, opts)
    old = {s: signal.signal(s, emu.stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        emu.open()
        for line in emu.banner():
            print(line, flush=True)
        for extra in out:
            print(extra, flush=True)
        sys.stdout.flush()
        emu.serve()
    finally:
        emu.close()
        for s, h in old.items():
            signal.signal(s, h)
    return 0
