"""One emulated XM430-W350: its control table (hil/dxl_control_table.py) plus the rules the
real firmware applies to it (access, ranges, EEPROM lock, REG_WRITE/ACTION, REBOOT,
FACTORY_RESET, hardware-error shutdown), and the robot's four servos from robot.toml.

Control-table values are in the servo's own units (velocity 0.229 rev/min, position ticks,
0.1 V, deg C); converting to physics is the emulator's job, through the plain attributes
and the ``on_read``/``on_write`` hooks of :class:`Servo`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from balbot.hil.dxl_control_table import (
    BAUD_RATES,
    EXTENDED_POSITION,
    FIELDS,
    OPERATING_MODES,
    OWNER,
    TABLE_SIZE,
    Addr,
    Field,
)
from balbot.hil.dxl_packet import ALERT, Err

__all__ = ["Servo", "robot_servos", "WriteHook", "ReadHook"]

A = Addr

WriteHook = Callable[["Servo", int, int], None]
ReadHook = Callable[["Servo", int, int], None]


class Servo:
    """One XM430-W350: a control table plus the rules the real firmware applies to it.

    ``on_write(servo, addr, length)`` runs after a write from the bus was applied (torque,
    goals: the emulator's motor model picks them up); ``on_read(servo, addr, length)`` runs
    before the bus serves a read (refresh present values lazily). Set ``connected = False``
    to pull the servo's cable: it then answers nothing. The plant side sets present values
    through :meth:`set` or the properties, which bypass the access rules.
    """

    def __init__(self, dxl_id: int = 1, *, baud: int = 57_600, operating_mode: int = 3,
                 return_delay_time: int = 250, present_position: int = 0,
                 on_write: WriteHook | None = None, on_read: ReadHook | None = None) -> None:
        self.table = bytearray(TABLE_SIZE)
        self.on_write = on_write
        self.on_read = on_read
        self.connected = True
        self.reboots = 0
        self._pending: tuple[int, bytes] | None = None   # REG_WRITE awaiting ACTION
        self._factory_defaults()
        self.set(A.ID, dxl_id)
        self.set(A.BAUD_RATE, _baud_index(baud))
        self.set(A.OPERATING_MODE, operating_mode)
        self.set(A.RETURN_DELAY_TIME, return_delay_time)
        self.set(A.PRESENT_POSITION, present_position)
        self.set(A.GOAL_POSITION, present_position)

    def __repr__(self) -> str:
        return (f"Servo(id={self.id}, baud={self.baud}, mode={self.operating_mode}, "
                f"torque={int(self.torque_enabled)})")

    # raw access (no rules) --------------------------------------------------------------
    def get(self, addr: int) -> int:
        f = FIELDS[addr]
        return int.from_bytes(self.table[addr:addr + f.size], "little", signed=f.signed)

    def set(self, addr: int, value: int) -> None:
        f = FIELDS[addr]
        self.table[addr:addr + f.size] = int(value).to_bytes(f.size, "little", signed=f.signed)

    # the values the emulator links to its motor model -----------------------------------
    @property
    def id(self) -> int:
        return self.get(A.ID)

    @property
    def operating_mode(self) -> int:
        return self.get(A.OPERATING_MODE)

    @property
    def return_delay_time(self) -> int:
        """2 us units."""
        return self.get(A.RETURN_DELAY_TIME)

    @property
    def torque_enabled(self) -> bool:
        return bool(self.get(A.TORQUE_ENABLE))

    @property
    def goal_velocity(self) -> int:
        return self.get(A.GOAL_VELOCITY)

    @property
    def goal_position(self) -> int:
        return self.get(A.GOAL_POSITION)

    @property
    def present_velocity(self) -> int:
        return self.get(A.PRESENT_VELOCITY)

    @present_velocity.setter
    def present_velocity(self, value: int) -> None:
        self.set(A.PRESENT_VELOCITY, value)

    @property
    def present_position(self) -> int:
        return self.get(A.PRESENT_POSITION)

    @present_position.setter
    def present_position(self, value: int) -> None:
        self.set(A.PRESENT_POSITION, value)

    @property
    def present_input_voltage(self) -> int:
        """0.1 V units."""
        return self.get(A.PRESENT_INPUT_VOLTAGE)

    @present_input_voltage.setter
    def present_input_voltage(self, value: int) -> None:
        self.set(A.PRESENT_INPUT_VOLTAGE, value)

    @property
    def present_temperature(self) -> int:
        return self.get(A.PRESENT_TEMPERATURE)

    @present_temperature.setter
    def present_temperature(self, value: int) -> None:
        self.set(A.PRESENT_TEMPERATURE, value)

    @property
    def baud(self) -> int:
        return BAUD_RATES[self.get(A.BAUD_RATE)]

    @property
    def hardware_error(self) -> int:
        return self.get(A.HARDWARE_ERROR_STATUS)

    @hardware_error.setter
    def hardware_error(self, bits: int) -> None:
        """Raise a hardware error (bits of Shutdown(63)): like the servo, torque goes off and
        stays off until a REBOOT; every status packet then carries the ALERT bit."""
        self.set(A.HARDWARE_ERROR_STATUS, bits)
        if bits & self.get(A.SHUTDOWN):
            self.set(A.TORQUE_ENABLE, 0)

    # what the bus asks of the servo -----------------------------------------------------
    def read(self, addr: int, length: int) -> tuple[int, bytes]:
        """(error, data) for a READ of ``length`` bytes at ``addr``."""
        if length < 1 or addr < 0 or addr + length > TABLE_SIZE:
            return Err.ACCESS, b""
        if self.on_read is not None:
            self.on_read(self, addr, length)
        return Err.NONE, bytes(self.table[addr:addr + length])

    def write(self, addr: int, data: bytes) -> int:
        """Apply a WRITE; returns the error number (0: applied). Nothing changes on error."""
        err = self.check_write(addr, data)
        if err:
            return err
        self.table[addr:addr + len(data)] = data
        if self.on_write is not None:
            self.on_write(self, addr, len(data))
        return Err.NONE

    def check_write(self, addr: int, data: bytes) -> int:
        if not data:
            return Err.DATA_LENGTH
        if addr < 0 or addr + len(data) > TABLE_SIZE:
            return Err.ACCESS
        owners = {OWNER[a] for a in range(addr, addr + len(data))}
        if None in owners or not all(f.writable for f in owners if f is not None):
            return Err.ACCESS
        if self.torque_enabled and any(f.eeprom for f in owners if f is not None):
            return Err.ACCESS                        # EEPROM is locked while torque is on
        new = bytearray(self.table)
        new[addr:addr + len(data)] = data
        for f in sorted((f for f in owners if f is not None), key=lambda f: f.addr):
            value = int.from_bytes(new[f.addr:f.addr + f.size], "little", signed=f.signed)
            err = self._check_value(f, value, new)
            if err:
                return err
        return Err.NONE

    def _check_value(self, f: Field, value: int, new: bytearray) -> int:
        if f.addr == A.OPERATING_MODE:
            return Err.NONE if value in OPERATING_MODES else Err.DATA_RANGE
        if f.addr == A.TORQUE_ENABLE and value and self.hardware_error:
            return Err.ACCESS                        # only a REBOOT clears a shutdown
        if f.lo is not None and not (f.lo <= value <= (f.hi if f.hi is not None else value)):
            return Err.DATA_RANGE
        if f.addr == A.GOAL_VELOCITY:
            limit = int.from_bytes(new[A.VELOCITY_LIMIT:A.VELOCITY_LIMIT + 4], "little")
            return Err.DATA_LIMIT if abs(value) > limit else Err.NONE
        if f.addr == A.GOAL_POSITION:
            mode = new[A.OPERATING_MODE]
            if mode in (3, 0, 1, 16):
                lo = int.from_bytes(new[A.MIN_POSITION_LIMIT:A.MIN_POSITION_LIMIT + 4], "little")
                hi = int.from_bytes(new[A.MAX_POSITION_LIMIT:A.MAX_POSITION_LIMIT + 4], "little")
            else:
                lo, hi = -EXTENDED_POSITION, EXTENDED_POSITION
            return Err.DATA_LIMIT if not (lo <= value <= hi) else Err.NONE
        return Err.NONE

    def reg_write(self, addr: int, data: bytes) -> int:
        err = self.check_write(addr, data)
        if not err:
            self._pending = (addr, bytes(data))
            self.set(A.REGISTERED_INSTRUCTION, 1)
        return err

    def action(self) -> int:
        if self._pending is None:
            return Err.INSTRUCTION
        addr, data = self._pending
        self._pending = None
        self.set(A.REGISTERED_INSTRUCTION, 0)
        return self.write(addr, data)

    def reboot(self) -> None:
        """RAM back to its initial values (torque off, hardware error cleared); EEPROM and
        the physical present values stay; the goal position starts at the present one."""
        keep = {a: self.get(a) for a in (A.PRESENT_POSITION, A.PRESENT_VELOCITY,
                                         A.PRESENT_INPUT_VOLTAGE, A.PRESENT_TEMPERATURE)}
        for f in FIELDS.values():
            if not f.eeprom:
                self.set(f.addr, f.default)
        for a, v in keep.items():
            self.set(a, v)
        self.set(A.GOAL_POSITION, keep[A.PRESENT_POSITION])
        self._pending = None
        self.reboots += 1
        if self.on_write is not None:
            self.on_write(self, int(A.TORQUE_ENABLE), TABLE_SIZE - A.TORQUE_ENABLE)

    def factory_reset(self, option: int) -> int:
        """0xFF: everything; 0x01: all but the ID; 0x02: all but the ID and baud."""
        if option not in (0xFF, 0x01, 0x02):
            return Err.DATA_RANGE
        keep_id, keep_baud = self.get(A.ID), self.get(A.BAUD_RATE)
        present = self.present_position
        self._factory_defaults()
        self.present_position = present
        self.set(A.GOAL_POSITION, present)
        if option in (0x01, 0x02):
            self.set(A.ID, keep_id)
        if option == 0x02:
            self.set(A.BAUD_RATE, keep_baud)
        if self.on_write is not None:
            self.on_write(self, 0, TABLE_SIZE)
        return Err.NONE

    def _factory_defaults(self) -> None:
        for f in FIELDS.values():
            self.set(f.addr, f.default)

    def status_error(self, err: int) -> int:
        return err | (ALERT if self.hardware_error else 0)


def _baud_index(baud: int) -> int:
    for index, bps in BAUD_RATES.items():
        if bps == baud:
            return index
    raise ValueError(f"{baud} bit/s is not a Dynamixel baud rate; "
                     f"choose one of {sorted(BAUD_RATES.values())}")


def robot_servos(robot: Any) -> list[Servo]:
    """The robot's four servos configured as robot.toml [motor] says (what `balbot dxl
    setup` leaves behind): wheels in velocity mode, knees in position mode at the knee's
    zero ticks."""
    baud = int(robot["dxl_baud"])
    delay = int(robot["return_delay_time"])
    knee_zero = int(robot["knee_zero_ticks"])
    return [
        Servo(int(robot["wheel_id_left"]), baud=baud, operating_mode=1, return_delay_time=delay),
        Servo(int(robot["wheel_id_right"]), baud=baud, operating_mode=1,
              return_delay_time=delay),
        Servo(int(robot["knee_id_left"]), baud=baud, operating_mode=3, return_delay_time=delay,
              present_position=knee_zero),
        Servo(int(robot["knee_id_right"]), baud=baud, operating_mode=3,
              return_delay_time=delay, present_position=knee_zero),
    ]
