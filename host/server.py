"""The link server behind `balbot serve`: one process owns the robot's serial link and
serves any number of clients on TCP, each speaking the robot's own protocol, so every
command that takes ``--port`` works with ``socket://HOST:PORT`` unchanged.

    server = Server("/dev/ttyACM0", listen=("127.0.0.1", 5790)).start()
    robot = server.local_robot()          # the server's own client (recording, Foxglove)
    ...
    server.close()

This module carries the bytes: the serial port (reopened when the board comes back), the
TCP listener, one selector thread for every client socket, TLS and the token preamble.
What goes where is the :class:`~balbot.host.serve_hub.Hub`'s (host/serve_hub.py).

Listening beyond loopback needs a shared token: the client's first bytes must then be
``BALBOT-AUTH <token>\\n`` (answered ``OK\\n``, or ``REFUSED <why>\\n`` and the connection
closed); nothing a client sends reaches the robot before that. ``host.link`` sends the
preamble when ``--token`` / ``BALBOT_TOKEN`` is set on the client side.

With ``tls`` (an ``ssl.SSLContext``: ``serve --tls-cert``) every connection is TLS
(``tls://HOST:PORT``); a plain client is told so in clear text and closed.
"""

from __future__ import annotations

import hashlib
import hmac
import queue
import re
import selectors
import socket
import ssl
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from typing import Any

from balbot.host.errors import BalbotError
from balbot.host.serve_auth import check_token
from balbot.host.serve_hub import CLIENT_QUEUE, Client, Hub
from balbot.host.serve_preamble import AUTH_OK, AUTH_PREFIX, TAKE_CONTROL_LINE

__all__ = ["Server", "DEFAULT_LISTEN", "MAX_CLIENTS"]

_PREAMBLE = b"BALBOT-"
# A web page can send bytes to any port on 127.0.0.1 (fetch/XHR/form POST, WebSocket), but
# only as an HTTP request: a request line ("POST / HTTP/1.1"), then headers, then a body
# that may hold COBS frames after a 0x00. No balbot client starts with an HTTP method.
_HTTP_METHOD = re.compile(rb"[A-Z]{3,7} ")
_HTTP_METHOD_SO_FAR = re.compile(rb"[A-Z]{1,7}")
DEFAULT_LISTEN = ("127.0.0.1", 5790)
#: Connections at once (`serve --max-clients`): each costs a queue and a socket.
MAX_CLIENTS = 16
_GREETING_S = 5.0           # a client must have sent something (its token) by then
_AUTH_DELAY_S = 0.1         # the refusal of a wrong token waits this, doubling per peer
_AUTH_DELAY_MAX_S = 10.0
_RECONNECT_S = 0.5
_TX_ROOM = 32               # frames handed to the serial writer before the hub waits
_SNDBUF: int | None = None  # the kernel's default socket send buffer (tests shrink it)


# --- transports ------------------------------------------------------------------------------
class _TcpClient(Client):
    def __init__(self, sock: socket.socket, addr: Any, wake: Callable[[], None],
                 greeting: bool, max_queue: int) -> None:
        super().__init__(f"{addr[0]}:{addr[1]}", max_queue)
        self.sock = sock
        self.peer = str(addr[0])
        self.greeting = greeting          # preamble lines / first protocol bytes not yet seen
        self.authed = False               # its token passed (or none is needed)
        self.auth_check: tuple[bytes, float, bool] | None = None  # (token, at, checked)
        self.inbuf = b""
        self.partial = b""
        self.closing_at: float | None = None
        self.over_cap = False             # connected beyond max_clients: refused when it speaks
        #: TLS servers: "await" (first bytes not seen), "handshake", "ready"; else "plain"
        self.tls_state = "plain"
        self._wake_loop = wake

    def _wake(self) -> None:
        if len(self.queue) == 1:          # it was empty: the loop may not be watching
            self._wake_loop()


class _LocalClient(Client):
    claims = False

    def __init__(self, port: _LocalPort) -> None:
        super().__init__("serve")
        self.port = port
        self.max_queue = 1 << 16

    def _wake(self) -> None:
        self.port._push(self.queue)


class _LocalPort:
    """A pyserial-like port into the hub: the server's own :class:`Robot` uses it, so the
    server is a client like any other (its requests are routed the same way)."""

    def __init__(self, hub: Hub) -> None:
        self.hub = hub
        self.port = "serve"
        self._buf = bytearray()
        self._cond = threading.Condition()
        self._closed = False
        self.client = _LocalClient(self)
        hub.attach(self.client)

    def _push(self, q: deque[bytes]) -> None:   # hub lock held
        with self._cond:
            while q:
                self._buf += q.popleft()
            self._cond.notify_all()

    @property
    def in_waiting(self) -> int:
        return len(self._buf)

    def read(self, n: int = 1) -> bytes:
        with self._cond:
            self._cond.wait_for(lambda: self._buf or self._closed, timeout=0.05)
            if self._closed:
                raise OSError("the link server closed")
            out = bytes(self._buf[:n])
            del self._buf[:n]
            return out

    def write(self, data: bytes) -> int:
        self.hub.from_client(self.client, bytes(data))
        return len(data)

    def close(self) -> None:
        self.hub.detach(self.client)
        with self._cond:
            self._closed = True
            self._cond.notify_all()


class Server:
    """The serial link, the TCP listener and the hub between them (see the module doc)."""

    def __init__(self, port: str, *, listen: tuple[str, int] = DEFAULT_LISTEN,
                 token: str | None = None, baudrate: int | None = None,
                 log: Callable[[str], None] | None = None,
                 on_param_value: Callable[[Any], None] | None = None,
                 client_queue: int = CLIENT_QUEUE, max_clients: int = MAX_CLIENTS,
                 tls: ssl.SSLContext | None = None) -> None:
        from balbot.host.link import DEFAULT_BAUD

        self.tls = tls
        self.client_queue = client_queue
        self.max_clients = max_clients
        self.port = port
        self.listen = listen
        self.token = check_token(token).encode() if token else None
        self.baudrate = baudrate or DEFAULT_BAUD
        self.log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self.hub = Hub(self._queue_to_robot, on_param_value,
                       robot_room=lambda: self._tx.qsize() < _TX_ROOM, log=self.log)
        self._auth_failures: dict[str, tuple[int, float]] = {}   # peer -> (count, until)
        self.reconnects = 0
        #: A bug that stopped the server (not a missing port: that is retried); the CLI
        #: raises it. None while serving.
        self.error: Exception | None = None
        self._shut = False
        self._ser: Any = None
        self._ser_lock = threading.Lock()
        self._tx: queue.Queue[bytes] = queue.Queue(maxsize=1024)
        self._closed = threading.Event()
        self._sel = selectors.DefaultSelector()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._listener: socket.socket | None = None
        self._threads: list[threading.Thread] = []
        self._local: list[_LocalPort] = []

    # --- life --------------------------------------------------------------------------
    def start(self) -> Server:
        """Open the serial port (PortError as for any command) and start listening."""
        from balbot.host.link import open_port

        self._ser = open_port(self.port, self.baudrate)
        self._ser.write(b"\x00")              # flush whatever half frame the robot holds
        host, port = self.listen
        try:
            family = socket.AF_INET6 if ":" in host else socket.AF_INET
            lst = socket.socket(family, socket.SOCK_STREAM)
            lst.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            lst.bind((host, port))
            lst.listen(16)
        except OSError as exc:
            self._ser.close()
            raise BalbotError(f"cannot listen on {host}:{port}: {exc.strerror or exc}"
                              + ("; is another balbot serve running? pick another with "
                                 "--listen HOST:PORT" if "in use" in str(exc) else "")) \
                from None
        lst.setblocking(False)
        self._listener = lst
        self._sel.register(lst, selectors.EVENT_READ, "listen")
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        for target, name in ((self._serial_loop, "serve-serial-rx"),
                             (self._writer_loop, "serve-serial-tx"),
                             (self._net_loop, "serve-net")):
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            self._threads.append(th)
        return self

    @property
    def address(self) -> tuple[str, int]:
        assert self._listener is not None
        host, port = self._listener.getsockname()[:2]
        return host, port

    @property
    def url(self) -> str:
        host, port = self.address
        scheme = "tls" if self.tls is not None else "socket"
        return f"{scheme}://{f'[{host}]' if ':' in host else host}:{port}"

    def local_robot(self, timeout: float = 2.0) -> Any:
        """A :class:`host.link.Robot` on the hub, handshaken (spec checked)."""
        from balbot.host.link import Robot

        lp = _LocalPort(self.hub)
        self._local.append(lp)
        robot = Robot(lp, name=self.port)
        try:
            robot.handshake(timeout)
        except BaseException:
            robot.close()
            raise
        return robot

    def close(self) -> None:
        if self._shut:
            return
        self._shut = True
        self._closed.set()
        self._wakeup()
        for lp in self._local:
            lp.close()
        for th in self._threads:
            th.join(timeout=2.0)
        with self.hub.lock:
            clients = [c for c in self.hub.clients if isinstance(c, _TcpClient)]
        for c in clients:
            self._drop_client(c, "server stopping")
        with self._ser_lock:
            if self._ser is not None:
                try:
                    self._ser.close()
                except Exception:  # noqa: BLE001 - a vanished port is closed enough
                    pass
                self._ser = None
        if self._listener is not None:
            self._listener.close()
        self._wake_r.close()
        self._wake_w.close()
        self._sel.close()

    def __enter__(self) -> Server:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- serial side -------------------------------------------------------------------------
    def _queue_to_robot(self, data: bytes) -> bool:
        try:
            self._tx.put_nowait(data)
            return True
        except queue.Full:
            return False

    def _writer_loop(self) -> None:
        while not self._closed.is_set():
            try:
                data = self._tx.get(timeout=0.02)
            except queue.Empty:
                self.hub.pump()              # holds that ended by time (a lost ack)
                continue
            with self._ser_lock:
                ser = self._ser
            if ser is None:
                continue
            try:
                ser.write(data)
            except Exception:  # noqa: BLE001 - the reader notices and reconnects
                pass
            if self._tx.qsize() < _TX_ROOM // 2:
                self.hub.pump()

    def _serial_loop(self) -> None:
        try:
            self._serial_rx()
        except Exception as exc:  # noqa: BLE001 - a bug: stop loudly, not silently
            self._fail(exc)

    def _fail(self, exc: Exception) -> None:
        """Stop every loop and say why, traceback included; ``error`` keeps it (the
        CLI raises it); close() still tidies up."""
        self.error = exc
        self.log("serve: stopping on an internal error:\n"
                 + "".join(traceback.format_exception(exc)).rstrip())
        self.hub.robot_reset(up=False)
        self.hub.broadcast_log("error", "serve: internal error, stopping")
        self._closed.set()
        self._wakeup()

    def _serial_rx(self) -> None:
        from balbot.host.link import open_port

        while not self._closed.is_set():
            with self._ser_lock:
                ser = self._ser
            if ser is None:
                try:
                    ser = open_port(self.port, self.baudrate)
                except OSError:   # PortError, serial.SerialException: not there (yet)
                    self._closed.wait(_RECONNECT_S)
                    continue
                try:
                    ser.write(b"\x00")
                except OSError:   # gone again at once: closed, or the retry finds it busy
                    ser.close()
                    self._closed.wait(_RECONNECT_S)
                    continue
                with self._ser_lock:
                    self._ser = ser
                self.hub.robot_reset(up=True)
                self.reconnects += 1
                self.log(f"robot link back on {self.port}")
                self.hub.broadcast_log("info", "serve: robot link back")
            try:
                data = ser.read(max(1, getattr(ser, "in_waiting", 0) or 0))
            except Exception as exc:  # noqa: BLE001 - any failure: the board went away
                if self._closed.is_set():
                    return
                self.log(f"robot link lost on {self.port} ({exc}); reconnecting")
                self.hub.robot_reset(up=False)
                self.hub.broadcast_log("warn", "serve: robot link lost, reconnecting")
                with self._ser_lock:
                    self._ser = None
                try:
                    ser.close()
                except Exception:  # noqa: BLE001
                    pass
                continue
            if data:
                self.hub.from_robot(data)

    # --- network side --------------------------------------------------------------------
    def _wakeup(self) -> None:
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def _net_loop(self) -> None:
        while not self._closed.is_set():
            try:
                events = self._sel.select(timeout=self._next_timer())
            except OSError:
                return
            for key, mask in events:
                if key.data == "listen":
                    self._accept()
                elif key.data == "wake":
                    try:
                        while self._wake_r.recv(4096):
                            pass
                    except OSError:
                        pass
                else:
                    client: _TcpClient = key.data
                    if mask & selectors.EVENT_READ:
                        self._readable(client)
            self._flush_all()
            self._expire_greetings()

    def _accept(self) -> None:
        assert self._listener is not None
        try:
            sock, addr = self._listener.accept()
        except OSError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if _SNDBUF:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _SNDBUF)
        client = _TcpClient(sock, addr, self._wakeup, greeting=True,
                            max_queue=self.client_queue)
        if self.tls is not None:
            client.tls_state = "await"
        self._sel.register(sock, selectors.EVENT_READ, client)
        live = sum(1 for k in self._sel.get_map().values()
                   if isinstance(k.data, _TcpClient) and k.data.closing_at is None)
        if live > self.max_clients:
            # refused at its first bytes: pyserial's socket:// discards what arrives while
            # it opens, so an answer sent now could go unread
            client.over_cap = True
            return
        self.log(f"client {client.name} connected")

    def _readable(self, client: _TcpClient) -> None:
        if client.tls_state != "plain" and client.closing_at is None and \
                not self._tls_step(client):
            return
        try:
            data = client.sock.recv(65536)
            # TLS: decrypted bytes buffered in the SSL object wake no select
            while client.tls_state == "ready" and client.sock.pending():
                data += client.sock.recv(client.sock.pending())
        except (BlockingIOError, ssl.SSLWantReadError, ssl.SSLWantWriteError):
            return
        except OSError:
            data = b""
        if client.closing_at is not None:       # refused: drain until it hangs up
            if not data:
                self._drop_client(client, "refused")
            return
        if not data:
            self._drop_client(client, "disconnected")
            return
        if client.over_cap:
            self._refuse(client, f"too many clients ({self.max_clients}; serve "
                         "--max-clients N)")
        elif client.auth_check is not None:     # its token is being checked: later
            client.inbuf += data
        elif client.greeting:
            self._greet(client, data)
        else:
            self.hub.from_client(client, data)

    def _tls_step(self, client: _TcpClient) -> bool:
        """Advance a TLS connection: True once application data may be read."""
        if client.tls_state == "await":
            try:
                first = client.sock.recv(1, socket.MSG_PEEK)
            except BlockingIOError:
                return False
            except OSError:
                first = b""
            if not first:
                self._drop_client(client, "disconnected")
                return False
            if first[0] != 0x16:                 # not a TLS handshake record
                self._refuse(client, "this link server speaks TLS: connect to "
                             + self.url.split("//", 1)[0] + "//HOST:PORT")
                return False
            assert self.tls is not None
            self._sel.unregister(client.sock)    # the wrapped socket takes over its fd
            client.sock = self.tls.wrap_socket(client.sock, server_side=True,
                                               do_handshake_on_connect=False)
            self._sel.register(client.sock, selectors.EVENT_READ, client)
            client.tls_state = "handshake"
        if client.tls_state == "handshake":
            try:
                client.sock.do_handshake()
            except (ssl.SSLWantReadError, ssl.SSLWantWriteError):
                return False
            except OSError as exc:
                self.log(f"client {client.name}: TLS handshake failed: {exc}")
                self._drop_client(client, "TLS handshake failed")
                return False
            client.tls_state = "ready"
        return True

    def _greet(self, client: _TcpClient, data: bytes) -> None:
        """Preamble lines (``BALBOT-AUTH <token>``, ``BALBOT-TAKE-CONTROL``), each answered
        ``OK``; nothing reaches the hub (the robot) before the token passed."""
        buf = client.inbuf + data
        client.inbuf = b""
        while buf:
            n = min(len(buf), len(_PREAMBLE))
            if buf[:n] != _PREAMBLE[:n]:          # not a preamble: plain protocol bytes
                if _HTTP_METHOD_SO_FAR.fullmatch(buf):
                    client.inbuf = buf            # "PO": wait for the rest of the word
                    return
                if _HTTP_METHOD.match(buf):
                    self._refuse(client, "an HTTP request (a web page, a proxy): only balbot "
                                 "clients may use the link; Foxglove is on serve --foxglove")
                    return
                if self.token is not None and not client.authed:
                    self._refuse(client, "this link server needs a token: give it with "
                                 "BALBOT_TOKEN or --token-file")
                    return
                self._activate(client, buf)
                return
            if b"\n" not in buf:
                if len(buf) > 512:
                    self._refuse(client, "preamble too long")
                else:
                    client.inbuf = buf
                return
            line, buf = buf.split(b"\n", 1)
            line = line.rstrip(b"\r")
            if line.startswith(AUTH_PREFIX):
                if self.token is None:
                    client.authed = True          # no token needed: any is fine
                    self._send_now(client, AUTH_OK)
                    continue
                client.inbuf = buf
                self._check_token(client, line[len(AUTH_PREFIX):].strip(), checked=False)
                return
            if line == TAKE_CONTROL_LINE:
                if self.token is not None and not client.authed:
                    self._refuse(client, "this link server needs a token first")
                    return
                client.take_control = True
                self._send_now(client, AUTH_OK)
                continue
            self._refuse(client, f"unknown preamble {line[:40].decode(errors='replace')!r}")
            return

    def _token_ok(self, given: bytes) -> bool:
        # Digests of equal length: the comparison's time says nothing about the token's.
        assert self.token is not None
        return hmac.compare_digest(hashlib.sha256(given).digest(),
                                   hashlib.sha256(self.token).digest())

    def _check_token(self, client: _TcpClient, given: bytes, checked: bool) -> None:
        """A token from ``client``: while its peer address serves a delay for wrong
        tokens the check waits; a wrong one doubles that peer's delay (up to
        _AUTH_DELAY_MAX_S) and is refused when it ends: guessing is slow, in parallel
        connections too."""
        now = time.monotonic()
        count, until = self._auth_failures.get(client.peer, (0, 0.0))
        if not checked and now < until:
            client.auth_check = (given, until, False)
            return
        if not checked and self._token_ok(given):
            self._auth_failures.pop(client.peer, None)
            client.auth_check = None
            client.authed = True
            self._send_now(client, AUTH_OK)
            rest, client.inbuf = client.inbuf, b""
            if rest:
                self._greet(client, rest)
            return
        if not checked:
            count += 1
            until = now + min(_AUTH_DELAY_S * 2 ** (count - 1), _AUTH_DELAY_MAX_S)
            self._auth_failures[client.peer] = (count, until)
            self.log(f"client {client.name}: wrong token ({count} from {client.peer})")
            client.auth_check = (given, until, True)
            return
        client.auth_check = None
        self._refuse(client, "wrong token (BALBOT_TOKEN / --token-file)")

    def _activate(self, client: _TcpClient, rest: bytes) -> None:
        client.greeting = False
        client.inbuf = b""
        self.hub.attach(client)
        if client.take_control:
            self.hub.take_control(client)
        if rest:
            self.hub.from_client(client, rest)

    def _refuse(self, client: _TcpClient, why: str) -> None:
        self.log(f"client {client.name} refused: {why}")
        self._send_now(client, b"REFUSED " + why.encode() + b"\n")
        try:
            client.sock.shutdown(socket.SHUT_WR)  # FIN after the line, not a reset
        except OSError:
            pass
        client.greeting = False
        client.closing_at = time.monotonic()

    def _send_now(self, client: _TcpClient, data: bytes) -> None:
        if client.tls_state == "handshake":
            return                              # no channel to say it on yet: just close
        try:
            client.sock.send(data)
        except OSError:
            pass

    def _expire_greetings(self) -> None:
        now = time.monotonic()
        for key in list(self._sel.get_map().values()):
            c = key.data
            if not isinstance(c, _TcpClient):
                continue
            if c.closing_at is not None:
                if now - c.closing_at > 1.0:
                    self._drop_client(c, "refused")
            elif c.auth_check is not None:
                if now >= c.auth_check[1]:
                    self._check_token(c, c.auth_check[0], checked=c.auth_check[2])
            elif c.greeting and not c.authed and now - c.connected > _GREETING_S:
                self._refuse(c, f"nothing sent within {_GREETING_S:g} s"
                             + (" (no token)" if self.token is not None else ""))
        for peer in [p for p, (_, t) in self._auth_failures.items() if now - t > 600.0]:
            del self._auth_failures[peer]

    def _next_timer(self) -> float:
        """Seconds until a token check is due (the select's timeout), at most 0.5."""
        due = [k.data.auth_check[1] for k in self._sel.get_map().values()
               if isinstance(k.data, _TcpClient) and k.data.auth_check is not None]
        return max(0.0, min([0.5, *(t - time.monotonic() for t in due)]))

    def _flush_all(self) -> None:
        with self.hub.lock:
            clients = [c for c in self.hub.clients if isinstance(c, _TcpClient)]
        for c in clients:
            self._flush(c)

    def _flush(self, client: _TcpClient) -> None:
        while True:
            if not client.partial:
                with self.hub.lock:
                    if not client.queue:
                        break
                    chunk = []
                    while client.queue and len(chunk) < 64:
                        chunk.append(client.queue.popleft())
                client.partial = b"".join(chunk)
            try:
                sent = client.sock.send(client.partial)
            except (BlockingIOError, ssl.SSLWantReadError, ssl.SSLWantWriteError):
                sent = 0                        # TLS: retried with the same bytes
            except OSError:
                self._drop_client(client, "connection lost")
                return
            client.partial = client.partial[sent:]
            if client.partial:                  # its socket buffer is full: try later
                self._watch(client, write=True)
                return
        self._watch(client, write=False)

    def _watch(self, client: _TcpClient, write: bool) -> None:
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if write else 0)
        try:
            if self._sel.get_key(client.sock).events != events:
                self._sel.modify(client.sock, events, client)
        except (KeyError, ValueError, OSError):
            pass

    def _drop_client(self, client: _TcpClient, why: str) -> None:
        try:
            self._sel.unregister(client.sock)
        except (KeyError, ValueError, OSError):
            pass
        was_attached = client in self.hub.clients
        self.hub.detach(client)
        client.sock.close()
        if was_attached:
            self.log(f"client {client.name} left ({why}): {client.delivered} frames to it, "
                     f"{client.dropped} dropped for a full queue, {client.limited} beyond "
                     f"its limits, {client.refused} commands refused (not in control)")
