"""The XM430-W350 control table (Protocol 2.0): addresses, sizes, initial values and the
ranges a write must respect, per the XM430-W350 e-manual. Pure data; the rules that apply
it are :class:`balbot.hil.dxl_servo.Servo`'s."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

__all__ = ["Addr", "Field", "FIELDS", "OWNER", "TABLE_SIZE", "BAUD_RATES", "OPERATING_MODES",
           "MODEL_XM430_W350", "FIRMWARE_VERSION", "MAX_ID", "EXTENDED_POSITION"]

MODEL_XM430_W350 = 1020
FIRMWARE_VERSION = 48
MAX_ID = 252

#: Baud Rate (8) value -> bit/s.
BAUD_RATES = {0: 9600, 1: 57_600, 2: 115_200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000,
              6: 4_000_000, 7: 4_500_000}
OPERATING_MODES = {0: "current", 1: "velocity", 3: "position", 4: "extended position",
                   5: "current-based position", 16: "pwm"}


class Addr(IntEnum):
    """XM430-W350 control table (Protocol 2.0) addresses used by balbot."""
    MODEL_NUMBER = 0
    MODEL_INFORMATION = 2
    FIRMWARE_VERSION = 6
    ID = 7
    BAUD_RATE = 8
    RETURN_DELAY_TIME = 9
    DRIVE_MODE = 10
    OPERATING_MODE = 11
    SECONDARY_ID = 12
    PROTOCOL_TYPE = 13
    HOMING_OFFSET = 20
    MOVING_THRESHOLD = 24
    TEMPERATURE_LIMIT = 31
    MAX_VOLTAGE_LIMIT = 32
    MIN_VOLTAGE_LIMIT = 34
    PWM_LIMIT = 36
    CURRENT_LIMIT = 38
    ACCELERATION_LIMIT = 40
    VELOCITY_LIMIT = 44
    MAX_POSITION_LIMIT = 48
    MIN_POSITION_LIMIT = 52
    SHUTDOWN = 63
    TORQUE_ENABLE = 64
    LED = 65
    STATUS_RETURN_LEVEL = 68
    REGISTERED_INSTRUCTION = 69
    HARDWARE_ERROR_STATUS = 70
    VELOCITY_I_GAIN = 76
    VELOCITY_P_GAIN = 78
    POSITION_D_GAIN = 80
    POSITION_I_GAIN = 82
    POSITION_P_GAIN = 84
    FEEDFORWARD_2ND_GAIN = 88
    FEEDFORWARD_1ST_GAIN = 90
    BUS_WATCHDOG = 98
    GOAL_PWM = 100
    GOAL_CURRENT = 102
    GOAL_VELOCITY = 104
    PROFILE_ACCELERATION = 108
    PROFILE_VELOCITY = 112
    GOAL_POSITION = 116
    REALTIME_TICK = 120
    MOVING = 122
    MOVING_STATUS = 123
    PRESENT_PWM = 124
    PRESENT_CURRENT = 126
    PRESENT_VELOCITY = 128
    PRESENT_POSITION = 132
    VELOCITY_TRAJECTORY = 136
    POSITION_TRAJECTORY = 140
    PRESENT_INPUT_VOLTAGE = 144
    PRESENT_TEMPERATURE = 146



@dataclass(frozen=True)
class Field:
    addr: int
    size: int
    default: int
    writable: bool = True
    signed: bool = False
    lo: int | None = None        # allowed range when writable (None: any value of the size)
    hi: int | None = None

    @property
    def eeprom(self) -> bool:
        return self.addr < Addr.TORQUE_ENABLE


A = Addr
# Initial values per the XM430-W350 e-manual (Protocol 2.0); RO = read-only.
_FIELDS = [
    Field(A.MODEL_NUMBER, 2, MODEL_XM430_W350, writable=False),
    Field(A.MODEL_INFORMATION, 4, 0, writable=False),
    Field(A.FIRMWARE_VERSION, 1, FIRMWARE_VERSION, writable=False),
    Field(A.ID, 1, 1, lo=0, hi=MAX_ID),
    Field(A.BAUD_RATE, 1, 1, lo=0, hi=7),
    Field(A.RETURN_DELAY_TIME, 1, 250, lo=0, hi=254),
    Field(A.DRIVE_MODE, 1, 0, lo=0, hi=13),
    Field(A.OPERATING_MODE, 1, 3),
    Field(A.SECONDARY_ID, 1, 255, lo=0, hi=255),
    Field(A.PROTOCOL_TYPE, 1, 2, lo=1, hi=2),
    Field(A.HOMING_OFFSET, 4, 0, signed=True, lo=-1_044_479, hi=1_044_479),
    Field(A.MOVING_THRESHOLD, 4, 10, lo=0, hi=1023),
    Field(A.TEMPERATURE_LIMIT, 1, 80, lo=0, hi=100),
    Field(A.MAX_VOLTAGE_LIMIT, 2, 160, lo=95, hi=160),
    Field(A.MIN_VOLTAGE_LIMIT, 2, 95, lo=95, hi=160),
    Field(A.PWM_LIMIT, 2, 885, lo=0, hi=885),
    Field(A.CURRENT_LIMIT, 2, 1193, lo=0, hi=1193),
    Field(A.ACCELERATION_LIMIT, 4, 32767, lo=0, hi=32767),
    Field(A.VELOCITY_LIMIT, 4, 350, lo=0, hi=1023),
    Field(A.MAX_POSITION_LIMIT, 4, 4095, lo=0, hi=4095),
    Field(A.MIN_POSITION_LIMIT, 4, 0, lo=0, hi=4095),
    Field(A.SHUTDOWN, 1, 52, lo=0, hi=255),
    Field(A.TORQUE_ENABLE, 1, 0, lo=0, hi=1),
    Field(A.LED, 1, 0, lo=0, hi=1),
    Field(A.STATUS_RETURN_LEVEL, 1, 2, lo=0, hi=2),
    Field(A.REGISTERED_INSTRUCTION, 1, 0, writable=False),
    Field(A.HARDWARE_ERROR_STATUS, 1, 0, writable=False),
    Field(A.VELOCITY_I_GAIN, 2, 1920, lo=0, hi=16383),
    Field(A.VELOCITY_P_GAIN, 2, 100, lo=0, hi=16383),
    Field(A.POSITION_D_GAIN, 2, 0, lo=0, hi=16383),
    Field(A.POSITION_I_GAIN, 2, 0, lo=0, hi=16383),
    Field(A.POSITION_P_GAIN, 2, 800, lo=0, hi=16383),
    Field(A.FEEDFORWARD_2ND_GAIN, 2, 0, lo=0, hi=16383),
    Field(A.FEEDFORWARD_1ST_GAIN, 2, 0, lo=0, hi=16383),
    Field(A.BUS_WATCHDOG, 1, 0, lo=0, hi=127),
    Field(A.GOAL_PWM, 2, 0, signed=True),
    Field(A.GOAL_CURRENT, 2, 0, signed=True),
    Field(A.GOAL_VELOCITY, 4, 0, signed=True),
    Field(A.PROFILE_ACCELERATION, 4, 0, lo=0, hi=32767),
    Field(A.PROFILE_VELOCITY, 4, 0, lo=0, hi=32767),
    Field(A.GOAL_POSITION, 4, 0, signed=True),
    Field(A.REALTIME_TICK, 2, 0, writable=False),
    Field(A.MOVING, 1, 0, writable=False),
    Field(A.MOVING_STATUS, 1, 0, writable=False),
    Field(A.PRESENT_PWM, 2, 0, writable=False, signed=True),
    Field(A.PRESENT_CURRENT, 2, 0, writable=False, signed=True),
    Field(A.PRESENT_VELOCITY, 4, 0, writable=False, signed=True),
    Field(A.PRESENT_POSITION, 4, 0, writable=False, signed=True),
    Field(A.VELOCITY_TRAJECTORY, 4, 0, writable=False, signed=True),
    Field(A.POSITION_TRAJECTORY, 4, 0, writable=False, signed=True),
    Field(A.PRESENT_INPUT_VOLTAGE, 2, 120, writable=False),
    Field(A.PRESENT_TEMPERATURE, 1, 30, writable=False),
    Field(147, 1, 0, writable=False),                # Backup Ready
]
FIELDS: dict[int, Field] = {f.addr: f for f in _FIELDS}
TABLE_SIZE = 148
OWNER = [None] * TABLE_SIZE                          # byte address -> field covering it
for _f in _FIELDS:
    for _a in range(_f.addr, _f.addr + _f.size):
        OWNER[_a] = _f
# Values the position limits constrain (mode 3); extended modes take the wide range.
EXTENDED_POSITION = 1_048_575
