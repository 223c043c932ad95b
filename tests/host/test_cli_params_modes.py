"""Parameters (save/load/diff, --json, enum names, nan), mode/stop, the global --port and
BALBOT_PORT, defaults in help, `ports` listing running emulators, `emulate-ctl` on a truth
socket, all against the fake robot on a pty (tests/host/fake_robot.py)."""

from __future__ import annotations

import json
import math
import os
import socket
import tempfile
import threading
import tomllib
from pathlib import Path

import pytest
from balbot.cli.main import main
from balbot.codegen import robot as robot_description
from balbot.common import protocol as P
from balbot.host.link import Robot

from tests.host.fake_robot import FakeRobot
from tests.host.test_track import ClockedRobot, Line

#: robot.toml's k_alpha default, read from the file itself (not through codegen.robot)
K_ALPHA = tomllib.loads((Path(__file__).parents[2] / "codegen" / "robot.toml").read_text())[
    "gains"]["balance"]["k_alpha"]["value"]


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code: int, err: str, text: str) -> None:
    assert code != 0, err
    assert text in err, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def value(fr: FakeRobot, name: str) -> float:
    return next(row[1] for row in fr.params if row[0] == name)


def sets_sent(fr: FakeRobot) -> list[P.ParamSetMsg]:
    return [m for m in fr.received if isinstance(m, P.ParamSetMsg)]


# --- parameters ------------------------------------------------------------------------------
def test_param_set_takes_the_enum_name(capsys) -> None:
    with FakeRobot() as fr:
        code, out, err = run(capsys, "param", "set", "controller", "lqr", "--port", fr.port)
        assert code == 0, err
        assert value(fr, "controller") == 1.0    # protocol.toml: lqr = { value = 1 }
        assert "smc -> lqr" in out


@pytest.mark.parametrize("text", ["nan", "inf", "-inf"])
def test_param_set_nan_is_not_a_finite_number_and_nothing_is_sent(capsys, text) -> None:
    with FakeRobot() as fr:
        code, _, err = run(capsys, "param", "set", "--port", fr.port, "--", "k_alpha", text)
        one_line_error(code, err, "not a finite number")
        assert "bounds" not in err and not sets_sent(fr)


def test_param_set_an_unknown_enum_name_lists_the_names(capsys) -> None:
    with FakeRobot() as fr:
        code, _, err = run(capsys, "param", "set", "controller", "pid", "--port", fr.port)
    one_line_error(code, err, "one of smc, lqr")


def test_param_list_and_get_json(capsys) -> None:
    desc = robot_description.load().params
    with FakeRobot() as fr:
        code, out, _ = run(capsys, "param", "list", "--json", "--port", fr.port)
        assert code == 0
        recs = {r["name"]: r for r in json.loads(out)}
        # robot.toml: k_alpha = { value = K_ALPHA, min = 0.0, max = 50.0, unit = "1/s" }
        assert recs["k_alpha"]["value"] == K_ALPHA and recs["k_alpha"]["min"] == 0.0
        assert recs["k_alpha"]["max"] == 50.0 and recs["k_alpha"]["unit"] == "1/s"
        assert recs["controller"]["value_name"] == "smc"
        assert len(recs) == len(fr.params)
        code, out, _ = run(capsys, "param", "get", "k_alpha", "--json", "--port", fr.port)
        assert code == 0 and json.loads(out)["value"] == desc["k_alpha"].value == K_ALPHA


def test_param_save_load_diff_round_trip(tmp_path: Path, capsys) -> None:
    f = tmp_path / "p.toml"
    with FakeRobot() as fr:
        code, _, err = run(capsys, "param", "save", str(f), "--port", fr.port)
        assert code == 0, err
        doc = tomllib.loads(f.read_text())
        assert doc["params"]["k_alpha"] == K_ALPHA          # robot.toml's value
        assert doc["meta"]["spec_hash"] == f"0x{P.SPEC_HASH:08x}"
        assert set(doc["params"]) == {row[0] for row in fr.params}
        code, out, _ = run(capsys, "param", "diff", str(f), "--port", fr.port)
        assert code == 0 and "equal" in out
        fr.params[[r[0] for r in fr.params].index("k_alpha")][1] = 4.5   # tuned since
        code, out, _ = run(capsys, "param", "diff", str(f), "--json", "--port", fr.port)
        assert code == 1
        assert json.loads(out)["differ"] == [{"name": "k_alpha", "robot": 4.5, "file": K_ALPHA}]
        n_before = len(sets_sent(fr))
        code, out, err = run(capsys, "param", "load", str(f), "--port", fr.port)
        assert code == 0, err
        assert value(fr, "k_alpha") == K_ALPHA
        sent = sets_sent(fr)[n_before:]
        assert {m.id for m in sent} == {[r[0] for r in fr.params].index("k_alpha")}


def test_param_load_checks_every_value_before_sending_any(tmp_path: Path, capsys) -> None:
    f = tmp_path / "p.toml"
    f.write_text("[params]\nk_s1 = 0.9\nk_alpha = 1000.0\n")     # k_alpha in [0, 50]
    with FakeRobot() as fr:
        code, _, err = run(capsys, "param", "load", str(f), "--port", fr.port)
        one_line_error(code, err, "k_alpha = 1000 is outside its bounds [0, 50]")
        assert not sets_sent(fr)


@pytest.mark.parametrize("content, text", [
    (b"[params]\nk_alhpa = 3.0\n", "did you mean k_alpha"),
    (b"\xff\xfe[params]\n", "not UTF-8"),
    (b"[params]\nk_alpha = nan\n", "not a finite number"),
    (b"k_alpha = 3.0\n", "no [params] table"),
    (b"[params\n", "not valid TOML"),
])
def test_param_load_of_a_bad_file_is_one_line(tmp_path: Path, capsys, content, text) -> None:
    f = tmp_path / "p.toml"
    f.write_bytes(content)
    with FakeRobot() as fr:
        code, _, err = run(capsys, "param", "load", str(f), "--port", fr.port)
        one_line_error(code, err, text)
        assert not sets_sent(fr)


def test_param_save_to_an_unwritable_place_fails_before_connecting(capsys) -> None:
    code, _, err = run(capsys, "param", "save", "/proc/nope.toml", "--port", "/dev/ttyNOPE0")
    one_line_error(code, err, "cannot write")


# --- modes ----------------------------------------------------------------------------------
def test_mode_balance_then_stop(capsys) -> None:
    with FakeRobot() as fr:
        code, out, err = run(capsys, "mode", "balance", "--port", fr.port)
        assert code == 0 and fr.mode == 1 and "mode balance" in out, err  # balance = 1
        code, out, _ = run(capsys, "stop", "--port", fr.port)
        assert code == 0 and fr.mode == 0 and "motors off" in out          # idle = 0


def test_mode_keeps_the_robots_controller_unless_named(capsys) -> None:
    with FakeRobot() as fr:
        assert run(capsys, "param", "set", "controller", "1", "--port", fr.port)[0] == 0
        assert run(capsys, "mode", "balance", "--port", fr.port)[0] == 0
        assert value(fr, "controller") == 1.0
        assert run(capsys, "stop", "--port", fr.port)[0] == 0
        assert value(fr, "controller") == 1.0
        assert run(capsys, "mode", "balance", "--controller", "smc", "--port", fr.port)[0] == 0
        assert value(fr, "controller") == 0.0


def test_track_without_controller_keeps_the_robots(capsys) -> None:
    from balbot.host.track import track
    with ClockedRobot() as fake, Robot.connect(fake.port, timeout=2.0) as robot:
        robot.param_set("controller", 1.0)
        track(robot, Line(), duration=0.5, rate_hz=50, lookahead=0.15, timeout=5.0)
        modes = [m for m in fake.received if isinstance(m, P.ModeMsg)]
        assert modes and all(m.controller == 1 for m in modes)
        assert value(fake, "controller") == 1.0


def test_mode_refused_is_one_line_with_what_to_do(capsys) -> None:
    with FakeRobot() as fr:
        fr.tilted = True
        code, _, err = run(capsys, "mode", "balance", "--port", fr.port)
    one_line_error(code, err, "stand the robot upright")


# --- CLI conventions -------------------------------------------------------------------------
def test_port_before_the_command_and_from_the_environment(monkeypatch, capsys) -> None:
    with FakeRobot() as fr:
        code, out, _ = run(capsys, "--port", fr.port, "info")
        assert code == 0 and "fake-1" in out
        code, out, _ = run(capsys, f"--port={fr.port}", "param", "get", "k_alpha", "--json")
        assert code == 0 and json.loads(out)["name"] == "k_alpha"
        monkeypatch.setenv("BALBOT_PORT", fr.port)
        code, out, _ = run(capsys, "info")
        assert code == 0 and "fake-1" in out
    monkeypatch.setenv("BALBOT_PORT", "/dev/ttyNOPE0")     # an explicit --port wins
    code, _, err = run(capsys, "info", "--port", "/dev/ttyNOPE1")
    one_line_error(code, err, "no such port /dev/ttyNOPE1")


def test_help_shows_defaults(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["sim", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "simulated seconds (default 30; 10 for a step" in out and "default: smc" in out
    assert "sensor-noise seed (default: 0)" in out
    with pytest.raises(SystemExit):
        main(["info", "--help"])
    assert "answer (default 2)" in " ".join(capsys.readouterr().out.split())  # --timeout


@pytest.mark.parametrize("dxl_id, text", [("300", "Dynamixel IDs are 0..252, got 300"),
                                           ("253", "Dynamixel IDs are 0..252, got 253"),
                                           ("-1", "is not an ID list")])
def test_dxl_info_id_out_of_range(capsys, dxl_id, text) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["dxl", "info", "--port", "/dev/ttyNOPE0", f"--id={dxl_id}"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and text in err and "Traceback" not in err


def test_ports_lists_running_emulators_and_ignores_dead_ones(tmp_path: Path, monkeypatch,
                                                             capsys) -> None:
    import balbot.cli.commands.ports as ports_cmd
    from balbot.hil import registry
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.setattr(ports_cmd, "list_ports", lambda: [])
    live, dead = tmp_path / "balbot-emu-a", tmp_path / "balbot-emu-b"
    for d in (live, dead):
        d.mkdir()
        (d / "truth.sock").touch()
    registry.announce(live, port="/dev/pts/7", dxl_port="/dev/pts/8",
                      truth=str(live / "truth.sock"))
    dead_pid = 2**22 + 12345          # above pid_max's default 4194304: never alive
    (dead / "emulator.json").write_text(json.dumps(
        {"pid": dead_pid, "port": "/dev/pts/9", "dxl_port": "x",
         "truth": str(dead / "truth.sock")}))
    code, out, _ = run(capsys, "ports", "--json")
    assert code == 0
    assert json.loads(out)["emulators"] == [{"pid": os.getpid(), "port": "/dev/pts/7",
                                             "dxl_port": "/dev/pts/8",
                                             "truth": str(live / "truth.sock")}]


# --- emulate-ctl ------------------------------------------------------------------------------
class FakeTruth:
    """A truth socket that records the JSON requests and answers ok."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.requests: list[dict] = []
        self.server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.server.bind(str(path))
        self.server.listen(1)
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.server.accept()
            except OSError:
                return
            with conn:
                buf = b""
                while True:
                    data = conn.recv(4096)
                    if not data:
                        break
                    buf += data
                    while b"\n" in buf:
                        line, buf = buf.split(b"\n", 1)
                        req = json.loads(line)
                        self.requests.append(req)
                        reply = {"ok": True, "t_us": 1_500_000}
                        if req["cmd"] == "fault" and req["spec"] == "bogus":
                            reply = {"ok": False, "error": "unknown fault 'bogus'"}
                        conn.sendall(json.dumps(reply).encode() + b"\n")

    def close(self) -> None:
        self.server.close()


def test_emulate_ctl_sends_the_truth_socket_commands(tmp_path: Path, capsys) -> None:
    truth = FakeTruth(tmp_path / "truth.sock")
    try:
        sock = str(truth.path)
        assert run(capsys, "emulate-ctl", "--truth", sock, "place", "--x", "1", "--yaw",
                   "90", "--pitch", "-10")[0] == 0
        assert run(capsys, "emulate-ctl", "--truth", sock, "reset")[0] == 0
        assert run(capsys, "emulate-ctl", "--truth", sock, "pause")[0] == 0
        assert run(capsys, "emulate-ctl", "--truth", sock, "resume")[0] == 0
        assert run(capsys, "emulate-ctl", "--truth", sock, "fault", "push:force=30")[0] == 0
        code, _, err = run(capsys, "emulate-ctl", "--truth", sock, "fault", "bogus")
        one_line_error(code, err, "unknown fault 'bogus'")
    finally:
        truth.close()
    # the bogus fault is refused before it is sent (hil.world.fault_values)
    place, reset, pause, resume, fault = truth.requests
    # 90 deg = pi/2 rad, -10 deg = -0.17453 rad: the socket speaks radians
    assert place == {"cmd": "place", "x": 1.0, "y": 0.0, "yaw": pytest.approx(math.pi / 2),
                     "pitch": pytest.approx(-0.174532925), "stand": False}
    assert reset == {"cmd": "place", "x": 0.0, "y": 0.0, "yaw": 0.0, "pitch": 0.0,
                     "stand": False}
    assert pause == {"cmd": "pause"} and resume == {"cmd": "resume"}
    assert fault == {"cmd": "fault", "spec": "push:force=30"}


def test_emulate_ctl_without_an_emulator_is_one_line(tmp_path: Path, monkeypatch,
                                                     capsys) -> None:
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.delenv("BALBOT_TRUTH", raising=False)
    code, _, err = run(capsys, "emulate-ctl", "pause")
    one_line_error(code, err, "no emulator running")
    code, _, err = run(capsys, "emulate-ctl", "--truth", str(tmp_path / "nope.sock"), "pause")
    one_line_error(code, err, "no truth socket")


# --- telemetry: robot seconds, degrees, 80 columns ---------------------------------------------
def test_telemetry_duration_counts_robot_seconds(capsys) -> None:
    # 100 frames 20 ms of robot time apart, all sent at one wall instant: --duration 1
    # takes the frames of the first robot second, 1000 ms / 20 ms = 50.
    with FakeRobot(telemetry_after_hello=100) as fr:
        code, _, err = run(capsys, "telemetry", "--port", fr.port, "--duration", "1",
                           "--quiet")
    assert code == 0 and "50 telemetry frames" in err, err


def test_live_view_fits_80_columns_with_angles_in_degrees() -> None:
    from balbot.cli.commands.telemetry import _columns, _view
    from balbot.host.link import LinkStats
    from rich.console import Console
    tel = {**P.to_dict(P.TelemetryMsg(mode=1, faults=0x41, pitch=math.radians(10.0),
                                      theta=math.pi / 2)),
           "seq": 5, "host_time": 0.0, "lost_before": 0}
    console = Console(record=True, width=80)
    console.print(_view(tel, LinkStats(seq_gaps=2), 10, _columns(console)))
    lines = console.export_text().splitlines()
    assert all(name in "\n".join(lines) for name in P.TelemetryMsg.FIELDS)
    assert max(len(ln.rstrip()) for ln in lines) <= 80 and len(lines) <= 24
    text = " ".join(" ".join(lines).split())
    assert "pitch 10 deg" in text and "theta 90 deg" in text      # 10 deg, pi/2 rad


def test_info_json(capsys) -> None:
    with FakeRobot() as fr:
        code, out, _ = run(capsys, "info", "--json", "--port", fr.port)
    d = json.loads(out)
    # the fake's hello_reply: firmware fake-1, 200 Hz, mode idle (0), faults 0x2
    assert code == 0 and d["firmware_version"] == "fake-1" and d["control_rate_hz"] == 200
    assert d["mode"] == "idle" and d["faults"] == ["host_timeout"]
    assert d["spec_hash"] == d["host"]["spec_hash"] == f"0x{P.SPEC_HASH:08x}"


def test_an_unexpected_exception_is_one_line_not_a_traceback(monkeypatch, capsys) -> None:
    import balbot.cli.commands.ports as ports_cmd

    def broken(args):
        raise RuntimeError("wheel fell off")

    monkeypatch.setattr(ports_cmd, "run", broken)
    monkeypatch.delenv("BALBOT_DEBUG", raising=False)
    code, _, err = run(capsys, "ports")
    one_line_error(code, err, "internal error: RuntimeError: wheel fell off")
