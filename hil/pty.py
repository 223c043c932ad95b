"""Pseudo-terminals for the emulated OpenCR's ports (host link and Dynamixel bus)."""

from __future__ import annotations

import fcntl
import os
import struct
import termios
import tty
from dataclasses import dataclass

__all__ = ["Pty", "open_pty"]


@dataclass
class Pty:
    """The emulator serves ``master``; hosts open ``path``.

    ``slave`` stays open for the Pty's life: when the host closes the port (dynamixel-sdk
    does on every setBaudRate, the CLI once per command) the master would otherwise read
    EIO and lose its termios."""

    master: int
    slave: int
    path: str

    def unread(self) -> int:
        """Bytes written to the master that no slave reader has taken yet."""
        buf = fcntl.ioctl(self.slave, termios.FIONREAD, b"\0\0\0\0")
        return int(struct.unpack("i", buf)[0])

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> Pty:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_pty(*, nonblocking: bool = False) -> Pty:
    """A raw pty (no echo, no line discipline on either side)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    if nonblocking:
        os.set_blocking(master, False)
    return Pty(master, slave, os.ttyname(slave))
