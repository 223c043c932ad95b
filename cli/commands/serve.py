"""`balbot serve --port P [--listen HOST:PORT] [--foxglove [HOST:PORT]] [--record F.mcap]`:
own the robot's serial link and share it. Prints `listening: socket://HOST:PORT`; every
command that takes --port then works with that URL, any number at once (telemetry to all,
replies to the one that asked). Reconnects when the board resets or the port comes back.

Loopback only unless --listen names another address, and then only with a shared token
(--token or BALBOT_TOKEN, given to the clients the same way): a robot anyone on the network
could drive is a hazard. --foxglove publishes the telemetry and the parameter table live for
Foxglove (3D, plots); it lets in native clients (no Origin header), pages of loopback origins,
the Foxglove app (https://app.foxglove.dev) and the origins of --foxglove-origin; with a token
(required beyond loopback) only clients that give it (ws://HOST:PORT/?token=TOKEN). Parameter
writes from Foxglove only with --foxglove-write (bounds checked as by `param set`)."""

from __future__ import annotations

import argparse
import json
import os
import secrets
import sys
import threading
import time
from typing import Any

from balbot.cli.commands.info import positive_float
from balbot.cli.commands.telemetry import add_record_argument
from balbot.host.errors import BalbotError, NoAnswerError, SpecMismatchError

FOXGLOVE_DEFAULT = "127.0.0.1:8765"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from balbot.host.server import DEFAULT_LISTEN, MAX_CLIENTS

    p = subparsers.add_parser("serve", help="share one robot link with many tools (TCP, "
                              "Foxglove, MCAP)", description=__doc__,
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--port", default=None,
                   help="the robot's serial port or pyserial URL (default: the one OpenCR "
                        "plugged in)")
    p.add_argument("--timeout", type=positive_float, default=2.0,
                   help="seconds to wait for the robot's answer")
    p.add_argument("--listen", default=f"{DEFAULT_LISTEN[0]}:{DEFAULT_LISTEN[1]}",
                   metavar="HOST:PORT", help="where clients connect (port 0: any free one)")
    p.add_argument("--token", default=None,
                   help="shared token clients must present (default: $BALBOT_TOKEN); "
                        "required beyond loopback; shows in ps: prefer BALBOT_TOKEN or "
                        "--token-file")
    p.add_argument("--token-file", default=None, metavar="FILE",
                   help="read the shared token from FILE (its first line)")
    p.add_argument("--max-clients", type=int, default=MAX_CLIENTS, metavar="N",
                   help="connections at once; more are refused")
    p.add_argument("--tls-cert", default=None, metavar="FILE",
                   help="serve TLS (clients use tls://HOST:PORT and BALBOT_TLS_CA=FILE "
                        "for a self-signed one) with this PEM certificate chain")
    p.add_argument("--tls-key", default=None, metavar="FILE",
                   help="its private key (default: in the --tls-cert file)")
    p.add_argument("--foxglove", nargs="?", const=FOXGLOVE_DEFAULT, default=None,
                   metavar="HOST:PORT", help=f"Foxglove WebSocket server (bare: "
                   f"{FOXGLOVE_DEFAULT}); clients must offer the foxglove.sdk.v1 subprotocol")
    p.add_argument("--foxglove-origin", action="append", default=[], metavar="ORIGIN",
                   help="another web origin (SCHEME://HOST[:PORT]) allowed on the Foxglove "
                        "server, besides loopback pages and https://app.foxglove.dev "
                        "(repeatable)")
    p.add_argument("--foxglove-write", action="store_true",
                   help="let Foxglove clients set parameters (bounds checked as by "
                        "`param set`); without it Foxglove is read-only")
    add_record_argument(p)
    p.set_defaults(func=run)


PARAMETERS_TOPIC = "/balbot/parameters"
#: The parameter name of the gate's claim (a getParameters the gate sends for each client it
#: let in, with a fresh secret as request id): only SDK clients so claimed may set.
CLAIM = "balbot.gate"


class _Parameters:
    """The Foxglove server's listener: the robot's live parameter table (through the hub,
    like any client's param get/set) on the parameter panel and on the PARAMETERS_TOPIC
    channel (sent to each new subscriber and on every change). Writes only when not
    ``read_only`` (`--foxglove-write`), through Robot.param_set's bounds, as `param set`."""

    def __init__(self, robot: Any, params: list[Any], read_only: bool) -> None:
        self.robot, self.read_only = robot, read_only
        self.values = {p.name: p for p in params}
        self.server: Any = None
        self.channel: Any = None
        self.gated = False            # True once a gate claims its clients (serve does)
        self._claims: set[str] = set()
        self._through_gate: set[int] = set()
        self._lock = threading.Lock()

    def claim_frame(self) -> bytes:
        """The frame the gate sends for a client it let in (Guard.after_handshake): an
        SDK client that connects around the gate (a local process on the SDK's own port)
        has no claim and cannot set."""
        from balbot.host.foxglove_guard import client_text_frame

        nonce = secrets.token_hex(16)
        with self._lock:
            self._claims.add(nonce)
            self.gated = True
        return client_text_frame(json.dumps({"op": "getParameters", "parameterNames": [CLAIM],
                                             "id": nonce}))

    def table_schema(self) -> dict[str, Any]:
        return {"title": "balbot.Parameters", "type": "object",
                "description": "the robot's live parameter table",
                "properties": {n: {"type": "number",
                                   "description": f"bounds [{p.min:g}, {p.max:g}]"}
                               for n, p in self.values.items()}}

    def publish_table(self) -> None:
        if self.channel is not None:
            self.channel.log({n: float(p.value) for n, p in self.values.items()})

    def on_subscribe(self, client: Any, channel: Any) -> None:  # noqa: ARG002 (SDK listener)
        if channel.topic == PARAMETERS_TOPIC:
            self.publish_table()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        pass

    def _param(self, name: str) -> Any:
        import foxglove
        return foxglove.Parameter(name, value=float(self.values[name].value))

    def on_get_parameters(self, client: Any, param_names: list[str],
                          request_id: str | None = None,  # noqa: ARG002 (SDK listener)
                          ) -> list[Any]:
        if param_names == [CLAIM]:
            with self._lock:
                if request_id in self._claims:
                    self._claims.discard(request_id)
                    self._through_gate.add(client.id)
            return []
        names = param_names or list(self.values)
        return [self._param(n) for n in names if n in self.values]

    def on_set_parameters(self, client: Any, parameters: list[Any],
                          request_id: str | None = None) -> list[Any]:  # noqa: ARG002
        from balbot.host.param_file import parse_value

        out = []
        for prm in parameters:
            if prm.name not in self.values:
                continue
            with self._lock:
                around = self.gated and client.id not in self._through_gate
            if self.read_only:
                self._refused(f"foxglove: {prm.name} not set: read-only (serve "
                              "--foxglove-write allows it)")
            elif around:
                self._refused(f"foxglove: {prm.name} not set: client {client.id} did not "
                              "come through the gate")
            else:
                try:
                    value = parse_value(prm.name, prm.get_value())
                    self.values[prm.name] = self.robot.param_set(prm.name, value)
                    self.publish_table()
                except (BalbotError, TypeError, ValueError) as exc:
                    self._refused(f"foxglove: {prm.name} not set: {exc}")
            out.append(self._param(prm.name))
        return out

    def _refused(self, why: str) -> None:
        """On serve's stderr and in the Foxglove app's problems list."""
        print(why, file=sys.stderr, flush=True)
        if self.server is not None:
            from foxglove import StatusLevel
            try:
                self.server.publish_status(why, StatusLevel.Warning)
            except Exception:  # noqa: BLE001 - a view, never worth stopping the link for
                pass

    def seen(self, pv: Any) -> None:
        """A param_value any client caused: the panel shows the robot's value."""
        from balbot.host.link import ParamInfo

        self.values[pv.name] = ParamInfo(pv.id, pv.name, pv.value, pv.min, pv.max)
        self.publish_table()
        if self.server is not None:
            try:
                self.server.publish_parameter_values([self._param(pv.name)])
            except Exception:  # noqa: BLE001 - a view, never worth stopping the link for
                pass


def _tls_context(cert: str | None, key: str | None) -> Any:
    """The server side of TLS 1.2+ from PEM files, or None (a one-line error when bad)."""
    import ssl

    if cert is None:
        if key is not None:
            raise BalbotError("--tls-key needs --tls-cert")
        return None
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    try:
        ctx.load_cert_chain(cert, key)
    except ssl.SSLError as exc:
        raise BalbotError(f"--tls-cert {cert}: not a PEM certificate and matching key "
                          f"({exc.reason or exc})") from None
    except OSError as exc:
        raise BalbotError(f"cannot read --tls-cert/--tls-key: {exc.strerror or exc}") from None
    return ctx


def run(args: argparse.Namespace) -> int:
    from balbot.host.link import default_port
    from balbot.host.recording import (
        Recording,
        check_writable,
        host_identity,
        identity,
        open_recorder,
        param_table,
    )
    from balbot.host.serve_auth import is_loopback, parse_address
    from balbot.host.server import DEFAULT_LISTEN, Server

    listen = parse_address(args.listen, DEFAULT_LISTEN[1])
    from balbot.cli.main import read_token_file
    from balbot.host.serve_auth import check_token

    if args.token and not args.token_file:
        print("warning: --token shows in ps to every user of this machine: use "
              "BALBOT_TOKEN or --token-file", file=sys.stderr)
    token = (read_token_file(args.token_file) if args.token_file else
             args.token or os.environ.get("BALBOT_TOKEN") or None)
    if token is not None:
        check_token(token)
    if args.max_clients < 1:
        raise BalbotError("--max-clients must be at least 1")
    tls = _tls_context(args.tls_cert, args.tls_key)
    fox = parse_address(args.foxglove, 8765) if args.foxglove else None
    for host in [listen[0]] + ([fox[0]] if fox else []):
        if not is_loopback(host) and not token:
            raise BalbotError(f"listening on {host} (beyond loopback) needs a shared token: "
                              "set BALBOT_TOKEN or give --token-file, and the same to the "
                              "clients")
    if not is_loopback(listen[0]) and tls is None:
        print(f"warning: {listen[0]} is beyond loopback and the link is plain TCP: the "
              "token and all traffic can be read on the way; --tls-cert, or keep serve on "
              "loopback and tunnel it (ssh -L, README)", file=sys.stderr)
    from balbot.host.foxglove_guard import normalize_origin
    origins = [normalize_origin(o) for o in args.foxglove_origin]   # typos before any work
    if args.record:
        check_writable(args.record)
    params_view: _Parameters | None = None
    server = Server(default_port(args.port), listen=listen, token=token,
                    max_clients=args.max_clients, tls=tls,
                    on_param_value=lambda pv: params_view.seen(pv) if params_view else None)
    server.start()
    robot = recording = fserver = guard = None
    try:
        robot = server.local_robot(args.timeout)
        try:
            params = robot.param_list(timeout=max(args.timeout, 2.0))
        except NoAnswerError as exc:
            print(f"warning: no parameter table ({exc})", file=sys.stderr)
            params = []
        print(f"listening: {server.url}", flush=True)
        publisher = stamper = None
        if fox is not None:
            import foxglove
            from balbot.host.foxglove_channels import Publisher, Stamper
            from balbot.host.foxglove_guard import Guard, start_behind
            from foxglove.websocket import Capability

            view = params_view = _Parameters(robot, params, not args.foxglove_write)
            ctx = foxglove.Context()
            publisher, stamper = Publisher(ctx), Stamper()
            view.channel = foxglove.Channel(PARAMETERS_TOPIC, schema=view.table_schema(),
                                            context=ctx)
            # the Parameters capability is get and set: advertised only when sets are
            # honoured (the SDK then refuses both: the table is on PARAMETERS_TOPIC)
            caps = [Capability.Parameters] if args.foxglove_write else []
            fserver, up_host, up_port = start_behind(
                lambda h, p: foxglove.start_server(name="balbot", host=h, port=p,
                                                   context=ctx, server_listener=view,
                                                   capabilities=caps))
            params_view.server = fserver
            guard = Guard(fox, (up_host, up_port), origins=origins, token=server.token,
                          after_handshake=view.claim_frame if args.foxglove_write else None
                          ).start()
            print(f"foxglove: ws://{f'[{fox[0]}]' if ':' in fox[0] else fox[0]}:{guard.port}",
                  flush=True)
            if not args.foxglove_write:
                print("foxglove: read-only (serve --foxglove-write lets Foxglove set "
                      "parameters)", file=sys.stderr, flush=True)
        if args.record:
            meta = {"host": host_identity(), "robot": identity(robot.info, server.port),
                    "parameters": param_table(params)}
            recording = Recording(robot, open_recorder(args.record, metadata=meta))
        _serve(server, robot, publisher, stamper, args.timeout)
    except KeyboardInterrupt:
        pass
    finally:
        if guard is not None:
            guard.close()
        if fserver is not None:
            fserver.stop()
        try:
            if recording is not None:
                recording.close()
                print(f"recorded {recording.frames} frames to {args.record}", file=sys.stderr)
        finally:
            if robot is not None:
                robot.close()
            server.close()
    return 0


def _serve(server: Any, robot: Any, publisher: Any, stamper: Any, timeout: float) -> None:
    """Until Ctrl-C / SIGTERM or a bug that stopped the server: publish telemetry; after a
    reconnect, handshake again (a different firmware may have been flashed meanwhile:
    then stop)."""
    seen_reconnects = server.reconnects
    while True:
        if server.error is not None:      # a bug (traceback in the server's log): exit 1
            raise server.error
        tel = robot.read_telemetry(timeout=0.5)
        if tel is not None and publisher is not None:
            st = stamper.stamp(tel)
            publisher.publish(st, int(st["unix_time"] * 1e9))
        if server.reconnects != seen_reconnects:
            try:
                robot.handshake(timeout)
                seen_reconnects = server.reconnects
            except SpecMismatchError:
                raise
            except NoAnswerError:
                time.sleep(0.2)       # the board may still be booting: ask again
