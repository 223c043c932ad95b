"""Errors the CLI reports as one clear line (exit status 2)."""

__all__ = ["BalbotError", "PortError", "NoAnswerError", "SpecMismatchError", "ParamError"]


class BalbotError(Exception):
    """Base of every error the CLI turns into a one-line message."""


class PortError(BalbotError, OSError):
    """No such port, port busy, permission denied."""


class NoAnswerError(BalbotError, TimeoutError):
    """The robot did not answer (is the firmware flashed? right port?)."""


class SpecMismatchError(BalbotError):
    """Host and firmware were built from different protocol specs."""


class ParamError(BalbotError, ValueError):
    """Unknown parameter or value out of bounds."""
