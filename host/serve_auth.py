"""Who may use `balbot serve`: the addresses it listens on (``HOST:PORT``), whether they
are loopback only (beyond it a shared token is required) and whether a token is long
enough to share. The token check itself, with its delay for wrong tokens, is
host/server.py's; the preamble lines are host/serve_preamble.py's."""

from __future__ import annotations

import ipaddress
import socket

from balbot.host.errors import BalbotError

__all__ = ["MIN_TOKEN", "parse_address", "check_token", "is_loopback"]

#: The shortest token `serve` accepts: 16 characters of secrets.token_urlsafe are 96 bits.
MIN_TOKEN = 16


def parse_address(text: str, default_port: int) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST`` or ``:PORT`` (BalbotError with what to write otherwise)."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = text, str(default_port)
    host = host.strip("[]") or "127.0.0.1"
    try:
        number = int(port)
    except ValueError:
        raise BalbotError(f"not an address: {text!r}; write HOST:PORT, e.g. "
                          f"127.0.0.1:{default_port}") from None
    if not 0 <= number <= 65535:
        raise BalbotError(f"port {number} in {text!r} is outside 0..65535")
    return host, number


def check_token(token: str) -> str:
    """``token`` if long enough to share (BalbotError saying how to make one otherwise)."""
    if len(token) < MIN_TOKEN:
        raise BalbotError(f"the token has {len(token)} characters; use at least {MIN_TOKEN}, "
                          "e.g. python3 -c 'import secrets; print(secrets.token_urlsafe(24))'")
    return token


def is_loopback(host: str) -> bool:
    """True when every address ``host`` resolves to is a loopback one."""
    try:
        infos = socket.getaddrinfo(host, None)
    except socket.gaierror as exc:
        raise BalbotError(f"cannot resolve {host!r}: {exc.strerror}") from None
    return all(ipaddress.ip_address(i[4][0].split("%")[0]).is_loopback for i in infos)
