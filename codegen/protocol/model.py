"""The pure protocol model: what codegen/protocol.toml says, with wire layout computed once.

Backends (emit_c, emit_py) and the host codec read only this; none re-reads the spec.
"""

from __future__ import annotations

import binascii
from dataclasses import dataclass, field

__all__ = ["TYPES", "WireType", "Field", "Message", "EnumValue", "Enum", "Protocol",
           "crc16", "crc_extra", "cobs_max_len", "HEADER_LEN", "CRC_LEN"]

HEADER_LEN = 2  # msg id u8, seq u8
CRC_LEN = 2     # CRC-16/CCITT-FALSE, little-endian


@dataclass(frozen=True)
class WireType:
    name: str       # spec spelling: "u16", "char"
    size: int       # bytes of one element
    c_type: str
    struct: str     # Python struct code of one element
    is_float: bool = False
    is_signed: bool = False


TYPES: dict[str, WireType] = {t.name: t for t in (
    WireType("u8", 1, "uint8_t", "B"),
    WireType("i8", 1, "int8_t", "b", is_signed=True),
    WireType("u16", 2, "uint16_t", "H"),
    WireType("i16", 2, "int16_t", "h", is_signed=True),
    WireType("u32", 4, "uint32_t", "I"),
    WireType("i32", 4, "int32_t", "i", is_signed=True),
    WireType("f32", 4, "float", "f", is_float=True, is_signed=True),
    WireType("char", 1, "char", "s"),
)}


@dataclass(frozen=True)
class Field:
    name: str
    type: WireType
    array_len: int | None    # only char[N]
    offset: int              # byte offset in the payload
    enum: str | None = None
    unit: str = ""
    doc: str = ""
    line: int = 0

    @property
    def size(self) -> int:
        return self.type.size * (self.array_len or 1)

    @property
    def spec_type(self) -> str:
        """Type as written in the spec ("char[16]")."""
        return f"{self.type.name}[{self.array_len}]" if self.array_len else self.type.name

    @property
    def is_string(self) -> bool:
        return self.type.name == "char"


@dataclass(frozen=True)
class Message:
    name: str
    id: int
    sender: str              # "host" or "robot"
    doc: str
    fields: tuple[Field, ...]
    crc_extra: int
    line: int = 0

    @property
    def payload_len(self) -> int:
        return sum(f.size for f in self.fields)

    @property
    def raw_len(self) -> int:
        """id + seq + payload + crc, before COBS."""
        return HEADER_LEN + self.payload_len + CRC_LEN

    @property
    def frame_max(self) -> int:
        """Worst-case bytes on the wire: COBS-encoded raw frame plus the 0x00 delimiter."""
        return cobs_max_len(self.raw_len) + 1

    @property
    def struct_format(self) -> str:
        return "<" + "".join(
            f"{f.array_len}s" if f.is_string else f.type.struct for f in self.fields)

    @property
    def class_name(self) -> str:
        """Python class: ``TelemetryMsg`` (the suffix keeps ``ModeMsg`` apart from ``Mode``)."""
        return "".join(part.capitalize() for part in self.name.split("_")) + "Msg"


@dataclass(frozen=True)
class EnumValue:
    name: str
    value: int
    doc: str = ""
    text: str = ""        # what the wire carries as text (a nack reason), when it does


@dataclass(frozen=True)
class Enum:
    name: str
    doc: str
    bits: bool
    values: tuple[EnumValue, ...]

    @property
    def class_name(self) -> str:
        return "".join(part.capitalize() for part in self.name.split("_"))

    def by_value(self, value: int) -> EnumValue | None:
        return next((v for v in self.values if v.value == value), None)


@dataclass(frozen=True)
class Constant:
    """A value both ends must agree on that is no field's layout (``[constants]``)."""

    name: str
    value: int
    doc: str = ""

    @property
    def hex(self) -> str:
        return f"0x{self.value:X}"


@dataclass(frozen=True)
class Protocol:
    name: str
    version: int
    max_payload: int
    usb_tx_buffer: int
    tx_frames_per_period: int
    enums: dict[str, Enum]
    messages: tuple[Message, ...]          # sorted by id
    spec_hash: int                         # u32 of the canonical spec (handshake)
    source: str = ""                       # spec file path, for banners
    source_sha256: str = ""                # of the spec file's bytes
    constants: tuple[Constant, ...] = ()   # [constants], in spec order
    by_name: dict[str, Message] = field(default_factory=dict, compare=False, repr=False)
    by_id: dict[int, Message] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        self.by_name.update({m.name: m for m in self.messages})
        self.by_id.update({m.id: m for m in self.messages})

    @property
    def largest_payload(self) -> int:
        return max(m.payload_len for m in self.messages)

    @property
    def max_raw_len(self) -> int:
        return HEADER_LEN + self.largest_payload + CRC_LEN

    @property
    def max_frame_len(self) -> int:
        return cobs_max_len(self.max_raw_len) + 1

    def tx_burst_max(self) -> int:
        """Worst bytes the robot writes in one control period: one telemetry frame plus
        ``tx_frames_per_period`` of its largest other frame."""
        robot = [m for m in self.messages if m.sender == "robot"]
        tel = self.by_name.get("telemetry")
        others = [m.frame_max for m in robot if m is not tel] or [0]
        return (tel.frame_max if tel else 0) + self.tx_frames_per_period * max(others)

    @property
    def spec_hash_hex(self) -> str:
        return f"0x{self.spec_hash:08x}"


def cobs_max_len(n: int) -> int:
    """COBS output length bound for ``n`` input bytes: one code byte per started 254-byte
    block, plus one more when ``n`` is a multiple of 254 (an encoder that ends a full block
    starts an empty one: 254 non-zero bytes encode to 256)."""
    return n + n // 254 + 1


def crc16(data: bytes | bytearray, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor).
    binascii.crc_hqx is exactly this polynomial and bit order, in C."""
    return binascii.crc_hqx(data, crc)


def crc_extra(name: str, fields: list[tuple[str, str]]) -> int:
    """MAVLink-style seed byte from the message name and ordered (type, name) pairs, so a
    change of layout changes every frame's CRC."""
    text = name + " " + "".join(f"{t} {n} " for t, n in fields)
    crc = crc16(text.encode())
    return (crc & 0xFF) ^ (crc >> 8)
