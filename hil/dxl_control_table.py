"""The XM430-W350 control table (Protocol 2.0): addresses, sizes, initial values and the
ranges a write must respect, per the XM430-W350 e-manual (codegen/xm430.toml, rendered
into common/xm430.py). Pure data; the rules that apply
it are :class:`balbot.hil.dxl_servo.Servo`'s."""

from __future__ import annotations

from dataclasses import dataclass

from balbot.common import xm430 as _ct
from balbot.common.xm430 import Addr

__all__ = ["Addr", "Field", "FIELDS", "OWNER", "TABLE_SIZE", "BAUD_RATES", "OPERATING_MODES",
           "MODEL_XM430_W350", "FIRMWARE_VERSION", "MAX_ID", "EXTENDED_POSITION"]

MODEL_XM430_W350 = _ct.MODEL_NUMBER
FIRMWARE_VERSION = _ct.FIRMWARE_VERSION
MAX_ID = _ct.MAX_ID

#: Baud Rate (8) value -> bit/s.
BAUD_RATES = dict(_ct.BAUD_RATES)
OPERATING_MODES = {v: k.replace("_", " ").replace("current based", "current-based")
                   for k, v in _ct.OPERATING_MODES.items()}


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
        return self.addr < _ct.EEPROM_END


# codegen/xm430.toml (the e-manual's initial values and ranges), rendered into common/xm430.py
_FIELDS = [Field(*row) for row in _ct.FIELDS]
FIELDS: dict[int, Field] = {f.addr: f for f in _FIELDS}
TABLE_SIZE = _ct.TABLE_SIZE
OWNER = [None] * TABLE_SIZE                          # byte address -> field covering it
for _f in _FIELDS:
    for _a in range(_f.addr, _f.addr + _f.size):
        OWNER[_a] = _f
# Values the position limits constrain (mode 3); extended modes take the wide range.
EXTENDED_POSITION = 1_048_575
