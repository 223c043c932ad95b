"""What `balbot serve` (host/server.py) and its clients (host/link.py) say to each other
besides the robot's own frames: the token preamble, the take-control line, and the texts
the server answers a client that is not in control."""

from __future__ import annotations

__all__ = ["AUTH_PREFIX", "AUTH_OK", "TAKE_CONTROL_LINE", "CONTROL_TAKEN", "NOT_IN_CONTROL"]

AUTH_PREFIX = b"BALBOT-AUTH "
TAKE_CONTROL_LINE = b"BALBOT-TAKE-CONTROL"
AUTH_OK = b"OK\n"
#: The log line the client that lost control gets (host.link raises ControlLost on it).
CONTROL_TAKEN = "serve: control taken by another client"
#: The nack reason (char[32]) a command gets from a client not in control.
NOT_IN_CONTROL = "another client has control"
