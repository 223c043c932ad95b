"""`balbot ports|info|param|telemetry|plot` end to end against the fake robot on a pty:
the happy path of each command and the errors a person meets (no such port, no answer,
spec mismatch, out-of-bounds value, a file that is not a recording)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from balbot.cli.main import main
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.host import link

from tests.host.fake_robot import FakeRobot


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_ports_lists_and_marks_opencr(monkeypatch, capsys) -> None:
    monkeypatch.setattr(link, "list_ports", lambda: [
        link.PortInfo("/dev/ttyACM0", "OpenCR Virtual ComPort", 0x0483, 0x5740, "X", True)])
    import balbot.cli.commands.ports as ports_cmd
    monkeypatch.setattr(ports_cmd, "list_ports", link.list_ports)
    code, out, _ = run(capsys, "ports")
    assert code == 0 and "/dev/ttyACM0" in out and "0483:5740" in out and "OpenCR" in out


def test_ports_with_none_plugged_in_says_so(monkeypatch, capsys) -> None:
    import balbot.cli.commands.ports as ports_cmd
    monkeypatch.setattr(ports_cmd, "list_ports", lambda: [])
    code, out, _ = run(capsys, "ports")
    assert code == 0 and "no serial ports found" in out


def test_info_shows_versions_mode_and_faults(capsys) -> None:
    with FakeRobot() as fr:
        code, out, _ = run(capsys, "info", "--port", fr.port)
    assert code == 0
    assert f"0x{P.SPEC_HASH:08x}" in out and "fake-1" in out
    assert "idle" in out and "host_timeout" in out and "same" in out


@pytest.mark.parametrize("argv, match", [
    (["info", "--port", "/dev/ttyNOPE0"], "balbot info: error: no such port /dev/ttyNOPE0"),
    (["param", "list", "--port", "/dev/ttyNOPE0"], "balbot param: error: no such port"),
    (["telemetry", "--port", "/dev/ttyNOPE0"], "balbot telemetry: error: no such port"),
])
def test_no_such_port_is_one_clear_line(capsys, argv: list[str], match: str) -> None:
    code, _, err = run(capsys, *argv)
    assert code == 2 and match in err and "Traceback" not in err


def test_info_without_port_and_no_board_explains(monkeypatch, capsys) -> None:
    monkeypatch.setattr(link, "list_ports", lambda: [])
    code, _, err = run(capsys, "info")
    assert code == 2 and "no --port given and no OpenCR board (USB 0483:5740) found" in err


def test_info_no_answer(capsys) -> None:
    with FakeRobot(silent=True) as fr:
        code, _, err = run(capsys, "info", "--port", fr.port, "--timeout", "0.3")
    assert code == 2 and "is the balbot firmware flashed" in err


def test_info_spec_mismatch_and_override(capsys) -> None:
    with FakeRobot(spec_hash=0x0BADF00D) as fr:
        code, _, err = run(capsys, "info", "--port", fr.port)
        assert code == 2 and "spec 0x0badf00d" in err and f"0x{P.SPEC_HASH:08x}" in err
        code, out, _ = run(capsys, "info", "--port", fr.port, "--no-spec-check")
        assert code == 0 and "0x0badf00d" in out and "host: 0x" in out


def test_param_list_get_set(capsys) -> None:
    with FakeRobot() as fr:
        code, out, _ = run(capsys, "param", "list", "--port", fr.port)
        assert code == 0 and "k_alpha" in out and "telemetry_rate_hz" in out
        code, out, _ = run(capsys, "param", "get", "k_alpha", "--port", fr.port)
        assert code == 0 and "k_alpha" in out
        code, out, _ = run(capsys, "param", "set", "k_alpha", "7.5", "--port", fr.port)
        # the old value is robot.toml's k_alpha (5 since the IMU library plant)
        assert code == 0 and f"k_alpha: {load()['k_alpha']:g} -> 7.5" in out


def test_param_set_out_of_bounds_is_refused_before_sending(capsys) -> None:
    with FakeRobot() as fr:
        code, _, err = run(capsys, "param", "set", "k_alpha", "999", "--port", fr.port)
        assert not any(isinstance(m, P.ParamSetMsg) for m in fr.received)
    assert code == 2 and "k_alpha = 999 is outside its bounds [0, 50]" in err


def test_param_set_refused_by_the_robot(capsys) -> None:
    with FakeRobot(refuse_sets=True) as fr:
        code, _, err = run(capsys, "param", "set", "k_alpha", "9", "--port", fr.port)
    assert code == 2
    assert "robot refused k_alpha = 9: refused: not while balancing (value unchanged)" in err


def test_param_set_uses_the_robot_bounds_once_known(capsys) -> None:
    with FakeRobot() as fr:
        fr.params[[p[0] for p in fr.params].index("k_alpha")][3] = 5.0
        code, _, err = run(capsys, "param", "set", "k_alpha", "9", "--port", fr.port)
    assert code == 2 and "k_alpha = 9 is outside its bounds [0, 5]" in err


def test_telemetry_records_every_frame_and_reports_gaps(tmp_path: Path, capsys) -> None:
    out_csv = tmp_path / "run.csv"
    with FakeRobot(telemetry_after_hello=40, skip_seq_every=10) as fr:
        code, _, err = run(capsys, "telemetry", "--port", fr.port, "--frames", "40",
                           "--record", str(out_csv), "--quiet")
    assert code == 0
    with open(out_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 40
    assert [int(r["t_us [us]"]) for r in rows] == [i * 20000 for i in range(40)]
    assert list(rows[0])[:5] == ["unix_time [s]", "t [s]", "seq", "lost_before", "t_us [us]"]
    assert sum(int(r["lost_before"]) for r in rows) == 4
    # 41 frames sent (hello_reply + 40 telemetry), every 10th skipped a sequence number.
    assert "40 telemetry frames" in err and "4 frames missing by sequence number" in err


def test_telemetry_from_a_silent_stream_fails_clearly(capsys) -> None:
    with FakeRobot() as fr:
        code, _, err = run(capsys, "telemetry", "--port", fr.port, "--timeout", "0.3",
                           "--quiet")
    assert code == 2 and "no telemetry for 1 s" in err


def test_plot_writes_a_png(tmp_path: Path, capsys) -> None:
    rec = tmp_path / "run.csv"
    with FakeRobot(telemetry_after_hello=25, skip_seq_every=9) as fr:
        assert main(["telemetry", "--port", fr.port, "--frames", "25", "--record", str(rec),
                     "--quiet"]) == 0
    png = tmp_path / "run.png"
    code, out, _ = run(capsys, "plot", str(rec), "-o", str(png))
    assert code == 0 and png.stat().st_size > 10_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "25 frames" in out


@pytest.mark.parametrize("content, match", [
    (None, "cannot read"),
    ("a,b\n1,2\n", "not a balbot telemetry recording"),
    ("seq,host_time,lost_before,t_us\n", "has no frames"),
])
def test_plot_of_a_bad_file_is_one_clear_line(tmp_path: Path, capsys, content, match) -> None:
    path = tmp_path / "x.csv"
    if content is not None:
        path.write_text(content)
    code, _, err = run(capsys, "plot", str(path), "-o", str(tmp_path / "x.png"))
    assert code == 2 and match in err


def test_live_view_shows_every_field_in_a_24_line_terminal() -> None:
    from balbot.cli.commands.telemetry import _view
    from balbot.host.link import LinkStats
    from rich.console import Console
    tel = {**P.to_dict(P.TelemetryMsg(mode=1, faults=0x41)), "seq": 5, "host_time": 0.0,
           "lost_before": 0}
    console = Console(record=True, width=120)
    console.print(_view(tel, LinkStats(seq_gaps=2), 10))
    text = console.export_text()
    assert all(name in text for name in P.TelemetryMsg.FIELDS)
    assert "balance" in text and "tilt, overrun" in text and "2 lost" in text
    assert len(text.splitlines()) <= 20


def test_a_failed_connect_keeps_an_earlier_recording(tmp_path: Path, capsys) -> None:
    rec = tmp_path / "run.csv"
    rec.write_text("seq,host_time\n1,2.0\n")
    code, _, err = run(capsys, "telemetry", "--port", "/dev/ttyNOPE0", "--record", str(rec),
                       "--quiet")
    assert code == 2 and "no such port" in err
    assert rec.read_text() == "seq,host_time\n1,2.0\n"


@pytest.mark.parametrize("command", [["info"], ["param", "list"], ["telemetry"], ["track"],
                                     ["teleop"]])
@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf"])
def test_a_non_positive_or_non_finite_timeout_is_refused(capsys, command: list[str],
                                                         value: str) -> None:
    with pytest.raises(SystemExit) as exc:
        main([*command, "--port", "/dev/null", "--timeout", value])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--timeout" in err and "positive finite" in err
    assert "Traceback" not in err


def _recording(tmp_path: Path) -> Path:
    rec = tmp_path / "run.csv"
    with FakeRobot(telemetry_after_hello=5) as fr:
        assert main(["telemetry", "--port", fr.port, "--frames", "5", "--record", str(rec),
                     "--quiet"]) == 0
    return rec


def test_plot_of_a_recording_missing_columns_is_one_clear_line(tmp_path: Path,
                                                              capsys) -> None:
    path = tmp_path / "x.csv"
    path.write_text("seq,host_time,lost_before,t_us\n1,0.0,0,20000\n")
    code, _, err = run(capsys, "plot", str(path), "-o", str(tmp_path / "x.png"))
    assert code == 2 and "no x, y, x_ref, y_ref, faults, mode columns" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("out, match", [("nodir/run.png", "no directory"),
                                        ("run.xyz", "unknown image type '.xyz'")])
def test_plot_to_a_bad_output_is_one_clear_line(tmp_path: Path, capsys, out: str,
                                                match: str) -> None:
    rec = _recording(tmp_path)
    capsys.readouterr()
    code, _, err = run(capsys, "plot", str(rec), "-o", str(tmp_path / out))
    assert code == 2 and match in err and "Traceback" not in err
