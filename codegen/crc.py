"""Table-driven CRC-16 (MSB first, no reflection) for the polynomials balbot speaks:
0x1021 (CRC-16/CCITT-FALSE, the host link) and 0x8005 (Dynamixel Protocol 2.0)."""

from __future__ import annotations

__all__ = ["crc16_table"]


def crc16_table(poly: int) -> list[int]:
    """The 256-entry byte table: ``crc = (crc << 8) ^ table[(crc >> 8) ^ byte]``."""
    table = []
    for byte in range(256):
        c = byte << 8
        for _ in range(8):
            c = ((c << 1) ^ poly) if c & 0x8000 else (c << 1)
        table.append(c & 0xFFFF)
    return table
