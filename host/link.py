"""The host's link to one robot (real OpenCR over USB, or the emulator's pty).

    from host.link import Robot
    with Robot.connect("/dev/ttyACM0") as robot:     # any pyserial URL: socket://, loop://, pty
        print(robot.info)                             # HelloReply: versions, mode, faults
        robot.set_mode("balance")                     # waits for ack; nack -> CommandRefused
        robot.send_setpoint(0.2, 0.0)                 # fire and forget (also a heartbeat)
        tel = robot.read_telemetry(timeout=0.5)       # dict or None
        for tel in robot.telemetry(duration=5.0): ...
        robot.param_set("k_alpha", 4.0)               # bounds checked here, then on the robot

A background thread reads the port and sorts frames: telemetry into a queue (bounded; an
overflow is counted, never silent), replies (ack/nack/param_value/hello_reply) to the
waiting call, log messages to ``robot.logs``. Every send is thread-safe.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

__all__ = ["Robot", "PortInfo", "ParamInfo", "LinkStats", "list_ports", "OPENCR_VID_PID"]

OPENCR_VID_PID = (0x0483, 0x5740)   # ROBOTIS OpenCR (STM32 CDC)
DEFAULT_BAUD = 115200               # USB CDC ignores it, but never 1200: that resets OpenCR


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
    value: float
    min: float
    max: float


@dataclass
class LinkStats:
    rx_frames: int = 0          # valid frames received
    seq_gaps: int = 0           # frames missing according to the robot's sequence numbers
    crc_errors: int = 0
    malformed: int = 0          # bad COBS, short, wrong length for its id, unknown id
    oversized: int = 0
    telemetry_overflow: int = 0  # telemetry frames dropped because nobody read the queue
    tx_frames: int = 0


def list_ports() -> list[PortInfo]:
    """Serial ports on this machine (serial.tools.list_ports), OpenCR boards marked."""
    raise NotImplementedError


class Robot:
    """One session with a robot. Create with :meth:`connect` (opens + handshakes)."""

    def __init__(self, ser: Any, *, name: str = "") -> None:
        """Wrap an already-open pyserial-like object (tests); prefer :meth:`connect`."""
        raise NotImplementedError

    @classmethod
    def connect(cls, port: str, timeout: float = 2.0, *, check_spec: bool = True) -> Robot:
        """Open ``port`` and handshake (hello -> hello_reply).

        Raises PortError (no such port / busy / permission: dialout hint), NoAnswerError
        ("is the firmware flashed?"), SpecMismatchError (names both versions and hashes).
        """
        raise NotImplementedError

    def close(self) -> None:
        """Stop the reader thread and close the port (idempotent)."""
        raise NotImplementedError

    def __enter__(self) -> Robot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- what the robot said at connect --------------------------------------------------
    @property
    def info(self) -> Any:
        """The hello_reply (protocol_version, spec_hash, robot_digest, firmware_version,
        control_rate_hz, param_count, mode, faults)."""
        raise NotImplementedError

    @property
    def stats(self) -> LinkStats:
        """Counters of this session (sequence gaps, CRC errors, ...)."""
        raise NotImplementedError

    # --- commands --------------------------------------------------------------------------
    def send_setpoint(self, v: float, w: float, knee_height: float = 0.0) -> None:
        """Teleop command: v m/s, w rad/s, knee_height m (offset). No reply is awaited."""
        raise NotImplementedError

    def send_heartbeat(self) -> None:
        """Keep the host timeout away while not sending setpoints."""
        raise NotImplementedError

    def send_traj_point(self, t_ms: int, x: float, y: float, theta: float, v: float,
                        w: float) -> None:
        """One reference point for mode ``track``, stamped in robot time (ms)."""
        raise NotImplementedError

    def set_mode(self, name: str, timeout: float = 1.0) -> None:
        """Request mode ``idle|balance|teleop|track|onboard``; waits for ack.

        Raises ValueError for an unknown name, CommandRefused on nack, NoAnswerError."""
        raise NotImplementedError

    # --- parameters --------------------------------------------------------------------
    def param_list(self, timeout: float = 2.0) -> list[ParamInfo]:
        """Every live parameter with value and bounds, in id order."""
        raise NotImplementedError

    def param_get(self, name: str, timeout: float = 1.0) -> ParamInfo:
        raise NotImplementedError

    def param_set(self, name: str, value: float, timeout: float = 1.0) -> ParamInfo:
        """Check bounds (ParamError), send, wait for ack + param_value; nack -> ParamError
        with the robot's reason (the value is then unchanged). Returns the new value."""
        raise NotImplementedError

    # --- telemetry ---------------------------------------------------------------------
    def read_telemetry(self, timeout: float | None = 0.5) -> dict[str, Any] | None:
        """Next telemetry frame as a dict (spec fields + ``seq``, ``host_time``), or None
        on timeout. Frames are delivered in order, none skipped."""
        raise NotImplementedError

    def telemetry(self, duration: float | None = None,
                  timeout: float = 1.0) -> Iterator[dict[str, Any]]:
        """Iterate telemetry frames for ``duration`` seconds (None: forever). Raises
        NoAnswerError if the robot falls silent for ``timeout`` seconds."""
        raise NotImplementedError
