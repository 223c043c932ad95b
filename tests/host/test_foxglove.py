"""`balbot serve --foxglove` against the fake robot, with real WebSocket clients (the
`websockets` package, as a browser page or the Foxglove app would connect): who may read,
who may write, with what bounds, and the server's channels. The fake robot sends telemetry
only when told, so every assertion counts messages; waits are hang guards only."""

from __future__ import annotations

import asyncio
import json
import os
import select
import socket
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import websockets
from balbot.common import protocol as P
from balbot.host import foxglove_guard as G
from websockets.exceptions import InvalidStatus

from tests.host.fake_robot import FakeRobot

CLI = [sys.executable, "-m", "balbot.cli.main"]
SUB = ["foxglove.sdk.v1"]
GUARD_S = 30.0
APP = "https://app.foxglove.dev"
EVIL = "http://evil.example"
#: The safety section of codegen/robot.toml, read from the file (not through the code)
SAFETY = tomllib.loads((Path(__file__).parents[2] / "codegen" / "robot.toml").read_text()
                       )["safety"]


def _bounds(name: str) -> tuple[float, float]:
    return float(SAFETY[name]["min"]), float(SAFETY[name]["max"])


# --- the allow-list on its own -----------------------------------------------------------
@pytest.mark.parametrize("origin, allowed", [
    (None, True),                                   # native client: no Origin header
    ("http://localhost:3000", True), ("https://127.0.0.1", True), ("http://[::1]:8080", True),
    ("https://app.foxglove.dev", True), ("https://APP.foxglove.dev:443", True),
    ("http://app.foxglove.dev", False),             # not the app's scheme
    ("https://app.foxglove.dev.evil.example", False), ("https://evil.example", False),
    ("http://evil.example", False), ("null", False), ("http://localhost.evil.example", False),
    ("http://127.0.0.2", False), ("garbage", False), ("", False)])
def test_the_origin_allow_list(origin: str | None, allowed: bool) -> None:
    assert G.origin_allowed(origin) is allowed


def test_a_given_origin_is_allowed_and_nothing_else() -> None:
    extra = {G.normalize_origin("HTTP://Lab.example:8080/")}
    assert extra == {"http://lab.example:8080"}
    assert G.origin_allowed("http://lab.example:8080", extra)
    assert not G.origin_allowed("http://lab.example:8081", extra)
    assert not G.origin_allowed("https://lab.example:8080", extra)


def test_the_token_is_taken_from_the_url_or_the_bearer_header() -> None:
    tok = b"x" * 32
    assert G.refusal("/?token=" + "x" * 32, {}, token=tok) is None
    assert G.refusal("/", {"authorization": ["Bearer " + "x" * 32]}, token=tok) is None
    assert G.refusal("/", {}, token=tok)[0] == 401
    assert G.refusal("/?token=y", {}, token=tok)[0] == 401
    # the origin check comes first: a right token does not let a foreign page in
    assert G.refusal("/?token=" + "x" * 32, {"origin": [EVIL]}, token=tok)[0] == 403
    assert G.refusal("/", {"origin": [APP, EVIL]})[0] == 403


def test_bad_origin_arguments_are_one_line() -> None:
    for bad in ("app.foxglove.dev", "https://x.example/path", "https://x.example/?q=1"):
        with pytest.raises(G.BalbotError, match="SCHEME://HOST"):
            G.normalize_origin(bad)


# --- serve, with clients ---------------------------------------------------------------
@pytest.fixture
def fake() -> Iterator[FakeRobot]:
    with FakeRobot() as fr:
        yield fr


def _serve(fake: FakeRobot, *extra: str, env: dict[str, str] | None = None
           ) -> tuple[subprocess.Popen, str]:
    p = subprocess.Popen([*CLI, "serve", "--port", fake.port, "--listen", "127.0.0.1:0",
                          *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, **(env or {})})
    assert p.stdout is not None
    lines: dict[str, str] = {}
    deadline = time.monotonic() + 60
    while "foxglove" not in lines:
        r, _, _ = select.select([p.stdout], [], [], max(0.0, deadline - time.monotonic()))
        line = p.stdout.readline() if r else ""
        if not line:
            p.kill()
            raise AssertionError(f"serve did not start: {p.communicate()[1]}")
        key, _, value = line.strip().partition(": ")
        lines[key] = value
    return p, lines["foxglove"]


def _stop(p: subprocess.Popen) -> str:
    p.terminate()
    _, err = p.communicate(timeout=20)
    assert p.returncode == 128 + 15, err
    return err


async def _recv_json(ws: Any, op: str, **match: Any) -> dict:
    while True:
        m = await asyncio.wait_for(ws.recv(), GUARD_S)
        if isinstance(m, str):
            msg = json.loads(m)
            if msg["op"] == op and all(msg.get(k) == v for k, v in match.items()):
                return msg


async def _recv_data(ws: Any, sub_id: int) -> dict:
    """The next messageData of a subscription: opcode 1, u32 id, u64 time, JSON."""
    while True:
        m = await asyncio.wait_for(ws.recv(), GUARD_S)
        if isinstance(m, bytes) and m[0] == 1 and int.from_bytes(m[1:5], "little") == sub_id:
            return json.loads(m[13:])


async def _hello(ws: Any) -> tuple[dict, dict[str, dict]]:
    info = await _recv_json(ws, "serverInfo")
    channels: dict[str, dict] = {}
    while "/balbot/parameters" not in channels or "/balbot/telemetry" not in channels:
        for c in (await _recv_json(ws, "advertise"))["channels"]:
            channels[c["topic"]] = c
    return info, channels


def _values(reply: dict) -> dict[str, float]:
    return {p["name"]: p["value"] for p in reply["parameters"]}


def _param_sets(fake: FakeRobot) -> list[Any]:
    return [m for m in fake.received if isinstance(m, P.ParamSetMsg)]


def _raw_upgrade(url: str, origin: str, then: bytes) -> bytes:
    """A browser-like upgrade request with a setParameters frame right behind it (no wait
    for the answer): what reaches the server before it says no."""
    host, port = url.removeprefix("ws://").rsplit(":", 1)
    with socket.create_connection((host, int(port)), timeout=GUARD_S) as s:
        s.sendall(f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                  "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                  "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n"
                  f"Origin: {origin}\r\n\r\n".encode() + then)
        out = b""
        while True:
            data = s.recv(4096)
            if not data:
                return out
            out += data


def _masked_text(payload: bytes) -> bytes:
    mask = b"\x01\x02\x03\x04"
    assert len(payload) < 126
    return bytes([0x81, 0x80 | len(payload)]) + mask + bytes(
        b ^ mask[i % 4] for i, b in enumerate(payload))


def test_a_page_of_another_origin_can_neither_read_nor_write(fake: FakeRobot) -> None:
    """The issue's attack, with writes enabled: a foreign page's setParameters never
    reaches the robot and it reads nothing; the app's origin and a native client read the
    telemetry and the parameter table and set a parameter within its bounds."""
    serve, url = _serve(fake, "--foxglove", "127.0.0.1:0", "--foxglove-write")
    lo, hi = _bounds("tilt_cutoff_deg")

    async def evil() -> list[int]:
        statuses = []
        for sub in (SUB, ["foxglove.websocket.v1", *SUB]):
            with pytest.raises(InvalidStatus) as exc:
                async with websockets.connect(url, origin=EVIL, subprotocols=sub):
                    pass
            statuses.append(exc.value.response.status_code)
        return statuses

    async def allowed(origin: str | None, name: str, value: float) -> tuple[dict, dict, dict]:
        async with websockets.connect(url, origin=origin, subprotocols=SUB) as ws:
            info, ch = await _hello(ws)
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": ch["/balbot/status"]["id"]},
                {"id": 2, "channelId": ch["/balbot/parameters"]["id"]}]}))
            table = await _recv_data(ws, 2)           # sent to each new subscriber
            fake.send_telemetry(1)
            status = await _recv_data(ws, 1)
            await ws.send(json.dumps({"op": "setParameters", "id": "s", "parameters": [
                {"name": name, "value": value}]}))
            reply = await _recv_json(ws, "parameterValues", id="s")
            return table, status, reply

    try:
        assert asyncio.run(evil()) == [403, 403]
        reply = _raw_upgrade(url, EVIL, _masked_text(json.dumps(
            {"op": "setParameters", "parameters": [{"name": "tilt_cutoff_deg",
                                                    "value": hi}]}).encode()))
        assert reply.startswith(b"HTTP/1.1 403 "), reply
        assert b"serverInfo" not in reply and b"advertise" not in reply
        table, status, app_reply = asyncio.run(allowed(APP, "tilt_cutoff_deg", hi))
        _, _, native_reply = asyncio.run(allowed(None, "host_timeout_ms", 700.0))
        # out of bounds: refused on the host as by `param set`, nothing sent to the robot
        _, _, bad_reply = asyncio.run(allowed(None, "tilt_cutoff_deg", hi + 1.0))
    finally:
        err = _stop(serve)
    sets = _param_sets(fake)
    names = [fake.params[m.id][0] for m in sets]
    assert names == ["tilt_cutoff_deg", "host_timeout_ms"], names   # the allowed two only
    assert table["tilt_cutoff_deg"] == SAFETY["tilt_cutoff_deg"]["value"]
    assert status["battery_V"] == pytest.approx(12.0)             # 12000 mV from the fake
    assert _values(app_reply) == {"tilt_cutoff_deg": hi}
    assert _values(native_reply) == {"host_timeout_ms": 700.0}
    assert _values(bad_reply) == {"tilt_cutoff_deg": hi}                 # unchanged
    assert f"origin {EVIL} may not use this Foxglove server" in err
    assert f"outside its bounds [{lo:g}, {hi:g}]" in err


def test_without_write_no_parameter_capability_and_no_set_reaches_the_robot(
        fake: FakeRobot) -> None:
    """Read-only is the default: the Parameters capability (get and set) is not advertised,
    a setParameters is dropped, the table is still readable on /balbot/parameters; every
    subscription and unsubscription leaves serve's stderr clean."""
    serve, url = _serve(fake, "--foxglove", "127.0.0.1:0")

    async def client() -> tuple[dict, dict, dict]:
        async with websockets.connect(url, origin=APP, subprotocols=SUB) as ws:
            info, ch = await _hello(ws)
            pid = ch["/balbot/parameters"]["id"]
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": pid},
                {"id": 2, "channelId": ch["/balbot/attitude"]["id"]}]}))
            table = await _recv_data(ws, 1)
            await ws.send(json.dumps({"op": "setParameters", "id": "s", "parameters": [
                {"name": "tilt_cutoff_deg", "value": 80.0}]}))
            await ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [1, 2]}))
            # processed in order: the table on a new subscription says the rest was too
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 3, "channelId": pid}]}))
            again = await _recv_data(ws, 3)
            return info, table, again

    try:
        info, table, again = asyncio.run(client())
    finally:
        err = _stop(serve)
    assert "parameters" not in info["capabilities"]
    assert not [c for c in info["capabilities"] if c.startswith("parameters")]
    assert table == again
    assert table["tilt_cutoff_deg"] == SAFETY["tilt_cutoff_deg"]["value"]   # unchanged
    assert len(table) == len(fake.params)
    assert _param_sets(fake) == []
    for word in ("on_subscribe", "on_unsubscribe", "Callback failed", "Error", "Traceback"):
        assert word not in err, err


def test_every_channel_field_carries_its_unit_once(fake: FakeRobot) -> None:
    """Over every JSON channel serve advertises: no field name ends in two unit
    suffixes (``battery_mv_V``, ``loop_time_us_us``)."""
    # the unit endings a field name can have, compound ones first (m_s is m/s)
    units = sorted({"us", "ms", "s", "mv", "v", "m", "deg", "rad", "rpm", "m_s", "deg_s",
                    "rad_s"}, key=len, reverse=True)

    def unit_tail(name: str) -> str | None:
        return next((u for u in units if name.lower().endswith("_" + u)), None)

    serve, url = _serve(fake, "--foxglove", "127.0.0.1:0")

    async def client() -> dict[str, dict]:
        async with websockets.connect(url, subprotocols=SUB) as ws:
            _, ch = await _hello(ws)
            return ch

    try:
        channels = asyncio.run(client())
    finally:
        _stop(serve)
    checked = 0
    for c in channels.values():
        if c["schemaEncoding"] != "jsonschema":
            continue
        for name in json.loads(c["schema"])["properties"]:
            tail = unit_tail(name)
            if tail is not None:
                assert unit_tail(name[:-len(tail) - 1]) is None, (c["topic"], name)
            checked += 1
    status = json.loads(channels["/balbot/status"]["schema"])["properties"]
    assert {"battery_V", "loop_time_us", "setpoint_age_ms"} <= set(status)
    assert checked > 60
    assert unit_tail("battery_mv_V") and unit_tail("battery_mv")       # the check can fail


def test_beyond_loopback_the_token_is_needed(fake: FakeRobot) -> None:
    r = subprocess.run([*CLI, "serve", "--port", fake.port, "--foxglove", "0.0.0.0:0"],
                       capture_output=True, text=True, timeout=60,
                       env={k: v for k, v in os.environ.items() if k != "BALBOT_TOKEN"})
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "token" in r.stderr
    token = "t0ken-" + "z" * 26
    serve, url = _serve(fake, "--foxglove", "0.0.0.0:0", env={"BALBOT_TOKEN": token})
    url = url.replace("0.0.0.0", "127.0.0.1")

    async def status(target: str, origin: str | None = None) -> int | dict:
        try:
            async with websockets.connect(target, origin=origin, subprotocols=SUB) as ws:
                return await _recv_json(ws, "serverInfo")
        except InvalidStatus as exc:
            return exc.response.status_code

    try:
        assert asyncio.run(status(url)) == 401
        assert asyncio.run(status(url + "/?token=wrong")) == 401
        assert asyncio.run(status(url + f"/?token={token}", EVIL)) == 403
        info = asyncio.run(status(url + f"/?token={token}", APP))
    finally:
        _stop(serve)
    assert isinstance(info, dict) and info["name"] == "balbot"


def test_an_older_client_offering_only_the_old_subprotocol_gets_400(fake: FakeRobot) -> None:
    """What README says: foxglove-sdk speaks foxglove.sdk.v1 only."""
    serve, url = _serve(fake, "--foxglove", "127.0.0.1:0")

    async def old() -> int:
        with pytest.raises(InvalidStatus) as exc:
            async with websockets.connect(url, subprotocols=["foxglove.websocket.v1"]):
                pass
        return exc.value.response.status_code

    try:
        assert asyncio.run(old()) == 400
    finally:
        _stop(serve)


def test_a_bad_foxglove_origin_is_one_line_before_any_work() -> None:
    r = subprocess.run([*CLI, "serve", "--port", "/nonexistent/tty", "--foxglove",
                        "--foxglove-origin", "app.foxglove.dev"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "SCHEME://HOST" in r.stderr


def test_the_sdk_listens_where_no_browser_connects() -> None:
    """start_behind's picks: a loopback address and a port of the Fetch standard's bad-port
    table (https://fetch.spec.whatwg.org/#bad-port, the entries above 1023), retried when
    taken."""
    import ipaddress

    fetch_bad_ports = {1719, 1720, 1723, 2049, 3659, 4045, 4190, 5060, 5061, 6000, 6566,
                       6665, 6666, 6667, 6668, 6669, 6679, 6697, 10080}
    tried: list[tuple[str, int]] = []

    def start(host: str, port: int) -> str:
        tried.append((host, port))
        if len(tried) < 5:
            raise RuntimeError("Address already in use")
        return "server"

    assert G.start_behind(start)[0] == "server" and len(tried) == 5
    for host, port in tried:
        assert ipaddress.ip_address(host).is_loopback and port in fetch_bad_ports
    with pytest.raises(G.BalbotError, match="cannot start"):
        G.start_behind(lambda h, p: (_ for _ in ()).throw(RuntimeError("in use")), tries=3)


@pytest.fixture
def upstream() -> Iterator[tuple[socket.socket, list[bytes]]]:
    """A stand-in for the SDK's server: records what reaches it."""
    import threading

    lst = socket.create_server(("127.0.0.1", 0))
    got: list[bytes] = []

    def loop() -> None:
        while True:
            try:
                c, _ = lst.accept()
            except OSError:
                return
            got.append(c.recv(65536))
            c.close()

    threading.Thread(target=loop, daemon=True).start()
    yield lst, got
    lst.close()


def test_a_silent_client_is_closed_and_the_client_cap_holds(
        upstream: tuple[socket.socket, list[bytes]], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(G, "_HEAD_S", 0.2)
    logs: list[str] = []
    guard = G.Guard(("127.0.0.1", 0), upstream[0].getsockname(), log=logs.append,
                    max_clients=1).start()
    try:
        with socket.create_connection(("127.0.0.1", guard.port), timeout=GUARD_S) as idle:
            assert idle.recv(100) == b""           # closed by the guard, nothing sent
        monkeypatch.setattr(G, "_HEAD_S", GUARD_S)  # the holder must not time out here
        with socket.create_connection(("127.0.0.1", guard.port), timeout=GUARD_S) as hold:
            hold.sendall(b"GET / HTTP/1.1\r\nHost: x")          # head not finished yet
            with socket.create_connection(("127.0.0.1", guard.port),
                                          timeout=GUARD_S) as second:
                second.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
                assert second.recv(100).startswith(b"HTTP/1.1 503 ")
    finally:
        guard.close()
    assert upstream[1] == [] and guard.refused == 1
    assert len(logs) == 1 and logs[0].endswith(": more than 1 Foxglove clients at once")


class _Robot:
    """Stands in for host.link.Robot under the Foxglove listener: records the sets."""

    def __init__(self) -> None:
        self.sets: list[tuple[str, float]] = []

    def param_set(self, name: str, value: float) -> Any:
        from balbot.host.link import ParamInfo

        self.sets.append((name, value))
        return ParamInfo(0, name, value, 0.0, 50.0)


def test_a_client_around_the_gate_cannot_set(capfd: pytest.CaptureFixture[str]) -> None:
    """A local process that finds the SDK's own port and connects there directly (no
    browser can: a bad port) reads, but its sets are refused: only clients the gate
    claimed may set, and the gate checks the token."""
    import foxglove
    from balbot.cli.commands.serve import _Parameters
    from balbot.host.link import ParamInfo
    from foxglove.websocket import Capability

    robot = _Robot()
    view = _Parameters(robot, [ParamInfo(0, "k_alpha", 3.0, 0.0, 50.0)], read_only=False)
    ctx = foxglove.Context()
    srv, host, port = G.start_behind(lambda h, p: foxglove.start_server(
        host=h, port=p, context=ctx, server_listener=view,
        capabilities=[Capability.Parameters]))
    view.server = srv
    token = b"k" * 32
    guard = G.Guard(("127.0.0.1", 0), (host, port), token=token,
                    after_handshake=view.claim_frame, log=lambda _: None).start()

    async def set_via(url: str, value: float) -> dict[str, float]:
        async with websockets.connect(url, subprotocols=SUB) as ws:
            await ws.send(json.dumps({"op": "setParameters", "id": "s", "parameters": [
                {"name": "k_alpha", "value": value}]}))
            return _values(await _recv_json(ws, "parameterValues", id="s"))

    try:
        through = asyncio.run(set_via(f"ws://127.0.0.1:{guard.port}/?token={'k' * 32}", 4.0))
        around = asyncio.run(set_via(f"ws://{host}:{port}", 5.0))
    finally:
        guard.close()
        srv.stop()
    assert robot.sets == [("k_alpha", 4.0)]
    assert through == {"k_alpha": 4.0} and around == {"k_alpha": 4.0}
    assert "did not come through the gate" in capfd.readouterr().err
