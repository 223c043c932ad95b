"""The host's link to one robot (real OpenCR over USB, or the emulator's pty).

    from balbot.host.link import Robot
    with Robot.connect("/dev/ttyACM0") as robot:     # any pyserial URL: socket://, loop://, pty
        print(robot.info)                             # HelloReplyMsg: versions, mode, faults
        robot.set_mode("balance")                     # waits for ack; nack -> CommandRefused
        robot.send_setpoint(0.2, 0.0)                 # fire and forget (also a heartbeat)
        tel = robot.read_telemetry(timeout=0.5)       # dict or None
        for tel in robot.telemetry(duration=5.0): ...
        robot.param_set("k_alpha", 4.0)               # bounds checked here, then on the robot

A background thread reads the port and sorts frames: telemetry into a queue (bounded; an
overflow is counted in ``stats``, never silent), replies (ack/nack/param_value/hello_reply)
to the waiting call, log messages to ``robot.logs``. Every send is thread-safe.
"""

from __future__ import annotations

import difflib
import errno
import math
import os
import select
import socket
import ssl
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import serial
import serial.tools.list_ports
from balbot.common import protocol as P
from balbot.host.errors import BalbotError, NoAnswerError, ParamError, PortError, SpecMismatchError
from balbot.host.robot_clock import RobotClock
from balbot.host.serve_preamble import (
    AUTH_PREFIX,
    CONTROL_TAKEN,
    NOT_IN_CONTROL,
    TAKE_CONTROL_LINE,
)

__all__ = ["Robot", "PortInfo", "ParamInfo", "LinkStats", "CommandRefused", "ControlLost",
           "ControlRefused", "TAKE_CONTROL_ENV", "list_ports",
           "open_port", "default_port", "OPENCR_VID_PID", "DEFAULT_BAUD"]

OPENCR_VID_PID = (0x0483, 0x5740)   # ROBOTIS OpenCR (STM32 USB CDC)
DEFAULT_BAUD = 115200               # USB CDC ignores it, but never 1200: that resets OpenCR
TELEMETRY_QUEUE = 20000             # frames (~6 min at 50 Hz) before overflow is counted
_RETRY_S = 0.25                     # resend an unanswered request (hello too)

#: mode refusals (protocol.toml enum mode_refusal, the nack's reason text) that go away by
#: themselves within a second or two of robot time: set_mode asks again for this long.
TRANSIENT_REFUSALS = (P.ModeRefusal.ATTITUDE_SETTLING, P.ModeRefusal.NO_SENSOR_DATA_YET)
TRANSIENT_REFUSAL_WAIT_S = 3.0


PARAM_COMMIT_CONFIRM: int = P.PARAM_COMMIT_CONFIRM  # protocol.toml [constants]


#: Set to 1 (`balbot ... --take-control`): a `balbot serve` gives this client control.
TAKE_CONTROL_ENV = "BALBOT_TAKE_CONTROL"


class ControlLost(BalbotError):
    """Another client of the `balbot serve` took control (this one may only read now)."""


class ControlRefused(BalbotError):
    """The `balbot serve` refused a command: another client has control."""


class CommandRefused(BalbotError):
    """The robot answered a command with nack; ``code`` is the nack_code name."""

    def __init__(self, message: str, code: str = "", reason: str = "") -> None:
        super().__init__(message)
        self.code, self.reason = code, reason


@dataclass(frozen=True)
class PortInfo:
    device: str
    description: str
    vid: int | None
    pid: int | None
    serial_number: str | None
    is_opencr: bool


@dataclass(frozen=True)
class ParamInfo:
    id: int
    name: str
    value: float      # nan when only known from the host's robot description
    min: float
    max: float


@dataclass
class LinkStats:
    rx_bytes: int = 0
    rx_frames: int = 0          # valid frames received
    seq_gaps: int = 0           # frames missing according to the robot's sequence numbers
    crc_errors: int = 0
    malformed: int = 0          # bad COBS, short, wrong length for its id
    unknown_id: int = 0
    oversized: int = 0
    telemetry_overflow: int = 0  # telemetry dropped because nobody read the queue
    tx_frames: int = 0


def list_ports() -> list[PortInfo]:
    """Serial ports on this machine (serial.tools.list_ports), OpenCR boards marked."""
    out = []
    for p in sorted(serial.tools.list_ports.comports(), key=lambda p: p.device):
        out.append(PortInfo(p.device, p.description or "", p.vid, p.pid, p.serial_number,
                            (p.vid, p.pid) == OPENCR_VID_PID))
    return out


def default_port(port: str | None) -> str:
    """``port`` if given, else the one OpenCR board plugged in (PortError otherwise)."""
    if port:
        return port
    boards = [p.device for p in list_ports() if p.is_opencr]
    if len(boards) == 1:
        return boards[0]
    if not boards:
        raise PortError("no --port given and no OpenCR board (USB 0483:5740) found; "
                        "`balbot ports` lists the serial ports")
    raise PortError(f"no --port given and {len(boards)} OpenCR boards found "
                    f"({', '.join(boards)}): pick one with --port")


def open_port(port: str, baudrate: int = DEFAULT_BAUD, timeout: float = 0.05,
              token: str | None = None, take_control: bool | None = None) -> Any:
    """Open any pyserial URL, turning OS errors into PortError a person can act on.
    On ``socket://`` (a `balbot serve`), ``token`` (default: $BALBOT_TOKEN) is presented
    first (host/server.py: ``BALBOT-AUTH <token>``), then, with ``take_control`` (default:
    $BALBOT_TAKE_CONTROL = 1), ``BALBOT-TAKE-CONTROL``; a refusal is a PortError."""
    if baudrate == 1200:
        raise PortError("refusing to open at 1200 baud: that resets an OpenCR into its "
                        "bootloader")
    try:
        if port.startswith("tls://"):
            ser = _TlsSerial(port, baudrate=baudrate, timeout=timeout, write_timeout=2.0)
        else:
            ser = serial.serial_for_url(port, baudrate=baudrate, timeout=timeout,
                                        write_timeout=2.0, exclusive=True)
    except ValueError as exc:           # unknown URL scheme, bad settings
        raise PortError(f"cannot open {port}: {exc}") from None
    except serial.SerialException as exc:
        raise PortError(_port_error_text(port, exc)) from None
    token = token if token is not None else os.environ.get("BALBOT_TOKEN")
    if take_control is None:
        take_control = os.environ.get(TAKE_CONTROL_ENV, "") == "1"
    if port.startswith(("socket://", "tls://")):
        try:
            if token:
                _preamble(ser, port, AUTH_PREFIX + token.encode())
            if take_control:
                _preamble(ser, port, TAKE_CONTROL_LINE)
        except BaseException:
            ser.close()
            raise
    return ser


def _preamble(ser: Any, port: str, line: bytes, timeout: float = 30.0) -> None:
    """One line of the link server's preamble out, ``OK`` or ``REFUSED <why>`` back (the
    server delays its answer after wrong tokens: ``timeout`` only guards a hang)."""
    try:
        ser.write(line + b"\n")
        answer = b""
        deadline = time.monotonic() + timeout
        while b"\n" not in answer and time.monotonic() < deadline and len(answer) < 512:
            answer += ser.read(1)
    except (serial.SerialException, OSError) as exc:
        raise PortError(f"{port}: the link server closed the connection ({exc})") from None
    text = answer.split(b"\n", 1)[0].decode(errors="replace").strip()
    if text != "OK":
        raise PortError(f"{port}: the link server refused this client: "
                        f"{text.removeprefix('REFUSED ') or 'no answer to the preamble'}")


def _port_error_text(port: str, exc: serial.SerialException) -> str:
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code in (errno.ENOENT, errno.ENODEV, errno.ENXIO) or "No such file" in text:
        return (f"no such port {port}: is the robot plugged in? `balbot ports` lists the "
                "serial ports")
    if code in (errno.EACCES, errno.EPERM) or "Permission denied" in text:
        return (f"permission denied on {port}: add yourself to the dialout group "
                "(sudo usermod -aG dialout $USER), then log out and in again")
    if code in (errno.EBUSY, errno.EAGAIN) or "exclusively lock" in text:
        return (f"{port} is busy: another program has it open (another balbot, the "
                "Arduino serial monitor, ModemManager?)")
    return f"cannot open {port}: {text}"


class Robot:
    """One session with a robot. Create with :meth:`connect` (opens + handshakes)."""

    def __init__(self, ser: Any, *, name: str = "") -> None:
        """Wrap an already-open pyserial-like object (tests); prefer :meth:`connect`."""
        self._ser = ser
        self.name = name or str(getattr(ser, "port", "") or "robot")
        self._decoder = P.Decoder()
        self._stats = LinkStats()
        self._tx_lock = threading.Lock()
        self._cond = threading.Condition()
        self._seq = 0
        self._last_rx_seq: int | None = None
        self._replies: deque[P.Frame] = deque(maxlen=512)
        self._telemetry: deque[dict[str, Any]] = deque()
        self.logs: deque[tuple[float, str, str]] = deque(maxlen=1000)
        self.on_log: Callable[[str, str], None] | None = None
        #: Called (reader thread, outside the lock) with a copy of every telemetry dict as
        #: it arrives: recordings take every frame whatever the command reads. Set it with
        #: tap_telemetry.
        self.on_telemetry: Callable[[dict[str, Any]], None] | None = None
        self._rx_head = b""         # the first bytes, to tell a link server's refusal
        #: Why this client may no longer command (a `balbot serve` gave control to another
        #: client); "" while it may.
        self.control_lost = ""
        self._info: Any = None
        self._params: dict[str, ParamInfo] = {}
        self._reader_error: BaseException | None = None
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._read_loop, name=f"balbot-rx {self.name}",
                                        daemon=True)
        self._thread.start()

    @classmethod
    def connect(cls, port: str, timeout: float = 2.0, *, check_spec: bool = True,
                baudrate: int = DEFAULT_BAUD, token: str | None = None,
                take_control: bool | None = None) -> Robot:
        """Open ``port`` and handshake (hello -> hello_reply).

        Raises PortError (no such port / busy / permission: dialout hint), NoAnswerError
        ("is the firmware flashed?"), SpecMismatchError (names both versions and hashes).
        With ``check_spec=False`` a mismatching robot is accepted (``info`` still tells).
        """
        robot = cls(open_port(port, baudrate, token=token, take_control=take_control),
                    name=port)
        try:
            robot.handshake(timeout, check_spec=check_spec)
        except BaseException:
            robot.close()
            raise
        return robot

    def close(self) -> None:
        """Stop the reader thread and close the port (idempotent)."""
        if self._closed.is_set():
            return
        self._closed.set()
        self._thread.join(timeout=1.0)
        try:
            self._ser.close()
        except Exception:  # noqa: BLE001 - closing a vanished port must not mask the cause
            pass

    def __enter__(self) -> Robot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- what the robot said at connect --------------------------------------------------
    @property
    def info(self) -> Any:
        """The hello_reply (protocol_version, spec_hash, robot_digest, firmware_version,
        control_rate_hz, param_count, mode, faults)."""
        return self._info

    @property
    def stats(self) -> LinkStats:
        """Counters of this session (sequence gaps, CRC errors, ...), a snapshot."""
        with self._cond:
            s = self._decoder.stats
            self._stats.crc_errors, self._stats.malformed = s.crc_errors, s.malformed
            self._stats.unknown_id, self._stats.oversized = s.unknown_id, s.oversized
            return LinkStats(**vars(self._stats))

    def handshake(self, timeout: float = 2.0, *, check_spec: bool = True) -> Any:
        """hello -> hello_reply (resent every 0.25 s until ``timeout``); returns the reply."""
        self._write(b"\x00")    # a bare delimiter flushes whatever half frame the robot holds
        deadline = time.monotonic() + timeout
        hello = P.HelloMsg(protocol_version=P.PROTOCOL_VERSION, spec_hash=P.SPEC_HASH)
        self._discard(lambda f: f.name == "hello_reply")
        reply = None
        while reply is None and time.monotonic() < deadline:
            self._send(hello)
            wait = min(_RETRY_S, max(0.0, deadline - time.monotonic()))
            reply = self._wait_reply(lambda f: f.name == "hello_reply", wait)
        if reply is None:
            raise self._no_answer(timeout)
        info = reply.msg
        self._info = info
        if check_spec and (info.protocol_version != P.PROTOCOL_VERSION
                           or info.spec_hash != P.SPEC_HASH):
            raise SpecMismatchError(
                f"{self.name}: the robot runs protocol v{info.protocol_version} spec "
                f"0x{info.spec_hash:08x}, this host v{P.PROTOCOL_VERSION} spec "
                f"0x{P.SPEC_HASH:08x}: flash firmware built from this checkout (balbot flash) "
                "or use the host that matches the robot")
        return info

    def _no_answer(self, timeout: float) -> BalbotError:
        self._check_refused()
        self._check_reader()
        stats = self._decoder.stats
        hello_reply_id = P.BY_NAME["hello_reply"].ID
        if stats.rejected_ids.get(hello_reply_id):
            return SpecMismatchError(
                f"{self.name}: the robot answered with a hello_reply this host cannot decode "
                f"(CRC/length differ): it runs a different protocol spec; this host is "
                f"v{P.PROTOCOL_VERSION} spec 0x{P.SPEC_HASH:08x}. Flash firmware built from "
                "this checkout (balbot flash)")
        if self._stats.rx_bytes:
            return NoAnswerError(
                f"{self.name} sent {self._stats.rx_bytes} bytes but no balbot hello_reply "
                f"within {timeout:g} s ({stats.dropped} bad frames): is this the robot, and "
                "is the balbot firmware flashed?")
        return NoAnswerError(
            f"no answer from {self.name} within {timeout:g} s: is the balbot firmware "
            "flashed (balbot flash) and the board powered?")

    # --- commands --------------------------------------------------------------------------
    def send_setpoint(self, v: float, w: float, knee_height: float = 0.0) -> int:
        """Teleop command: v m/s, w rad/s, knee_height m (offset). Returns the frame's seq;
        no reply is awaited (the robot clamps to max_speed / max_yaw_rate)."""
        return self._send(P.SetpointMsg(v=float(v), w=float(w), knee_height=float(knee_height)))

    def send_heartbeat(self) -> int:
        """Keep the host timeout away while not sending setpoints."""
        ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
        return self._send(P.HeartbeatMsg(host_time_ms=ms))

    def send_traj_point(self, t_ms: int, x: float, y: float, theta: float, v: float,
                        w: float) -> int:
        """One reference point for mode ``track``, stamped in robot time (ms)."""
        return self._send(P.TrajPointMsg(t_ms=int(t_ms) & 0xFFFFFFFF, x=float(x), y=float(y),
                                         theta=float(theta), v=float(v), w=float(w)))

    def set_mode(self, name: str, controller: str | None = None, timeout: float = 1.0) -> None:
        """Request mode ``idle|balance|teleop|track|onboard`` (controller ``smc|lqr``;
        None: the one the robot has, read first, since the mode message always carries a
        controller and the robot applies it); waits for ack. Raises ValueError for an
        unknown name, CommandRefused on nack, NoAnswerError when the robot does not answer."""
        mode = _enum_value("mode", name)
        ctrl = (self.current_controller(timeout) if controller is None
                else _enum_value("controller", controller))
        # Right after boot (or a re-arm) the robot refuses to arm until its attitude estimate
        # has settled (att_settle_s of robot time): a transient refusal, asked again.
        deadline = time.monotonic() + timeout + TRANSIENT_REFUSAL_WAIT_S
        while True:
            try:
                self._command(P.ModeMsg(mode=mode, controller=ctrl), timeout, f"mode {name}")
                return
            except CommandRefused as exc:
                why = P.enum_by_text("mode_refusal", exc.reason)
                if why not in TRANSIENT_REFUSALS or time.monotonic() >= deadline:
                    raise
            time.sleep(0.05)

    def current_controller(self, timeout: float = 1.0) -> int:
        """The robot's live ``controller`` parameter (its enum value)."""
        return int(self.param_get("controller", timeout=timeout).value)

    # --- parameters --------------------------------------------------------------------
    def param_list(self, timeout: float = 2.0) -> list[ParamInfo]:
        """Every live parameter with value and bounds, in id order (also cached for the
        bound checks of :meth:`param_set`)."""
        self._send(P.ParamListMsg(start=0))
        got: dict[int, ParamInfo] = {}
        count: int | None = None
        deadline = time.monotonic() + timeout
        while count is None or len(got) < count:
            left = deadline - time.monotonic()
            frame = self._wait_reply(lambda f: f.name == "param_value", left) if left > 0 else None
            if frame is None:
                break
            pv = frame.msg
            count = pv.count
            got[pv.id] = _param_info(pv)
        if count is None:
            raise NoAnswerError(f"{self.name}: no answer to param_list within {timeout:g} s")
        for pid in range(count):         # paced replies may still be lost: ask one by one
            if pid not in got:
                got[pid] = self._param_get_id(pid, timeout / 2)
        params = [got[i] for i in range(count)]
        self._params = {p.name: p for p in params}
        return params

    def param_get(self, name: str, timeout: float = 1.0) -> ParamInfo:
        """Current value and bounds of one parameter."""
        return self._param_get_id(self._lookup(name).id, timeout)

    def param_set(self, name: str, value: float, timeout: float = 1.0) -> ParamInfo:
        """Check bounds (ParamError), send, wait for ack (nack -> ParamError with the
        robot's reason; the value is then unchanged) and return the value now live."""
        p = self._lookup(name)
        value = float(value)
        if not math.isfinite(value):
            raise ParamError(f"{name} = {value}: not a finite number")
        if not p.min <= value <= p.max:
            raise ParamError(f"{name} = {value:g} is outside its bounds [{p.min:g}, {p.max:g}]")
        def is_value(f: P.Frame) -> bool:
            return f.name == "param_value" and f.msg.id == p.id

        self._discard(is_value)            # an older param_value must not pass for the new one
        try:
            self._command(P.ParamSetMsg(id=p.id, value=value), timeout, f"param_set {name}")
        except CommandRefused as exc:
            raise ParamError(f"the robot refused {name} = {value:g}: {exc.code}: {exc.reason} "
                             "(value unchanged)") from None
        # The robot follows its ack with the param_value, unless its reply budget for that
        # control period was spent: then ask.
        frame = self._wait_reply(is_value, min(timeout, 0.2))
        if frame is None:
            return self._param_get_id(p.id, timeout)
        info = _param_info(frame.msg)
        self._params[info.name] = info
        return info

    # --- persistent parameters (the robot's EEPROM) ---------------------------------------
    def param_store(self, timeout: float = 1.0) -> Any:
        """The robot's ``param_store`` message: where the live table came from (source:
        defaults|stored), what its EEPROM holds (state), modified since."""
        self._discard(lambda f: f.name == "param_store")
        frame = self._request(P.ParamStoreGetMsg(reserved=0),
                              lambda f, _seqs: f.name == "param_store", timeout)
        if frame is None:
            raise NoAnswerError(f"{self.name}: no answer to param_store_get within "
                                f"{timeout:g} s")
        return frame.msg

    def param_commit(self, timeout: float = 2.0) -> Any:
        """Write the live table to the robot's EEPROM (mode idle only: CommandRefused
        otherwise); returns the param_store after it."""
        self._command(P.ParamCommitMsg(confirm=PARAM_COMMIT_CONFIRM), timeout, "param commit")
        return self.param_store(timeout)

    def param_reset(self, commit: bool = False, timeout: float = 2.0) -> Any:
        """Every parameter back to its generated default (and stored, with ``commit``)."""
        self._command(P.ParamResetMsg(commit=1 if commit else 0), timeout, "param reset")
        self._params.clear()
        return self.param_store(timeout)

    def _param_get_id(self, pid: int, timeout: float) -> ParamInfo:
        self._discard(lambda f: f.name == "param_value" and f.msg.id == pid)
        frame = self._request(
            P.ParamGetMsg(id=pid),
            lambda f, seqs: (f.name == "param_value" and f.msg.id == pid)
            or (f.name == "nack" and f.msg.msg_id == P.ParamGetMsg.ID and f.msg.seq in seqs),
            timeout)
        if frame is None:
            raise NoAnswerError(f"{self.name}: no answer to param_get {pid} within "
                                f"{timeout:g} s")
        if frame.name == "nack":
            raise ParamError(f"the robot refused param_get {pid}: "
                             f"{P.enum_name('nack_code', frame.msg.code)}: {frame.msg.reason}")
        info = _param_info(frame.msg)
        self._params[info.name] = info
        return info

    def _lookup(self, name: str) -> ParamInfo:
        """The robot's own table when listed, else the host's robot description (ids are
        the index in robot.tunables(), the same table the firmware is generated from)."""
        if name in self._params:
            return self._params[name]
        from balbot.codegen import robot as robot_description
        tunables = robot_description.load().tunables()
        for pid, t in enumerate(tunables):
            if t.name == name:
                lo = -math.inf if t.min is None else t.min
                hi = math.inf if t.max is None else t.max
                return ParamInfo(pid, name, math.nan, lo, hi)
        names = list(self._params) or [t.name for t in tunables]
        close = difflib.get_close_matches(name, names, n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else f"; known: {', '.join(names)}"
        raise ParamError(f"unknown parameter {name!r}{hint}")

    # --- telemetry ---------------------------------------------------------------------
    def read_telemetry(self, timeout: float | None = 0.5, *,
                       latest: bool = False) -> dict[str, Any] | None:
        """Next telemetry frame as a dict (spec fields + ``seq``; ``host_time``, the host's
        monotonic receive time in s; ``lost_before``, frames of any kind missing by sequence
        number just before this one), or None on timeout. In order, none skipped;
        with ``latest=True`` the newest frame, older queued ones discarded (for a display
        or a teleop loop that only needs the current state)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while not self._telemetry:
                self._check_reader()
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return None
                self._cond.wait(left)
            if latest:
                tel = self._telemetry[-1]
                self._telemetry.clear()
                return tel
            return self._telemetry.popleft()

    def telemetry(self, duration: float | None = None,
                  timeout: float = 1.0) -> Iterator[dict[str, Any]]:
        """Iterate telemetry frames for ``duration`` seconds of robot time (its ``t_ms``,
        from the first frame; None: forever). Raises NoAnswerError if the robot falls
        silent for ``timeout`` (wall) seconds."""
        clock, t0 = RobotClock(), None
        while True:
            tel = self.read_telemetry(timeout)
            if tel is None:
                raise NoAnswerError(f"{self.name}: no telemetry for {timeout:g} s")
            now = clock.update(tel["t_ms"])
            t0 = now if t0 is None else t0
            if duration is not None and now - t0 >= 1000 * duration:
                return
            yield tel

    def tap_telemetry(self, fn: Callable[[dict[str, Any]], None] | None
                      ) -> list[dict[str, Any]]:
        """Set :attr:`on_telemetry` and return copies of the frames queued but not yet
        read: together every frame exactly once, from the first received (recordings)."""
        with self._cond:
            self.on_telemetry = fn
            return [dict(t) for t in self._telemetry]

    # --- internals -------------------------------------------------------------------------
    def _send(self, msg: Any) -> int:
        if self.control_lost and msg.NAME in ("setpoint", "traj_point"):
            raise ControlLost(f"{self.name}: {self.control_lost}")
        with self._tx_lock:
            seq = self._seq
            self._seq = (seq + 1) & 0xFF
            self._write(P.encode(msg, seq))
            self._stats.tx_frames += 1
        return seq

    def _write(self, data: bytes) -> None:
        if self._closed.is_set():
            raise PortError(f"{self.name}: the link is closed")
        try:
            self._ser.write(data)
        except (serial.SerialException, OSError) as exc:
            raise PortError(f"{self.name}: write failed ({exc}); was the robot unplugged?") \
                from None

    def _request(self, msg: Any, match: Callable[[P.Frame, set[int]], bool],
                 timeout: float) -> P.Frame | None:
        """Send ``msg`` and wait for a reply ``match(frame, seqs_sent)``, resending every
        0.25 s: the robot drops replies beyond its per-period budget (and a frame can be
        lost on the wire), and every request here is idempotent."""
        deadline = time.monotonic() + timeout
        seqs: set[int] = set()
        while True:
            seqs.add(self._send(msg))
            left = deadline - time.monotonic()
            frame = self._wait_reply(lambda f: match(f, seqs), min(_RETRY_S, max(left, 0.0)))
            if frame is not None or time.monotonic() >= deadline:
                return frame

    def _command(self, msg: Any, timeout: float, what: str) -> None:
        """A command answered by ack/nack (CommandRefused, NoAnswerError)."""
        self._discard(lambda f: f.name in ("ack", "nack") and f.msg.msg_id == msg.ID)
        frame = self._request(
            msg, lambda f, seqs: f.name in ("ack", "nack") and f.msg.msg_id == msg.ID
            and f.msg.seq in seqs, timeout)
        if frame is None:
            if self.control_lost:
                raise ControlLost(f"{self.name}: {self.control_lost}")
            raise NoAnswerError(f"{self.name}: no ack for {what} within {timeout:g} s")
        if frame.name == "nack" and frame.msg.reason == NOT_IN_CONTROL:
            raise (ControlLost(f"{self.name}: {self.control_lost}") if self.control_lost else
                   ControlRefused(f"{what} refused by the link server {self.name}: another "
                                  "client has control of the robot; --take-control takes it "
                                  "(the other client is told and stops)"))
        if frame.name == "nack":
            code = P.enum_name("nack_code", frame.msg.code)
            raise CommandRefused(f"the robot refused {what}: {code}: {frame.msg.reason}",
                                 code, frame.msg.reason)

    def _wait_reply(self, match: Callable[[P.Frame], bool], timeout: float) -> P.Frame | None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for frame in self._replies:
                    if match(frame):
                        self._replies.remove(frame)
                        return frame
                self._check_reader()
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

    def _discard(self, match: Callable[[P.Frame], bool]) -> None:
        """Drop queued replies a new request would otherwise mistake for its answer."""
        with self._cond:
            for frame in [f for f in self._replies if match(f)]:
                self._replies.remove(frame)

    def _check_refused(self) -> None:
        if self._rx_head.startswith(b"REFUSED "):
            why = self._rx_head[8:].split(b"\n", 1)[0].decode(errors="replace")
            raise PortError(f"{self.name}: the link server refused this client: {why}")

    def _check_reader(self) -> None:
        if self._reader_error is not None:
            self._check_refused()
            raise PortError(f"{self.name}: lost the port ({self._reader_error}); was the "
                            "robot unplugged?")

    def _read_loop(self) -> None:
        # pyserial's socket:// says in_waiting 0 or 1, so read(in_waiting) would take a
        # `balbot serve` stream one byte per call (a frame costs ~100 wakeups; a loaded
        # machine then delivers acks seconds late): read what the socket has at once.
        sock = getattr(self._ser, "_socket", None) if str(self.name).startswith(
            ("socket://", "tls://")) else None
        while not self._closed.is_set():
            try:
                if sock is not None:
                    data = _socket_read(sock)
                else:
                    data = self._ser.read(max(1, getattr(self._ser, "in_waiting", 0) or 0))
            except Exception as exc:  # noqa: BLE001 - any failure ends the session visibly
                if not self._closed.is_set():
                    with self._cond:
                        self._reader_error = exc
                        self._cond.notify_all()
                return
            if data:
                self._on_bytes(data)

    def _on_bytes(self, data: bytes) -> None:
        now = time.monotonic()
        logs: list[tuple[str, str]] = []
        tap: list[dict[str, Any]] = []
        on_telemetry = None
        if len(self._rx_head) < 128:
            self._rx_head += data[:128 - len(self._rx_head)]
        with self._cond:
            self._stats.rx_bytes += len(data)
            for frame in self._decoder.feed(data):
                self._stats.rx_frames += 1
                last = self._last_rx_seq
                lost = 0 if last is None else (frame.seq - last - 1) & 0xFF
                self._stats.seq_gaps += lost
                self._last_rx_seq = frame.seq
                if frame.name == "telemetry":
                    if len(self._telemetry) >= TELEMETRY_QUEUE:
                        # The oldest queued frame goes; the one delivered after it counts
                        # it (and what was lost before it) as missing, so a recording
                        # shows the hole.
                        dropped = self._telemetry.popleft()
                        self._stats.telemetry_overflow += 1
                        carry = dropped["lost_before"] + 1
                        if self._telemetry:
                            self._telemetry[0]["lost_before"] += carry
                        else:
                            lost += carry
                    tel = P.to_dict(frame.msg)
                    tel["seq"], tel["host_time"], tel["lost_before"] = frame.seq, now, lost
                    self._telemetry.append(tel)
                    if self.on_telemetry is not None:   # under the lock: see tap_telemetry
                        on_telemetry = self.on_telemetry
                        tap.append(dict(tel))
                elif frame.name == "log":
                    level = P.enum_name("log_level", frame.msg.level)
                    if frame.msg.text == CONTROL_TAKEN:
                        self.control_lost = "control taken by another client"
                    self.logs.append((now, level, frame.msg.text))
                    logs.append((level, frame.msg.text))
                else:
                    self._replies.append(frame)
            self._cond.notify_all()
        if on_telemetry:            # outside the lock, like on_log
            for tel in tap:
                on_telemetry(tel)
        if self.on_log:             # outside the lock: the callback may use the robot
            for level, text in logs:
                self.on_log(level, text)


def _socket_read(sock: Any, timeout: float = 0.05, n: int = 65536) -> bytes:
    """What a connected socket has (waiting up to ``timeout``); a closed one raises."""
    pending = getattr(sock, "pending", lambda: 0)   # TLS: decrypted bytes wake no select
    if not pending():
        ready, _, _ = select.select([sock], [], [], timeout)
        if not ready:
            return b""
    try:
        data = sock.recv(n)
    except (BlockingIOError, ssl.SSLWantReadError, ssl.SSLWantWriteError):
        return b""                                   # a TLS record not yet whole
    if not data:
        raise serial.SerialException("read failed: socket disconnected")
    return data


class _TlsSerial(serial.SerialBase):
    """``tls://HOST:PORT``: a `balbot serve --tls-cert` (pyserial's socket:// over TLS).
    The server's certificate is checked against ``BALBOT_TLS_CA`` (a PEM file, e.g. the
    server's own self-signed certificate; default: the system's CAs) and HOST."""

    def open(self) -> None:
        from urllib.parse import urlsplit

        parts = urlsplit(self.portstr)
        if not parts.hostname or parts.port is None:
            raise serial.SerialException(f"expected tls://HOST:PORT, not {self.portstr}")
        try:
            ctx = ssl.create_default_context(cafile=os.environ.get("BALBOT_TLS_CA") or None)
            raw = socket.create_connection((parts.hostname, parts.port), timeout=5.0)
            try:
                self._socket = ctx.wrap_socket(raw, server_hostname=parts.hostname)
            except BaseException:
                raw.close()
                raise
        except (OSError, ValueError) as exc:
            raise serial.SerialException(f"could not open port {self.portstr}: "
                                         f"{exc}") from None
        self._socket.setblocking(False)
        self.is_open = True

    def _reconfigure_port(self, *args: Any) -> None:
        pass

    def close(self) -> None:
        if self.is_open:
            try:
                self._socket.close()
            except OSError:
                pass
            self.is_open = False

    @property
    def in_waiting(self) -> int:
        return self._socket.pending() or len(select.select([self._socket], [], [], 0)[0])

    def read(self, size: int = 1) -> bytes:
        out = b""
        deadline = time.monotonic() + (self.timeout or 0.0)
        while len(out) < size:
            chunk = _socket_read(self._socket, max(0.0, deadline - time.monotonic()),
                                 size - len(out))
            out += chunk
            if not chunk and time.monotonic() >= deadline:
                break
        return out

    def write(self, data: bytes) -> int:
        view = memoryview(bytes(data))
        deadline = time.monotonic() + (self.write_timeout or 2.0)
        while view:
            try:
                view = view[self._socket.send(view):]
            except (BlockingIOError, ssl.SSLWantReadError, ssl.SSLWantWriteError):
                if time.monotonic() > deadline:
                    raise serial.SerialTimeoutException("write timeout") from None
                select.select([], [self._socket], [], 0.05)
            except OSError as exc:
                raise serial.SerialException(f"write failed: {exc}") from None
        return len(data)


def _enum_value(enum: str, name: str) -> int:
    for v in P.SPEC.enums[enum].values:
        if v.name == name:
            return v.value
    known = ", ".join(v.name for v in P.SPEC.enums[enum].values)
    raise ValueError(f"unknown {enum} {name!r}; one of: {known}")


def _param_info(pv: Any) -> ParamInfo:
    return ParamInfo(pv.id, pv.name, pv.value, pv.min, pv.max)
