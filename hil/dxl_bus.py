"""Emulated Dynamixel Protocol 2.0 bus: XM430-W350 servos answering on a pty master.

    pty = open_pty()                                  # balbot.hil.pty: keeps the slave open
    servos = robot_servos(robot)                      # balbot.hil.dxl_servo: from robot.toml
    with DxlBus(servos, fd=pty.master) as bus:        # a thread answers the host's packets
        ...                                           # dynamixel-sdk opens pty.path
        with bus.lock:                                # the plant side, between steps
            bus.servo(1).present_velocity = 42

The bus is a slave only: it parses instruction packets (hil/dxl_packet.py) and sends status
packets as the servos (hil/dxl_servo.py) would: PING, READ, WRITE, REG_WRITE, ACTION,
FACTORY_RESET, REBOOT, SYNC_READ/WRITE, BULK_READ/WRITE.

Baud rate: a servo answers only when the line runs at its own baud. The line baud is read
from the pty's termios (the host's serial driver sets it; master and slave share it), or is
fixed by ``DxlBus(baud=...)``. A changed ID or baud takes effect right after the status
packet of the write that changed it, which still goes out with the old ID at the old baud.

Not modelled: Return Delay Time (stored, not waited: time here is the emulator's), indirect
addresses, fast sync/bulk read, the CLEAR instruction (all answer "instruction error").
"""

from __future__ import annotations

import errno
import os
import select
import struct
import termios
import threading
from collections.abc import Iterable
from dataclasses import dataclass

from balbot.hil.dxl_control_table import Addr
from balbot.hil.dxl_packet import (
    BROADCAST_ID,
    HEADER,
    MAX_PACKET_LEN,
    Err,
    Inst,
    crc16,
    status_packet,
    unstuff,
)
from balbot.hil.dxl_servo import Servo

__all__ = ["DxlBus", "BusStats"]

A = Addr

_TERMIOS_BAUDS = {getattr(termios, f"B{b}"): b for b in (
    9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000,
    1152000, 1500000, 2000000, 2500000, 3000000, 3500000, 4000000)
    if hasattr(termios, f"B{b}")}


@dataclass
class BusStats:
    packets: int = 0            # instruction packets with a good CRC
    crc_errors: int = 0
    wrong_baud: int = 0         # packets no servo could hear at the line's baud
    noise_bytes: int = 0        # bytes skipped while looking for a header
    status_sent: int = 0


class DxlBus:
    """The servos on one Dynamixel bus, answering the packets a master writes to ``fd``.

    Use :meth:`feed` for pure byte-in/byte-out processing, :meth:`poll` to service the fd
    once, or :meth:`start`/:meth:`stop` (or ``with``) for a thread. ``lock`` guards the
    servos: hold it while the emulator reads goals or writes present values.
    """

    def __init__(self, servos: Iterable[Servo], fd: int | None = None, *,
                 baud: int | None = None) -> None:
        self.servos = list(servos)
        self.fd = fd
        self.baud = baud                 # None: the line's baud comes from fd's termios
        self.lock = threading.RLock()
        self.stats = BusStats()
        self._rx = bytearray()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def servo(self, dxl_id: int) -> Servo | None:
        """The first servo with this ID (duplicates answer together, as on a real bus)."""
        return next((s for s in self.servos if s.id == dxl_id), None)

    def line_baud(self) -> int | None:
        """The baud the host's serial port runs at: ``baud`` if set, else from termios."""
        if self.baud is not None or self.fd is None:
            return self.baud
        try:
            speed = termios.tcgetattr(self.fd)[5]
        except (termios.error, OSError):
            return None
        return _TERMIOS_BAUDS.get(speed)

    # byte processing ------------------------------------------------------------------
    def feed(self, data: bytes) -> bytes:
        """Take bytes from the master; return the status packets the servos send back."""
        out = bytearray()
        with self.lock:
            self._rx += data
            while True:
                pkt = self._next_packet()
                if pkt is None:
                    break
                out += self._handle(*pkt)
        return bytes(out)

    def _next_packet(self) -> tuple[int, int, bytes] | None:
        rx = self._rx
        while True:
            start = rx.find(HEADER)
            if start < 0:
                keep = 2 if rx.endswith(b"\xff\xff") else 1 if rx.endswith(b"\xff") else 0
                self.stats.noise_bytes += len(rx) - keep
                del rx[:len(rx) - keep]
                return None
            if start:
                self.stats.noise_bytes += start
                del rx[:start]
            if len(rx) < 7:
                return None
            length = rx[5] | rx[6] << 8
            if rx[3] != 0x00 or length < 3 or length > MAX_PACKET_LEN:
                del rx[:1]                    # not a real header: resynchronise
                self.stats.noise_bytes += 1
                continue
            if len(rx) < 7 + length:
                return None
            pkt = bytes(rx[:7 + length])
            del rx[:7 + length]
            dxl_id = pkt[4]
            if crc16(pkt[:-2]) != struct.unpack("<H", pkt[-2:])[0]:
                self.stats.crc_errors += 1
                return dxl_id, -1, b""
            body = unstuff(pkt[7:-2])
            self.stats.packets += 1
            return dxl_id, body[0], body[1:]

    def _hearing(self) -> list[Servo]:
        """Servos that can make sense of the line at its present baud."""
        baud = self.line_baud()
        heard = [s for s in self.servos if s.connected and (baud is None or s.baud == baud)]
        if not heard:
            self.stats.wrong_baud += 1
        return heard

    def _handle(self, dxl_id: int, inst: int, params: bytes) -> bytes:
        servos = self._hearing()
        if dxl_id == BROADCAST_ID:
            return self._broadcast(servos, inst, params)
        targets = [s for s in servos if s.id == dxl_id]
        out = bytearray()
        for s in targets:
            out += self._unicast(s, inst, params)
        return bytes(out)

    def _status(self, s: Servo, err: int, params: bytes = b"") -> bytes:
        self.stats.status_sent += 1
        return status_packet(s.id, s.status_error(err), params)

    def _reply(self, s: Servo, inst: int, err: int, params: bytes = b"") -> bytes:
        level = s.get(A.STATUS_RETURN_LEVEL)
        if inst != Inst.PING and (level == 0 or (level == 1 and inst != Inst.READ)):
            return b""
        return self._status(s, err, params)

    def _unicast(self, s: Servo, inst: int, p: bytes) -> bytes:
        if inst == -1:
            return self._status(s, Err.CRC)
        if inst == Inst.PING:
            return self._status(s, Err.NONE, struct.pack("<HB", s.get(A.MODEL_NUMBER),
                                                        s.get(A.FIRMWARE_VERSION)))
        if inst == Inst.READ:
            if len(p) != 4:
                return self._reply(s, inst, Err.DATA_LENGTH)
            addr, length = struct.unpack("<HH", p)
            err, data = s.read(addr, length)
            return self._reply(s, inst, err, data)
        if inst in (Inst.WRITE, Inst.REG_WRITE):
            if len(p) < 3:
                return self._reply(s, inst, Err.DATA_LENGTH)
            addr = p[0] | p[1] << 8
            # The status goes out first, with the old ID at the old baud; then it applies.
            err = s.check_write(addr, p[2:])
            reply = self._reply(s, inst, err)
            if not err:
                (s.write if inst == Inst.WRITE else s.reg_write)(addr, p[2:])
            return reply
        if inst == Inst.ACTION:
            return self._reply(s, inst, s.action())
        if inst == Inst.REBOOT:
            reply = self._reply(s, inst, Err.NONE)
            s.reboot()
            return reply
        if inst == Inst.FACTORY_RESET:
            option = p[0] if len(p) == 1 else -1
            if option not in (0xFF, 0x01, 0x02):
                return self._reply(s, inst, Err.DATA_RANGE if p else Err.DATA_LENGTH)
            reply = self._reply(s, inst, Err.NONE)
            s.factory_reset(option)
            return reply
        return self._reply(s, inst, Err.INSTRUCTION)

    def _broadcast(self, servos: list[Servo], inst: int, p: bytes) -> bytes:
        out = bytearray()
        if inst == Inst.PING:                         # everyone answers, lowest ID first
            for s in sorted(servos, key=lambda s: s.id):
                out += self._unicast(s, inst, p)
        elif inst == Inst.SYNC_READ and len(p) >= 4:
            addr, length = struct.unpack_from("<HH", p)
            for dxl_id in p[4:]:
                for s in (s for s in servos if s.id == dxl_id):
                    err, data = s.read(addr, length)
                    out += self._reply(s, Inst.READ, err, data)
        elif inst == Inst.SYNC_WRITE and len(p) >= 4:
            addr, length = struct.unpack_from("<HH", p)
            rows = p[4:]
            step = 1 + length
            for i in range(0, len(rows) - step + 1, step):
                for s in (s for s in servos if s.id == rows[i]):
                    s.write(addr, rows[i + 1:i + step])
        elif inst == Inst.BULK_READ:
            for i in range(0, len(p) - 4, 5):
                dxl_id, addr, length = struct.unpack_from("<BHH", p, i)
                for s in (s for s in servos if s.id == dxl_id):
                    err, data = s.read(addr, length)
                    out += self._reply(s, Inst.READ, err, data)
        elif inst == Inst.BULK_WRITE:
            i = 0
            while i + 5 <= len(p):
                dxl_id, addr, length = struct.unpack_from("<BHH", p, i)
                for s in (s for s in servos if s.id == dxl_id):
                    s.write(addr, p[i + 5:i + 5 + length])
                i += 5 + length
        elif inst in (Inst.WRITE, Inst.REG_WRITE) and len(p) >= 3:
            for s in servos:
                (s.write if inst == Inst.WRITE else s.reg_write)(p[0] | p[1] << 8, p[2:])
        elif inst == Inst.ACTION:
            for s in servos:
                s.action()
        elif inst == Inst.REBOOT:
            for s in servos:
                s.reboot()
        elif inst == Inst.FACTORY_RESET and len(p) == 1:
            for s in servos:
                s.factory_reset(p[0])
        return bytes(out)

    # the fd ---------------------------------------------------------------------------
    def poll(self, timeout: float = 0.0) -> bool:
        """Wait up to ``timeout`` s for bytes on ``fd``, answer them; True if any came."""
        if self.fd is None:
            raise ValueError("DxlBus.poll needs an fd")
        ready, _, _ = select.select([self.fd], [], [], timeout)
        if not ready:
            return False
        try:
            data = os.read(self.fd, 4096)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EIO):   # EIO: no slave open right now
                return False
            raise
        reply = self.feed(data)
        if reply:
            os.write(self.fd, reply)
        return bool(data)

    def start(self) -> DxlBus:
        """Serve ``fd`` from a daemon thread until :meth:`stop`."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="dxl-bus", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self.poll(0.05):
                # An fd with no slave open reads EIO at once: don't spin on it.
                self._stop.wait(0.001)

    def __enter__(self) -> DxlBus:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
