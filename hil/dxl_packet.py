"""The Dynamixel Protocol 2.0 wire format: instruction and status packets (header, ID,
length, byte-stuffed instruction and parameters, CRC-16 poly 0x8005), the instruction set
and the status error field. Pure bytes in, bytes out."""

from __future__ import annotations

import struct
from enum import IntEnum

from balbot.codegen.crc import crc16_table

__all__ = ["Inst", "Err", "ALERT", "BROADCAST_ID", "HEADER", "MAX_PACKET_LEN", "crc16",
           "stuff", "unstuff", "instruction_packet", "status_packet"]

BROADCAST_ID = 0xFE
HEADER = b"\xff\xff\xfd"
MAX_PACKET_LEN = 1024           # longer "length" fields are taken as noise


class Inst(IntEnum):
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


class Err(IntEnum):
    """Status packet error field (bit 7, ALERT, flags a hardware error besides these)."""
    NONE = 0
    RESULT_FAIL = 1
    INSTRUCTION = 2
    CRC = 3
    DATA_RANGE = 4
    DATA_LENGTH = 5
    DATA_LIMIT = 6
    ACCESS = 7


ALERT = 0x80

_CRC_TABLE = crc16_table(0x8005)  # Dynamixel Protocol 2.0 CRC


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """Dynamixel CRC-16 (poly 0x8005, init 0, no reflection), over header to last param."""
    for b in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert 0xFD after every FF FF FD inside instruction+params (so no header appears)."""
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and out[-3:] == HEADER:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Remove the 0xFD inserted by :func:`stuff` (FF FF FD FD -> FF FF FD)."""
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if out[-3:] == HEADER and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1
        i += 1
    return bytes(out)


def _packet(dxl_id: int, body: bytes) -> bytes:
    """Header + id + length + stuffed body + CRC (the length counts the stuffed body)."""
    body = stuff(body)
    head = HEADER + bytes([0x00, dxl_id]) + struct.pack("<H", len(body) + 2)
    pkt = head + body
    return pkt + struct.pack("<H", crc16(pkt))


def instruction_packet(dxl_id: int, inst: int, params: bytes = b"") -> bytes:
    """An instruction packet as a master sends it (for tests and tools)."""
    return _packet(dxl_id, bytes([inst]) + params)


def status_packet(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    return _packet(dxl_id, bytes([Inst.STATUS, error]) + params)
