"""A small fake robot on a pty: answers the protocol like the firmware should, so the host
library and CLI are tested before (and independently of) the emulated OpenCR.

Deterministic: telemetry is sent only when asked (``send_telemetry(n)``), or ``n`` frames
right after the handshake (``telemetry_after_hello``); sequence gaps are injected by
skipping seq numbers.
"""

from __future__ import annotations

import os
import select
import threading
import tty
from typing import Any

from balbot.codegen import robot as robot_description
from balbot.common import protocol as P


class FakeRobot:
    def __init__(self, *, spec_hash: int = P.SPEC_HASH, version: int = P.PROTOCOL_VERSION,
                 silent: bool = False, telemetry_after_hello: int = 0,
                 skip_seq_every: int = 0, garbage_hello_reply: bool = False,
                 refuse_sets: bool = False, drop_replies: int = 0) -> None:
        self.spec_hash, self.version, self.silent = spec_hash, version, silent
        self.telemetry_after_hello = telemetry_after_hello
        self.skip_seq_every = skip_seq_every
        self.garbage_hello_reply = garbage_hello_reply
        self.refuse_sets = refuse_sets
        self.drop_replies = drop_replies      # answers to swallow, like a spent reply budget
        self.params = [[t.name, t.value, t.min, t.max]
                       for t in robot_description.load().tunables()]
        self.mode = 0
        #: Reporting a tilt (fallen): like the firmware (balbot_set_mode), every mode but
        #: idle is refused until the robot is upright again.
        self.tilted = False
        #: Mode requests refused with "attitude settling" (as the firmware does until its
        #: attitude estimate has converged after boot) before one is accepted.
        self.settling_refusals = 0
        self.received: list[Any] = []
        self.seq = 0
        self._sent = 0
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._decoder = P.Decoder()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> FakeRobot:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        os.close(self._master)
        os.close(self._slave)

    # --- sending ---------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        with self._lock:
            self._sent += 1
            if self.skip_seq_every and self._sent % self.skip_seq_every == 0:
                self.seq = (self.seq + 1) & 0xFF          # a frame "lost" on the wire
            data = P.encode(msg, self.seq)
            self.seq = (self.seq + 1) & 0xFF
            os.write(self._master, data)

    def send_telemetry(self, n: int) -> None:
        for i in range(n):
            self.send(P.TelemetryMsg(t_us=i * 20000, t_ms=i * 20, mode=self.mode, pitch=0.01 * i,
                                     x=0.001 * i, v=0.1, battery_mv=12000))

    def _hello_reply(self) -> Any:
        return P.HelloReplyMsg(protocol_version=self.version, spec_hash=self.spec_hash,
                               robot_digest=robot_description.load().digest(),
                               firmware_version="fake-1", control_rate_hz=200,
                               param_count=len(self.params), mode=self.mode, faults=0x2)

    def _param_value(self, pid: int) -> Any:
        name, value, lo, hi = self.params[pid]
        return P.ParamValueMsg(id=pid, count=len(self.params), value=value, min=lo, max=hi,
                               name=name)

    # --- answering -------------------------------------------------------------------
    def _loop(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.02)
            if not ready:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:       # the host closed its side
                continue
            for frame in self._decoder.feed(data):
                self.received.append(frame.msg)
                if not self.silent:
                    self._answer(frame)

    def _answer(self, frame: P.Frame) -> None:
        m = frame.msg
        if self.drop_replies and frame.name not in ("hello", "setpoint", "heartbeat"):
            self.drop_replies -= 1
            return
        ack = P.AckMsg(msg_id=m.ID, seq=frame.seq)
        if frame.name == "hello":
            if self.garbage_hello_reply:   # a hello_reply of some other spec: CRC differs
                raw = bytearray(P.encode(self._hello_reply(), self.seq))
                os.write(self._master, P.cobs_encode(_corrupt_crc(raw)) + b"\0")
                return
            self.send(self._hello_reply())
            self.send_telemetry(self.telemetry_after_hello)
        elif frame.name == "param_list":
            for pid in range(m.start, len(self.params)):
                self.send(self._param_value(pid))
        elif frame.name == "param_get":
            if m.id >= len(self.params):
                self.send(P.NackMsg(msg_id=m.ID, seq=frame.seq, code=P.NackCode.UNKNOWN_PARAM,
                                    reason="no such param"))
            else:
                self.send(self._param_value(m.id))
        elif frame.name == "param_set":
            if m.id >= len(self.params):
                self.send(P.NackMsg(msg_id=m.ID, seq=frame.seq, code=P.NackCode.UNKNOWN_PARAM,
                                    reason="no such param"))
                return
            _, _, lo, hi = self.params[m.id]
            if self.refuse_sets:
                self.send(P.NackMsg(msg_id=m.ID, seq=frame.seq, code=P.NackCode.REFUSED,
                                    reason="not while balancing"))
                return
            if not lo <= m.value <= hi:
                self.send(P.NackMsg(msg_id=m.ID, seq=frame.seq, code=P.NackCode.OUT_OF_RANGE,
                                    reason=f"outside [{lo:g}, {hi:g}]"))
                return
            self.params[m.id][1] = m.value
            self.send(ack)
            self.send(self._param_value(m.id))
        elif frame.name == "mode":
            if m.mode > 4:
                self.send(P.NackMsg(msg_id=m.ID, seq=frame.seq, code=P.NackCode.BAD_MODE,
                                    reason="no such mode"))
            elif m.mode != 0 and self.settling_refusals > 0:
                self.settling_refusals -= 1
                self.send(P.NackMsg(msg_id=m.ID, seq=frame.seq, code=P.NackCode.REFUSED,
                                    reason="attitude settling"))
            elif m.mode != 0 and self.tilted:
                self.send(P.NackMsg(msg_id=m.ID, seq=frame.seq, code=P.NackCode.REFUSED,
                                    reason="not upright"))
            elif m.mode == 3 and self.mode == 0:
                self.send(P.NackMsg(msg_id=m.ID, seq=frame.seq, code=P.NackCode.REFUSED,
                                    reason="balance first"))
            else:
                self.mode = m.mode
                # Like link.c: an accepted mode message also applies its controller.
                for row in self.params:
                    if row[0] == "controller":
                        row[1] = float(m.controller)
                self.send(ack)


def _corrupt_crc(frame: bytearray) -> bytes:
    raw = bytearray(P.cobs_decode(bytes(frame[:-1])))
    raw[-1] ^= 0x5A
    return bytes(raw)
