"""Set up the robot's Dynamixel servos through a USB adapter (U2D2) or the OpenCR's
USB-to-Dynamixel bridge, with dynamixel-sdk (Protocol 2.0).

    with DxlPort("/dev/ttyUSB0", 57_600) as dxl:
        found = scan(dxl, [57_600, 1_000_000])
        print(info(dxl, 1))
        set_id(dxl, 1, 3)
        set_baud(dxl, 3, 1_000_000)          # the port follows: dxl.baud == 1_000_000
    setup("/dev/ttyUSB0", robot)             # IDs, modes, Return Delay Time, baud from robot.toml

Only the classic SDK API is used (PortHandler / PacketHandler): its 4.x "easy" API raises on
a status packet with the ALERT bit set, which is exactly the servo we need to diagnose.
A port is never opened at 1200 bit/s: on an OpenCR that baud is the reset-to-bootloader
signal.
"""

from __future__ import annotations

import errno
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import serial
from balbot.common.xm430 import BAUD_RATES as XM430_BAUD_RATES
from balbot.common.xm430 import Addr
from balbot.host.errors import BalbotError, NoAnswerError, PortError
from dynamixel_sdk import COMM_SUCCESS, INST_PING, PacketHandler, PortHandler

__all__ = [
    "DxlPort", "Found", "ServoInfo", "SetupResult", "ServoError", "BaudError", "ROLES",
    "COMMON_BAUDS", "SERVO_BAUDS", "scan", "info", "set_id", "set_baud", "setup",
    "parse_baud", "parse_ids",
]

# Control table (XM430-W350, Protocol 2.0): codegen/xm430.toml, rendered into common/xm430.py.
ADDR_MODEL_NUMBER = Addr.MODEL_NUMBER
ADDR_FIRMWARE_VERSION = Addr.FIRMWARE_VERSION
ADDR_ID = Addr.ID
ADDR_BAUD_RATE = Addr.BAUD_RATE
ADDR_RETURN_DELAY_TIME = Addr.RETURN_DELAY_TIME
ADDR_OPERATING_MODE = Addr.OPERATING_MODE
ADDR_TORQUE_ENABLE = Addr.TORQUE_ENABLE
ADDR_HARDWARE_ERROR_STATUS = Addr.HARDWARE_ERROR_STATUS
ADDR_PRESENT_INPUT_VOLTAGE = Addr.PRESENT_INPUT_VOLTAGE
ADDR_PRESENT_TEMPERATURE = Addr.PRESENT_TEMPERATURE

#: Baud Rate (8) value -> bit/s. 4.5 Mbit/s exists on the servo but not in dynamixel-sdk.
SERVO_BAUDS = dict(XM430_BAUD_RATES)
SDK_BAUDS = frozenset({9600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000})
#: Scan order: balbot's baud, the factory default, the rest; 9600 (slow) only when asked.
COMMON_BAUDS = (1_000_000, 57_600, 115_200, 2_000_000, 3_000_000, 4_000_000)
BOOTLOADER_BAUD = 1200
MODES = {0: "current", 1: "velocity", 3: "position", 4: "extended position",
         5: "current-based position", 16: "pwm"}
MODELS = {1020: "XM430-W350", 1030: "XM430-W210", 1060: "XL430-W250", 1200: "XL330-M288"}
HARDWARE_ERRORS = {0x01: "input voltage", 0x04: "overheating", 0x08: "motor encoder",
                   0x10: "electrical shock", 0x20: "overload"}
_STATUS_ERRORS = {1: "result fail", 2: "instruction error", 3: "CRC error",
                  4: "data range error (value not allowed)", 5: "data length error",
                  6: "data limit error (value beyond a limit)",
                  7: "access error (read-only, or EEPROM while torque is on)"}
ALERT = 0x80

#: Role -> (robot.toml name of its ID, operating mode).
ROLES = {"wheel_left": ("wheel_id_left", 1), "wheel_right": ("wheel_id_right", 1),
         "knee_left": ("knee_id_left", 3), "knee_right": ("knee_id_right", 3)}


class ServoError(BalbotError, RuntimeError):
    """A servo refused an instruction, or is not in the state asked for."""


class BaudError(BalbotError, ValueError):
    """A baud rate the servos (or the SDK) cannot use, or one that is dangerous."""


def check_baud(baud: int, *, servo: bool = True) -> int:
    """The baud if a port may be opened at it; 1200 is refused (OpenCR bootloader reset)."""
    if baud == BOOTLOADER_BAUD:
        raise BaudError("refusing 1200 bit/s: opening an OpenCR at 1200 baud resets it into "
                        "its bootloader")
    if servo and baud not in SERVO_BAUDS.values():
        raise BaudError(f"{baud} bit/s is not a Dynamixel baud rate; choose one of "
                        f"{', '.join(str(b) for b in sorted(SERVO_BAUDS.values()))}")
    if baud not in SDK_BAUDS:
        raise BaudError(f"dynamixel-sdk cannot open a port at {baud} bit/s; choose one of "
                        f"{', '.join(str(b) for b in sorted(SDK_BAUDS))}")
    return baud


def parse_baud(text: str) -> int:
    """'57600', '1M', '1000000', '2m' -> bit/s (checked with :func:`check_baud`)."""
    t = text.strip().lower()
    try:
        baud = int(float(t[:-1]) * 1_000_000) if t.endswith("m") else \
            int(float(t[:-1]) * 1000) if t.endswith("k") else int(t)
    except ValueError:
        raise BaudError(f"{text!r} is not a baud rate (say 57600 or 1M)") from None
    return check_baud(baud)


def parse_ids(text: str) -> list[int]:
    """'1-4,7' -> [1, 2, 3, 4, 7]; IDs 0..252."""
    ids: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.partition("-")
            ids.extend(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        raise ServoError(f"{text!r} is not an ID list (say 1-4,7)") from None
    bad = [i for i in ids if not 0 <= i <= 252]
    if bad:
        raise ServoError(f"Dynamixel IDs are 0..252, got {bad[0]}")
    return ids


def set_latency_timer(ms: int) -> None:
    """dynamixel-sdk waits 2 x LATENCY_TIMER + 2 ms (wall clock) for a status packet, with
    LATENCY_TIMER 16 for a USB adapter's default; a slower adapter (or a loaded emulator)
    needs more. The SDK reads its module global for every port it opens."""
    import dynamixel_sdk.port_handler as ph

    if not 1 <= ms <= 1000:
        raise BaudError(f"latency timer {ms} ms: 1 to 1000")
    ph.LATENCY_TIMER = int(ms)


class _PortHandler(PortHandler):
    """PortHandler that locks the port (pyserial ``exclusive``), so a second program
    on the same port is reported as busy instead of garbling both sessions."""

    def setupPort(self, cflag_baud: int) -> bool:  # noqa: N802, ARG002 (SDK's name)
        if self.is_open:
            self.closePort()
        self.ser = serial.Serial(port=self.port_name, baudrate=self.baudrate,
                                 bytesize=serial.EIGHTBITS, timeout=0, exclusive=True)
        self.is_open = True
        self.ser.reset_input_buffer()
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        return True


def _port_error(port: str, exc: Exception) -> PortError:
    code = getattr(exc, "errno", None)
    if code == errno.ENOENT:
        return PortError(f"no such port {port} (is the board plugged in? `balbot ports` "
                         "lists the ports)")
    if code in (errno.EACCES, errno.EPERM):
        return PortError(f"permission denied on {port}: add yourself to the dialout group "
                         "(sudo usermod -aG dialout $USER) and log in again")
    if code in (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK):
        return PortError(f"port {port} is busy: another program (a serial monitor, a running "
                         "balbot?) has it open")
    return PortError(f"cannot open {port}: {exc}")


class DxlPort:
    """One open Dynamixel port at one baud; reads and writes with clear errors."""

    def __init__(self, port: str, baud: int) -> None:
        self.port_name = port
        self._port = _PortHandler(port)
        self._pk = PacketHandler(2.0)
        self._baud = 0
        self.set_baud(baud)

    @property
    def baud(self) -> int:
        return self._baud

    def set_baud(self, baud: int) -> None:
        check_baud(baud, servo=False)
        try:
            ok = self._port.setBaudRate(baud)
        except (serial.SerialException, OSError) as exc:
            raise _port_error(self.port_name, exc) from exc
        if not ok:
            raise BaudError(f"cannot set {self.port_name} to {baud} bit/s")
        self._baud = baud

    def close(self) -> None:
        if self._port.is_open:
            self._port.closePort()

    def __enter__(self) -> DxlPort:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def ping(self, dxl_id: int) -> tuple[int, int] | None:
        """(model, firmware) of the servo with this ID, or None if nothing answered.

        The SDK's ping() drops the firmware byte of the status packet, so the packet is
        sent here with its txRxPacket (one timeout, not two, for an absent ID)."""
        tx = [0] * 10
        tx[4], tx[5], tx[7] = dxl_id, 3, INST_PING        # ID, LENGTH_L (3), INSTRUCTION
        rx, result, _ = self._pk.txRxPacket(self._port, tx)
        if result != COMM_SUCCESS or rx is None or len(rx) < 14:
            return None
        return rx[9] | rx[10] << 8, rx[11]                # PARAMETER0+1..+3

    def broadcast_ping(self) -> dict[int, tuple[int, int]]:
        """ID -> (model, firmware) of every servo that answered at this baud."""
        found, result = self._pk.broadcastPing(self._port)
        if result != COMM_SUCCESS:
            return {}
        return {i: (m, fw) for i, (m, fw) in found.items()}

    def read(self, dxl_id: int, addr: int, length: int) -> bytes:
        data, result, error = self._pk.readTxRx(self._port, dxl_id, addr, length)
        self._check(dxl_id, result, error, f"read {length} bytes at address {addr}")
        return bytes(data)

    def read_int(self, dxl_id: int, addr: int, length: int, signed: bool = False) -> int:
        return int.from_bytes(self.read(dxl_id, addr, length), "little", signed=signed)

    def write(self, dxl_id: int, addr: int, length: int, value: int) -> None:
        data = list(int(value).to_bytes(length, "little", signed=value < 0))
        result, error = self._pk.writeTxRx(self._port, dxl_id, addr, length, data)
        self._check(dxl_id, result, error, f"write {value} at address {addr}")

    def reboot(self, dxl_id: int) -> None:
        """A Reboot instruction (Protocol 2.0, 0x08): the servo answers, then restarts (RAM
        items back at their defaults, a latched Hardware Error Status cleared)."""
        result, error = self._pk.reboot(self._port, dxl_id)
        self._check(dxl_id, result, error, "reboot")

    def _check(self, dxl_id: int, result: int, error: int, what: str) -> None:
        if result != COMM_SUCCESS:
            raise NoAnswerError(
                f"servo {dxl_id} did not answer at {self._baud} bit/s on {self.port_name} "
                f"({self._pk.getTxRxResult(result).split('] ')[-1].rstrip('!')}); "
                "`balbot dxl scan` finds its ID and baud")
        # ALERT only flags a hardware error (read address 70); the instruction worked.
        if error & ~ALERT:
            raise ServoError(f"servo {dxl_id} refused to {what}: "
                             f"{_STATUS_ERRORS.get(error & ~ALERT, f'error {error}')}")


# --- operations ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Found:
    baud: int
    id: int
    model: int
    firmware: int

    @property
    def model_name(self) -> str:
        return MODELS.get(self.model, f"model {self.model}")


@dataclass(frozen=True)
class ServoInfo:
    id: int
    model: int
    firmware: int
    baud: int
    operating_mode: int
    return_delay_us: int
    torque_enabled: bool
    voltage_v: float
    temperature_c: int
    hardware_error: int

    @property
    def model_name(self) -> str:
        return MODELS.get(self.model, f"model {self.model}")

    @property
    def mode_name(self) -> str:
        return MODES.get(self.operating_mode, f"mode {self.operating_mode}")

    @property
    def hardware_errors(self) -> list[str]:
        return [name for bit, name in HARDWARE_ERRORS.items() if self.hardware_error & bit]

    def rows(self) -> list[tuple[str, str]]:
        errors = ", ".join(self.hardware_errors) or "none"
        return [
            ("id", str(self.id)),
            ("model", f"{self.model_name} ({self.model})"),
            ("firmware", str(self.firmware)),
            ("baud", f"{self.baud} bit/s"),
            ("operating mode", f"{self.operating_mode} ({self.mode_name})"),
            ("return delay", f"{self.return_delay_us} us"),
            ("torque", "on" if self.torque_enabled else "off"),
            ("input voltage", f"{self.voltage_v:.1f} V"),
            ("temperature", f"{self.temperature_c} C"),
            ("hardware error", f"0x{self.hardware_error:02x} ({errors})"),
        ]


def scan(dxl: DxlPort, bauds: Iterable[int], ids: Sequence[int] | None = None,
         progress: Callable[[int], None] | None = None) -> list[Found]:
    """Servos answering at each baud: a broadcast ping, or pings of ``ids`` only."""
    found: list[Found] = []
    for baud in bauds:
        if progress is not None:
            progress(baud)
        dxl.set_baud(baud)
        if ids is None:
            answers = dxl.broadcast_ping()
        else:
            answers = {i: a for i in ids if (a := dxl.ping(i)) is not None}
        found += [Found(baud, i, m, fw) for i, (m, fw) in sorted(answers.items())]
    return found


def info(dxl: DxlPort, dxl_id: int) -> ServoInfo:
    eeprom = dxl.read(dxl_id, ADDR_MODEL_NUMBER, 12)
    ram = dxl.read(dxl_id, ADDR_TORQUE_ENABLE, 7)
    status = dxl.read(dxl_id, ADDR_PRESENT_INPUT_VOLTAGE, 3)
    return ServoInfo(
        id=eeprom[ADDR_ID], model=eeprom[0] | eeprom[1] << 8,
        firmware=eeprom[ADDR_FIRMWARE_VERSION],
        baud=SERVO_BAUDS.get(eeprom[ADDR_BAUD_RATE], -1),
        operating_mode=eeprom[ADDR_OPERATING_MODE],
        return_delay_us=2 * eeprom[ADDR_RETURN_DELAY_TIME],
        torque_enabled=bool(ram[0]),
        voltage_v=(status[0] | status[1] << 8) / 10.0, temperature_c=status[2],
        hardware_error=ram[ADDR_HARDWARE_ERROR_STATUS - ADDR_TORQUE_ENABLE])


def _require(dxl: DxlPort, dxl_id: int) -> None:
    if dxl.ping(dxl_id) is None:
        raise NoAnswerError(f"no servo with ID {dxl_id} answers at {dxl.baud} bit/s on "
                            f"{dxl.port_name}; `balbot dxl scan` finds its ID and baud")


def set_id(dxl: DxlPort, old: int, new: int) -> None:
    """Give servo ``old`` the ID ``new`` (torque off first), then check it answers as new."""
    if not 0 <= new <= 252:
        raise ServoError(f"Dynamixel IDs are 0..252, got {new}")
    _require(dxl, old)
    if new == old:
        return
    if dxl.ping(new) is not None:
        raise ServoError(f"ID {new} is already taken on this bus; two servos with one ID "
                         "cannot be told apart")
    dxl.write(old, ADDR_TORQUE_ENABLE, 1, 0)
    dxl.write(old, ADDR_ID, 1, new)
    if dxl.ping(new) is None or dxl.ping(old) is not None:
        raise ServoError(f"servo {old} acknowledged ID {new} but does not answer as {new}")


def reboot(dxl: DxlPort, dxl_id: int) -> list[str]:
    """Reboot servo ``dxl_id`` (the only way to clear a latched hardware error short of a
    power cycle); returns the hardware errors it had. The firmware finds the reboot and sets
    the servo up again (its gains, profiles) before the robot may arm."""
    _require(dxl, dxl_id)
    errors = info(dxl, dxl_id).hardware_errors
    dxl.reboot(dxl_id)
    return errors


def set_baud(dxl: DxlPort, dxl_id: int, baud: int) -> None:
    """Switch servo ``dxl_id`` to ``baud``; the port follows and checks it answers there."""
    check_baud(baud)
    index = next(i for i, b in SERVO_BAUDS.items() if b == baud)
    _require(dxl, dxl_id)
    dxl.write(dxl_id, ADDR_TORQUE_ENABLE, 1, 0)
    if baud != dxl.baud:
        dxl.write(dxl_id, ADDR_BAUD_RATE, 1, index)
        dxl.set_baud(baud)
    if dxl.ping(dxl_id) is None or dxl.read_int(dxl_id, ADDR_BAUD_RATE, 1) != index:
        raise ServoError(f"servo {dxl_id} acknowledged {baud} bit/s but does not answer there")


@dataclass
class SetupResult:
    role: str
    id: int
    found_id: int
    found_baud: int
    changes: list[str] = field(default_factory=list)


def _roles(robot: Any) -> dict[str, tuple[int, int]]:
    """Role -> (ID, operating mode) from the robot description."""
    return {role: (int(robot[key]), mode) for role, (key, mode) in ROLES.items()}


def setup(port: str, robot: Any, bauds: Sequence[int] | None = None, role: str | None = None,
          log: Callable[[str], None] = lambda _: None) -> list[SetupResult]:
    """Configure the servos as robot.toml [motor] says: ID, operating mode (wheels
    velocity, knees position), Return Delay Time, then baud; torque off first; every value
    read back at the robot's baud.

    Without ``role``, the servos already carrying the robot's IDs are configured (found at
    any of ``bauds``). With ``role`` (``wheel_left`` ...), exactly one servo must be on the
    bus, whatever its ID: it gets that role's ID -- the way to set up new servos one by one.
    """
    roles = _roles(robot)
    if role is not None and role not in roles:
        raise ServoError(f"unknown role {role!r}; choose one of {', '.join(roles)}")
    target = check_baud(int(robot["dxl_baud"]))
    delay = int(robot["return_delay_time"])
    bauds = list(bauds) if bauds else [target] + [b for b in COMMON_BAUDS if b != target]
    by_id = {i: r for r, (i, _) in roles.items()}
    results: list[SetupResult] = []
    with DxlPort(port, bauds[0]) as dxl:
        log(f"looking for servos at {', '.join(str(b) for b in bauds)} bit/s")
        found = scan(dxl, bauds, ids=None if role else sorted(by_id))
        if not found:
            raise NoAnswerError(f"no servo answers on {port} at {', '.join(map(str, bauds))} "
                                "bit/s (powered? wired? the OpenCR bridge sketch running?)")
        if role is not None:
            if len(found) != 1:
                raise ServoError(
                    f"--role {role} needs exactly one servo on the bus, found "
                    f"{', '.join(f'ID {f.id} at {f.baud}' for f in found)}")
            plan = [(role, found[0])]
        else:
            plan = [(by_id[f.id], f) for f in found]
            missing = sorted(set(by_id) - {f.id for f in found})
            if missing:
                log(f"not found: {', '.join(f'{by_id[i]} (ID {i})' for i in missing)}")
        for r, f in plan:
            dxl_id, mode = roles[r]
            res = SetupResult(r, dxl_id, f.id, f.baud)
            dxl.set_baud(f.baud)
            dxl.write(f.id, ADDR_TORQUE_ENABLE, 1, 0)
            if f.id != dxl_id:
                set_id(dxl, f.id, dxl_id)
                res.changes.append(f"ID {f.id} -> {dxl_id}")
            for addr, value, name in ((ADDR_RETURN_DELAY_TIME, delay, "return delay time"),
                                      (ADDR_OPERATING_MODE, mode, "operating mode")):
                old = dxl.read_int(dxl_id, addr, 1)
                if old != value:
                    dxl.write(dxl_id, addr, 1, value)
                    res.changes.append(f"{name} {old} -> {value}")
            if f.baud != target:
                set_baud(dxl, dxl_id, target)
                res.changes.append(f"baud {f.baud} -> {target}")
            results.append(res)
        # Read everything back at the robot's baud: that is what the firmware will see.
        dxl.set_baud(target)
        for res in results:
            got = info(dxl, res.id)
            want_mode = roles[res.role][1]
            if (got.id, got.baud, got.operating_mode, got.return_delay_us) != (
                    res.id, target, want_mode, 2 * delay):
                raise ServoError(f"{res.role}: read back {got} after setup")
            log(f"{res.role}: ID {res.id}, {MODES[want_mode]} mode, {target} bit/s, "
                f"return delay {2 * delay} us" +
                (f" ({'; '.join(res.changes)})" if res.changes else " (already set)"))
    return results
