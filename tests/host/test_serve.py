"""The link server (host/server.py, `balbot serve`) against the fake robot: many clients on
one link, replies to the one that asked, a client that does not read, the token, and a
board that goes away and comes back. Wall-clock waits here are guards only: every
assertion counts frames the fake robot was told to send."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from balbot.common import protocol as P
from balbot.host import serve_hub
from balbot.host import server as server_mod
from balbot.host.errors import PortError
from balbot.host.link import Robot
from balbot.host.server import Server

from tests.host.fake_robot import FakeRobot


def _wait(cond, guard_s: float = 10.0) -> None:
    deadline = time.monotonic() + guard_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met within the guard time")
        time.sleep(0.01)


@pytest.fixture
def fake() -> Iterator[FakeRobot]:
    with FakeRobot() as fr:
        yield fr


@pytest.fixture
def served(fake: FakeRobot) -> Iterator[Server]:
    with Server(fake.port, listen=("127.0.0.1", 0), log=lambda _: None).start() as srv:
        yield srv


def _drain(robot: Robot, n: int, guard_s: float = 10.0) -> list[dict]:
    got: list[dict] = []
    deadline = time.monotonic() + guard_s
    while len(got) < n and time.monotonic() < deadline:
        tel = robot.read_telemetry(timeout=0.1)
        if tel is not None:
            got.append(tel)
    return got


def test_every_client_gets_every_telemetry_frame_in_order(fake: FakeRobot,
                                                          served: Server) -> None:
    with Robot.connect(served.url) as a, Robot.connect(served.url) as b:
        assert a.info.firmware_version == b.info.firmware_version == "fake-1"
        fake.send_telemetry(50)
        for r in (a, b):
            got = _drain(r, 50)
            # the fake stamps frame i with t_us = 20000 i
            assert [t["t_us"] for t in got] == [20000 * i for i in range(50)]
            assert r.stats.seq_gaps == 0       # the other's hello_reply is not a gap


def test_replies_go_to_the_client_that_asked(fake: FakeRobot, served: Server) -> None:
    with Robot.connect(served.url) as a, Robot.connect(served.url) as b:
        assert a.param_set("k_alpha", 3.0).value == 3.0
        assert fake.params[[p[0] for p in fake.params].index("k_alpha")][1] == 3.0
        a.set_mode("balance")
        assert fake.mode == 1
        # b saw neither the ack nor the param_value (routed to a only)
        time.sleep(0.1)
        with b._cond:
            assert [f.name for f in b._replies] == []
        # and b's own request is answered with b's own sequence numbers
        k = b.param_get("k_eta1")
        assert k.name == "k_eta1"


def test_a_nack_reaches_the_asker_with_its_own_seq(fake: FakeRobot, served: Server) -> None:
    from balbot.host.link import CommandRefused

    with Robot.connect(served.url) as a, Robot.connect(served.url) as b:
        fake.mode = 0
        for _ in range(3):                      # a's and b's seqs now differ
            a.send_heartbeat()
        with pytest.raises(CommandRefused, match="balance first"):
            b.set_mode("track")
        assert fake.mode == 0


def test_a_client_that_does_not_read_loses_frames_alone_and_sees_the_gap(
        fake: FakeRobot, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(server_mod, "_SNDBUF", 4096)
    n = 3000
    with Server(fake.port, listen=("127.0.0.1", 0), log=lambda _: None,
                client_queue=100).start() as srv:
        host, port = srv.address
        silent = socket.socket()
        silent.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        silent.connect((host, port))
        good = socket.create_connection((host, port))
        silent.sendall(b"\x00")                 # plain protocol bytes: no token needed
        good.sendall(b"\x00")
        _wait(lambda: len(srv.hub.clients) == 2)
        dec = P.Decoder()
        frames: list[P.Frame] = []
        good.settimeout(5.0)
        # In batches well below the queue: the reading client never has a reason to drop.
        for batch in range(n // 50):
            fake.send_telemetry(50)
            while len(frames) < 50 * (batch + 1):
                frames += dec.feed(good.recv(65536))
        assert [f.msg.t_us for f in frames] == [20000 * (i % 50) for i in range(n)]
        assert [f.seq for f in frames] == [i & 0xFF for i in range(n)]
        (slow,) = [c for c in srv.hub.clients if c.dropped]
        assert slow.dropped > 0
        # Now it reads: every frame either arrives or shows as a sequence gap.
        silent.settimeout(0.5)
        dec2, got = P.Decoder(), []
        try:
            while True:
                data = silent.recv(65536)
                if not data:
                    break
                got += dec2.feed(data)
        except TimeoutError:
            pass
        gaps = sum((b.seq - a.seq - 1) & 0xFF for a, b in zip(got, got[1:], strict=False))
        # (the u8 sequence tells a gap modulo 256; the server's count is exact)
        assert got[0].seq == 0 and gaps > 0 and (len(got) + gaps) % 256 == n % 256
        assert n - len(got) == slow.dropped
        silent.close()
        good.close()


TOKEN = "s3cret-s3cret-s3cret"      # >= MIN_TOKEN (16) characters


def test_a_token_server_refuses_a_client_without_it_before_it_reaches_the_robot(
        fake: FakeRobot, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("BALBOT_TOKEN", raising=False)
    with Server(fake.port, listen=("127.0.0.1", 0), token=TOKEN,
                log=lambda _: None).start() as srv:
        with pytest.raises(PortError, match="refused this client: this link server needs a "
                                             "token"):
            Robot.connect(srv.url, timeout=1.0)
        with pytest.raises(PortError, match="refused this client: wrong token"):
            Robot.connect(srv.url, timeout=1.0, token="guess")
        assert fake.received == []              # nothing of theirs reached the robot
        monkeypatch.setenv("BALBOT_TOKEN", TOKEN)
        with Robot.connect(srv.url) as r:
            assert r.info.firmware_version == "fake-1"
        assert [type(m).__name__ for m in fake.received][:1] == ["HelloMsg"]


def _raw_answer(sock: socket.socket, guard_s: float = 20.0) -> bytes:
    """What the server sends until it closes the connection."""
    sock.settimeout(guard_s)
    out = b""
    while chunk := sock.recv(4096):
        out += chunk
    return out


def test_an_empty_token_is_refused(fake: FakeRobot) -> None:
    with Server(fake.port, listen=("127.0.0.1", 0), token=TOKEN,
                log=lambda _: None).start() as srv:
        for preamble in (b"BALBOT-AUTH \n", b"BALBOT-AUTH   \r\n"):
            with socket.create_connection(srv.address) as raw:
                hello = P.encode(P.HelloMsg(protocol_version=P.PROTOCOL_VERSION,
                                            spec_hash=P.SPEC_HASH), 0)
                raw.sendall(preamble + b"\x00" + hello)
                answer = _raw_answer(raw)
            assert answer.startswith(b"REFUSED wrong token"), answer
        assert fake.received == []


def test_a_short_token_is_refused_at_start(fake: FakeRobot) -> None:
    from balbot.host.errors import BalbotError

    with pytest.raises(BalbotError, match="the token has 15 characters; use at least 16"):
        Server(fake.port, listen=("127.0.0.1", 0), token="x" * 15)
    env = dict(os.environ, BALBOT_TOKEN="short")
    r = subprocess.run([sys.executable, "-m", "balbot.cli.main", "serve", "--port",
                        "/dev/null", "--listen", "0.0.0.0:0"], capture_output=True,
                       text=True, timeout=60, env=env)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "the token has 5 characters; use at least 16" in r.stderr


def test_the_token_comes_from_a_file_and_never_needs_the_command_line(
        fake: FakeRobot, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    from balbot.cli.main import main

    monkeypatch.delenv("BALBOT_TOKEN", raising=False)
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN + "\n")
    token_file.chmod(0o600)
    with Server(fake.port, listen=("127.0.0.1", 0), token=TOKEN,
                log=lambda _: None).start() as srv:
        assert main(["info", "--port", srv.url, "--token-file", str(token_file),
                     "--json"]) == 0
        out = capsys.readouterr()
        assert json.loads(out.out)["firmware_version"] == "fake-1"
        assert "warning" not in out.err                  # 600: only its owner reads it
        token_file.chmod(0o644)                          # readable by every user
        assert main(["info", "--port", srv.url, "--token-file", str(token_file),
                     "--json"]) == 0
        assert f"mode 644): chmod 600 {token_file}" in capsys.readouterr().err
        assert "BALBOT_TOKEN" not in os.environ       # main() left the environment as it was
        assert main(["info", "--port", srv.url, "--token", TOKEN, "--json"]) == 0
        assert "--token shows in ps" in capsys.readouterr().err


def test_wrong_tokens_are_answered_ever_later(fake: FakeRobot,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """Each wrong token from one peer doubles the wait for its refusal (lower bounds only:
    a loaded machine makes them longer, never shorter); the right one still gets in."""
    monkeypatch.setattr(server_mod, "_AUTH_DELAY_S", 0.05)
    with Server(fake.port, listen=("127.0.0.1", 0), token=TOKEN,
                log=lambda _: None).start() as srv:
        waits = []
        for _ in range(5):
            t0 = time.monotonic()
            with socket.create_connection(srv.address) as raw:
                raw.sendall(b"BALBOT-AUTH not-the-token-at-all\n")
                assert _raw_answer(raw).startswith(b"REFUSED wrong token")
            waits.append(time.monotonic() - t0)
        for k, w in enumerate(waits):
            assert w >= 0.05 * 2 ** k * 0.95, waits
        # parallel guesses wait too: the delay is per peer, not per connection
        socks = [socket.create_connection(srv.address) for _ in range(3)]
        t0 = time.monotonic()
        for s in socks:
            s.sendall(b"BALBOT-AUTH still-not-the-token\n")
        for s in socks:
            assert _raw_answer(s).startswith(b"REFUSED wrong token")
            s.close()
        assert time.monotonic() - t0 >= 0.05 * (2 ** 5 + 2 ** 6 + 2 ** 7) * 0.95
        with Robot.connect(srv.url, timeout=5.0, token=TOKEN) as r:
            assert r.info.firmware_version == "fake-1"


def test_an_idle_connection_is_closed_and_clients_are_capped(
        fake: FakeRobot, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(server_mod, "_GREETING_S", 0.3)
    with Server(fake.port, listen=("127.0.0.1", 0), log=lambda _: None,
                max_clients=2).start() as srv:
        with socket.create_connection(srv.address) as idle:
            assert _raw_answer(idle).startswith(b"REFUSED nothing sent within 0.3 s")
        with Robot.connect(srv.url) as a, Robot.connect(srv.url) as b:
            assert a.info and b.info
            with pytest.raises(PortError, match="refused this client: too many clients "
                                                 r"\(2; serve --max-clients N\)"):
                Robot.connect(srv.url, timeout=1.0)
        with Robot.connect(srv.url) as c:               # room again once they left
            assert c.info.firmware_version == "fake-1"


def test_hello_reply_goes_only_to_the_client_that_asked(fake: FakeRobot,
                                                        served: Server) -> None:
    with socket.create_connection(served.address) as other:
        other.sendall(b"\x00")                   # a client that only reads
        _wait(lambda: len(served.hub.clients) == 1)
        with Robot.connect(served.url) as asker:
            assert asker.info.firmware_version == "fake-1"
            fake.send_telemetry(3)
            dec, frames = P.Decoder(), []
            other.settimeout(10.0)
            while sum(f.name == "telemetry" for f in frames) < 3:
                frames += dec.feed(other.recv(65536))
    assert [f.name for f in frames] == ["telemetry"] * 3


def test_one_client_commands_the_others_read(fake: FakeRobot, served: Server) -> None:
    from balbot.host.link import ControlLost, ControlRefused

    with Robot.connect(served.url) as a, Robot.connect(served.url) as b:
        a.set_mode("balance")                     # first to command: a has control
        assert fake.mode == P.Mode.BALANCE
        with pytest.raises(ControlRefused, match="another client has control"):
            b.set_mode("teleop")
        with pytest.raises(ControlRefused):
            b.param_set("k_alpha", 3.0)
        b.send_setpoint(0.3, 0.0)                 # dropped by the server, b is told
        assert b.param_get("k_alpha").name == "k_alpha"     # reading is for everyone
        a.send_heartbeat()
        _wait(lambda: any(isinstance(m, P.HeartbeatMsg) for m in fake.received))
        assert fake.mode == P.Mode.BALANCE
        assert not [m for m in fake.received if isinstance(m, P.SetpointMsg | P.ParamSetMsg)
                    or (isinstance(m, P.ModeMsg) and m.mode == P.Mode.TELEOP)]
        _wait(lambda: any("not in control" in t or "has control" in t for _, _, t in b.logs))
        # --take-control: c commands now; a is told and may not command any more
        with Robot.connect(served.url, take_control=True) as c:
            _wait(lambda: a.control_lost != "")
            assert a.control_lost == "control taken by another client"
            with pytest.raises(ControlLost, match="control taken by another client"):
                a.send_setpoint(0.2, 0.0)
            with pytest.raises(ControlLost):
                a.set_mode("idle")
            c.set_mode("teleop")
            assert fake.mode == P.Mode.TELEOP
        # c left: nobody holds control, the first to command has it
        b.set_mode("balance")
        assert fake.mode == P.Mode.BALANCE


def test_a_request_flood_is_cut_to_the_in_flight_cap_and_the_client_told(
        fake: FakeRobot, served: Server) -> None:
    """README: at most 8 requests per client queued or awaiting their answer. 200 param_get
    in one write reach the robot as 8 (50 at most: the burst); the rest are dropped and the
    flooder hears so; another client is still answered."""
    with socket.create_connection(served.address) as flood:
        frames = b"".join(P.encode(P.ParamGetMsg(id=0), k & 0xFF) for k in range(200))
        flood.sendall(b"\x00" + frames)
        dec, logs = P.Decoder(), []
        flood.settimeout(10.0)
        while not logs:
            logs += [f.msg.text for f in dec.feed(flood.recv(65536)) if f.name == "log"]
        assert logs[0] == "serve: too many requests, dropped"
        with Robot.connect(served.url) as other:
            assert other.param_get("k_alpha").name == "k_alpha"
    gets = [m for m in fake.received if isinstance(m, P.ParamGetMsg) and m.id == 0]
    # 8 when the 2 kB arrive in one read, as they do on loopback; should TCP split them,
    # each read may fill the 8 again, and the burst of 50 requests still caps them
    assert 8 <= len(gets) <= 50, len(gets)
    assert served.hub.stats.rate_limited == 200 - len(gets)


def test_the_hub_holds_a_client_to_8_requests_in_flight_and_50_per_second(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The hub alone on a clock of its own (README: per client 8 requests queued or
    awaiting their answer, 50 requests/s in bursts of 50). 200 param_get in one call pass
    as 8; then one at a time, at one instant, the burst's other 42 pass and no more; a
    second later 50 more."""
    from types import SimpleNamespace

    clock = [1000.0]
    monkeypatch.setattr(serve_hub, "time", SimpleNamespace(monotonic=lambda: clock[0]))
    sent: list[bytes] = []
    hub = serve_hub.Hub(lambda data: sent.append(data) or True)
    client = serve_hub.Client("flooder")
    hub.attach(client)
    get = [P.encode(P.ParamGetMsg(id=0), k & 0xFF) for k in range(200)]
    hub.from_client(client, b"".join(get))
    assert len(sent) == 8 and client.limited == 192
    for k in range(60):                   # one at a time: nothing queued, the rate counts
        hub.from_client(client, get[k])
    assert len(sent) == 50
    clock[0] += 1.0
    for k in range(60):
        hub.from_client(client, get[k])
    assert len(sent) == 100


def test_track_that_loses_control_says_so_and_exits_1(tmp_path: Path) -> None:
    from tests.host.test_track import ClockedRobot

    with ClockedRobot() as fake, Server(fake.port, listen=("127.0.0.1", 0),
                                        log=lambda _: None).start() as srv:
        track = subprocess.Popen([sys.executable, "-m", "balbot.cli.main", "track", "--port",
                                  srv.url, "--trajectory", "line", "--duration", "2000",
                                  "--timeout", "20"], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        try:
            _wait(lambda: fake.mode == P.Mode.TRACK or track.poll() is not None, 60.0)
            refused = subprocess.run([sys.executable, "-m", "balbot.cli.main", "mode",
                                      "teleop", "--port", srv.url, "--timeout", "20"],
                                     capture_output=True, text=True, timeout=120)
            assert refused.returncode == 2, refused.stderr
            assert "another client has control" in refused.stderr
            assert refused.stderr.count("\n") == 1 and fake.mode == P.Mode.TRACK
            taken = subprocess.run([sys.executable, "-m", "balbot.cli.main",
                                    "--take-control", "mode", "teleop", "--port", srv.url,
                                    "--timeout", "20"], capture_output=True, text=True,
                                   timeout=120)
            assert taken.returncode == 0, taken.stderr
            out, err = track.communicate(timeout=120)
        finally:
            if track.poll() is None:
                track.kill()
    assert track.returncode == 1, err
    assert "stopped early: control taken by another client" in err
    assert "Traceback" not in err
    assert fake.mode == P.Mode.TELEOP          # the track did not stop the new driver's robot
    assert json.loads(out)["samples"] > 0


def test_teleop_that_loses_control_exits_2_with_one_line(fake: FakeRobot,
                                                       served: Server) -> None:
    teleop = subprocess.Popen([sys.executable, "-m", "balbot.cli.main", "teleop", "--port",
                               served.url, "--rate", "20"], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait(lambda: fake.mode == P.Mode.TELEOP or teleop.poll() is not None, 60.0)
        assert teleop.poll() is None
        with Robot.connect(served.url, take_control=True) as other:
            other.set_mode("balance")
            _wait(lambda: teleop.poll() is not None, 60.0)  # stdin open: no key says quit
        _, err = teleop.communicate(timeout=60)
    finally:
        if teleop.poll() is None:
            teleop.kill()
    assert teleop.returncode == 2, err
    assert err.count("\n") == 1 and "control taken by another client" in err, err
    assert fake.mode == P.Mode.BALANCE


TLS_DIR = Path(__file__).parent / "tls"          # a self-signed 127.0.0.1 certificate


def test_tls_carries_the_link_and_a_plain_client_is_told_to_use_it(
        fake: FakeRobot, monkeypatch: pytest.MonkeyPatch) -> None:
    import ssl

    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.load_cert_chain(TLS_DIR / "cert.pem", TLS_DIR / "key.pem")
    with Server(fake.port, listen=("127.0.0.1", 0), token=TOKEN, tls=ctx,
                log=lambda _: None).start() as srv:
        assert srv.url.startswith("tls://127.0.0.1:")
        plain = srv.url.replace("tls://", "socket://")
        with pytest.raises(PortError, match="this link server speaks TLS: connect to tls://"):
            Robot.connect(plain, timeout=1.0, token=TOKEN)
        # without the certificate as CA the client refuses the server (no man in the middle)
        monkeypatch.delenv("BALBOT_TLS_CA", raising=False)
        with pytest.raises(PortError, match="CERTIFICATE_VERIFY_FAILED"):
            Robot.connect(srv.url, timeout=1.0, token=TOKEN)
        assert fake.received == []
        monkeypatch.setenv("BALBOT_TLS_CA", str(TLS_DIR / "cert.pem"))
        with pytest.raises(PortError, match="refused this client: wrong token"):
            Robot.connect(srv.url, timeout=1.0, token="x" * 20)
        with Robot.connect(srv.url, token=TOKEN) as a, \
                Robot.connect(srv.url, token=TOKEN) as b:
            assert a.info.firmware_version == "fake-1" == b.info.firmware_version
            fake.send_telemetry(200)
            for r in (a, b):
                got = _drain(r, 200)
                assert [t["seq"] for t in got] == list(range(got[0]["seq"],
                                                             got[0]["seq"] + 200))
            assert a.param_get("k_alpha").name == "k_alpha"
            a.set_mode("balance")
            assert fake.mode == P.Mode.BALANCE


class _Relay:
    """A TCP relay that keeps every byte it passes on (what a listener on the way sees)."""

    def __init__(self, target: tuple[str, int]) -> None:
        import threading

        self.seen = bytearray()
        self.lst = socket.create_server(("127.0.0.1", 0))
        self.address = self.lst.getsockname()[:2]
        self._target = target
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        import threading

        a, _ = self.lst.accept()
        b = socket.create_connection(self._target)

        def pipe(src: socket.socket, dst: socket.socket) -> None:
            try:
                while data := src.recv(65536):
                    self.seen += data
                    dst.sendall(data)
            except OSError:
                pass
            for s in (src, dst):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

        threading.Thread(target=pipe, args=(b, a), daemon=True).start()
        pipe(a, b)


def test_over_tls_the_token_never_crosses_the_network_in_clear(
        fake: FakeRobot, monkeypatch: pytest.MonkeyPatch) -> None:
    import ssl

    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.load_cert_chain(TLS_DIR / "cert.pem", TLS_DIR / "key.pem")
    monkeypatch.setenv("BALBOT_TLS_CA", str(TLS_DIR / "cert.pem"))
    for tls in (None, ctx):
        with Server(fake.port, listen=("127.0.0.1", 0), token=TOKEN, tls=tls,
                    log=lambda _: None).start() as srv:
            relay = _Relay(srv.address)
            scheme = srv.url.split(":", 1)[0]
            with Robot.connect(f"{scheme}://127.0.0.1:{relay.address[1]}", token=TOKEN) as r:
                assert r.info.firmware_version == "fake-1"
            # plain TCP shows it (the relay is a fair witness), TLS does not
            assert (TOKEN.encode() in relay.seen) == (tls is None)
            assert (b"fake-1" in relay.seen) == (tls is None)


def test_serve_tls_cert_end_to_end(fake: FakeRobot) -> None:
    token_env = {**os.environ, "BALBOT_TOKEN": TOKEN}
    serve = subprocess.Popen([sys.executable, "-m", "balbot.cli.main", "serve", "--port",
                              fake.port, "--listen", "127.0.0.1:0", "--tls-cert",
                              str(TLS_DIR / "cert.pem"), "--tls-key", str(TLS_DIR / "key.pem")],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=token_env)
    try:
        assert serve.stdout is not None
        line = serve.stdout.readline()           # guarded by the pytest timeout
        assert line.startswith("listening: tls://127.0.0.1:"), serve.communicate()[1]
        url = line.split(": ", 1)[1].strip()
        r = subprocess.run([sys.executable, "-m", "balbot.cli.main", "info", "--port", url,
                            "--json"], capture_output=True, text=True, timeout=60,
                           env={**token_env, "BALBOT_TLS_CA": str(TLS_DIR / "cert.pem")})
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["firmware_version"] == "fake-1"
    finally:
        serve.terminate()
        _, err = serve.communicate(timeout=20)
    assert "Traceback" not in err and "plain TCP" not in err, err


def test_serve_with_a_bad_tls_certificate_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.pem"
    bad.write_text("not a certificate\n")
    for extra, want in ((["--tls-cert", str(bad)], "not a PEM certificate and matching key"),
                        (["--tls-cert", str(tmp_path / "none.pem")], "cannot read --tls-cert"),
                        (["--tls-key", str(bad)], "--tls-key needs --tls-cert")):
        r = subprocess.run([sys.executable, "-m", "balbot.cli.main", "serve", "--port",
                            "/dev/null", *extra], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert want in r.stderr, r.stderr


def test_the_server_reconnects_when_the_board_comes_back(tmp_path: Path) -> None:
    link = tmp_path / "ttyROBOT"               # like /dev/serial/by-id/...: a symlink
    first = FakeRobot().__enter__()
    os.symlink(first.port, link)
    logs: list[str] = []
    with Server(str(link), listen=("127.0.0.1", 0), log=logs.append).start() as srv:
        with Robot.connect(srv.url) as r:
            first.__exit__(None, None, None)  # unplugged
            _wait(lambda: any("lost" in line for line in logs))
            with FakeRobot() as second:
                second.params[0][1] = 0.125    # a different board answers now
                os.unlink(link)
                os.symlink(second.port, link)
                _wait(lambda: any("back" in line for line in logs))
                r.handshake()
                assert r.param_get(second.params[0][0]).value == 0.125
                second.send_telemetry(5)
                assert len(_drain(r, 5)) == 5
            # the lost/back notices reached the client as robot log lines
            assert [t for _, _, t in r.logs][:1] == ["serve: robot link lost, reconnecting"]


def test_a_bug_in_open_port_stops_the_server_instead_of_being_retried(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Only "the port is not there (yet)" (PortError, OSError) is retried every 0.5 s; a
    TypeError from open_port is a bug: tried once, logged with its traceback, kept in
    ``error``, and the serial thread ends instead of retrying it for ever."""
    from balbot.host import link

    real, calls = link.open_port, []

    def open_port(port: str, *args, **kwargs):
        calls.append(port)
        if len(calls) == 1:                    # the first open (start) works
            return real(port, *args, **kwargs)
        raise TypeError("open_port() bug")

    monkeypatch.setattr(link, "open_port", open_port)
    logs: list[str] = []
    board = FakeRobot().__enter__()
    with Server(board.port, listen=("127.0.0.1", 0), log=logs.append).start() as srv:
        rx = next(t for t in srv._threads if t.name == "serve-serial-rx")
        board.__exit__(None, None, None)       # unplugged: the serial thread reopens
        rx.join(timeout=10.0)                  # a guard, not a measurement
        assert not rx.is_alive()
        assert calls == [board.port, board.port]
        assert isinstance(srv.error, TypeError)
        assert any("TypeError: open_port() bug" in line for line in logs)


def test_the_serve_loop_ends_on_the_bug_that_stopped_its_server() -> None:
    """`balbot serve` raises Server.error (main's internal-error exit, 1) instead of
    looking alive without its robot; it checks before it reads (robot=None here)."""
    from types import SimpleNamespace

    from balbot.cli.commands.serve import _serve

    server = SimpleNamespace(reconnects=0, error=TypeError("open_port() bug"))
    with pytest.raises(TypeError, match="open_port"):
        _serve(server, robot=None, publisher=None, stamper=None, timeout=1.0)


def test_listening_beyond_loopback_without_a_token_is_one_line() -> None:
    env = {k: v for k, v in os.environ.items() if k != "BALBOT_TOKEN"}
    r = subprocess.run([sys.executable, "-m", "balbot.cli.main", "serve", "--port",
                        "/dev/null", "--listen", "0.0.0.0:0"], capture_output=True,
                       text=True, timeout=60, env=env)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "needs a shared token" in r.stderr


def test_track_through_serve_and_its_mcap_recording(tmp_path: Path) -> None:
    """`balbot track --port socket://...` behaves as on the serial port (the clocked fake
    robot of test_track), and its --record has every frame it received."""
    from balbot.cli.main import main
    from mcap.reader import make_reader

    from tests.host.test_track import ClockedRobot, modes_sent

    out = tmp_path / "track.mcap"
    with ClockedRobot() as fake, Server(fake.port, listen=("127.0.0.1", 0),
                                        log=lambda _: None).start() as srv:
        assert main(["track", "--port", srv.url, "--trajectory", "line", "--duration", "2",
                     "--json", str(tmp_path / "m.json"), "--record", str(out)]) == 0
    assert modes_sent(fake) == [P.Mode.BALANCE, P.Mode.TRACK, P.Mode.BALANCE]
    m = json.loads((tmp_path / "m.json").read_text())
    with open(out, "rb") as f:
        reader = make_reader(f)
        frames = [json.loads(msg.data) for _, _, msg in
                  reader.iter_messages(topics=["/balbot/telemetry"])]
        meta = {r.name: r.metadata for r in reader.iter_metadata()}
    # param_list through the server: every value of the fake's table reached this client
    assert len(meta["parameters"]) == len(fake.params)
    in_track = [fr for fr in frames if fr["mode"] == "track"]
    assert len(in_track) >= m["samples"] > 0      # the run's frames are all recorded
    # seq counts the replies too; nothing is missing by it, and it never goes back
    assert all(fr["lost_before"] == 0 for fr in frames)
    seqs = [fr["seq"] for fr in frames]
    assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False))


def test_serve_records_what_the_robot_sends(tmp_path: Path) -> None:
    import signal

    from mcap.reader import make_reader

    out = tmp_path / "serve.mcap"
    with FakeRobot() as fake:
        p = subprocess.Popen([sys.executable, "-m", "balbot.cli.main", "serve", "--port",
                              fake.port, "--listen", "127.0.0.1:0", "--record", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert p.stdout is not None
        banner = p.stdout.readline()
        assert banner.startswith("listening: socket://127.0.0.1:"), p.stderr.read()
        with Robot.connect(banner.split(": ", 1)[1].strip()) as r:
            fake.send_telemetry(30)
            assert len(_drain(r, 30)) == 30
        time.sleep(0.5)     # guard: the server's own reader has the frames by now
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=20)
    assert "Traceback" not in err and "recorded 30 frames" in err, err
    with open(out, "rb") as f:
        reader = make_reader(f)
        n = sum(1 for _ in reader.iter_messages(topics=["/balbot/telemetry"]))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert n == 30 and meta["robot"]["firmware_version"] == "fake-1"


def test_garbage_and_robot_frames_from_a_client_never_reach_the_robot(
        fake: FakeRobot, served: Server) -> None:
    host, port = served.address
    with socket.create_connection((host, port)) as raw:
        hb = P.encode(P.HeartbeatMsg(host_time_ms=42), 9)
        fake_tel = P.encode(P.TelemetryMsg(t_us=1), 3)      # robot-to-host: not forwarded
        half = P.encode(P.SetpointMsg(v=9.0, w=0.0, knee_height=0.0), 4)[:6]
        raw.sendall(b"\x13\x37garbage\x00" + fake_tel + half + b"\x00" + hb)
        _wait(lambda: any(isinstance(m, P.HeartbeatMsg) for m in fake.received))
    assert fake.received == [P.HeartbeatMsg(host_time_ms=42)]
    assert served.hub.stats.rejected == 1


class _ParamRobot:
    """Stands in for host.link.Robot in the Foxglove parameter view."""

    def __init__(self) -> None:
        self.sets: list[tuple[str, float]] = []

    def param_set(self, name: str, value: float):
        from balbot.host.link import ParamInfo

        self.sets.append((name, value))
        return ParamInfo(0, name, value, 0.0, 50.0)


def test_foxglove_parameters_are_read_only_beyond_loopback() -> None:
    import foxglove
    from balbot.cli.commands.serve import _Parameters
    from balbot.host.link import ParamInfo

    table = [ParamInfo(0, "k_alpha", 3.0, 0.0, 50.0)]
    for read_only, expect in ((True, 3.0), (False, 4.0)):
        robot = _ParamRobot()
        view = _Parameters(robot, table, read_only=read_only)
        (p,) = view.on_set_parameters(None, [foxglove.Parameter("k_alpha", value=4.0)])
        assert p.get_value() == expect
        assert robot.sets == ([] if read_only else [("k_alpha", 4.0)])
        (p,) = view.on_get_parameters(None, [])
        assert p.name == "k_alpha" and p.get_value() == expect


def test_flash_refuses_a_link_server_url(capsys) -> None:
    from balbot.cli.main import main

    assert main(["flash", "--port", "socket://127.0.0.1:5790"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not socket://127.0.0.1:5790" in err


def test_a_web_page_cannot_drive_the_robot_through_the_link(fake: FakeRobot,
                                                            served: Server) -> None:
    """Loopback is no trust boundary: any page in the user's browser may POST to
    127.0.0.1:5790, and a body may carry COBS frames after a 0x00. The standard library's
    HTTP client stands in for the browser's fetch (the same request line and headers), and
    `websockets` for a page's WebSocket: neither reaches the robot; a balbot client after
    them still does."""
    import http.client

    host, port = served.address
    frames = (b"\x00" + P.encode(P.ModeMsg(mode=P.Mode.TELEOP), 1) + b"\x00"
              + P.encode(P.SetpointMsg(v=0.5, w=0.0, knee_height=0.0), 2) + b"\x00")
    conn = http.client.HTTPConnection(host, port, timeout=10)
    conn.request("POST", "/", body=frames, headers={"Content-Type": "text/plain"})
    with pytest.raises((http.client.HTTPException, ConnectionError)):
        conn.getresponse()          # the answer is a REFUSED line, no HTTP response
    conn.close()

    import asyncio

    import websockets
    from websockets.exceptions import InvalidHandshake

    async def page_websocket() -> None:
        async with websockets.connect(f"ws://{host}:{port}/", open_timeout=10) as ws:
            await ws.send(frames)

    with pytest.raises((InvalidHandshake, ConnectionError, OSError)):
        asyncio.run(page_websocket())
    with Robot.connect(served.url) as robot:             # a balbot client is served
        assert robot.info.firmware_version == "fake-1"
    assert not any(isinstance(m, (P.ModeMsg, P.SetpointMsg)) for m in fake.received)
