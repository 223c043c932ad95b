"""Recordings: the channel definitions (host/foxglove_channels.py), MCAP from `balbot
telemetry --record` and `balbot sim --record` (same channels, read back with the `mcap`
reader), and the CSV with units, enum names, unwrapped sequence and wall time."""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import pytest
from balbot.cli.main import main
from balbot.common import protocol as P
from balbot.host import foxglove_channels as C
from balbot.host import telemetry_io
from mcap.reader import make_reader

from tests.host.fake_robot import FakeRobot


def _read_mcap(path: Path) -> tuple[dict[str, str], dict[str, list[dict]], dict[str, dict]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schemas = {c.topic: summary.schemas[c.schema_id].name
                   for c in summary.channels.values()}
        msgs: dict[str, list[dict]] = {}
        for _, ch, m in reader.iter_messages():
            if ch.message_encoding == "json":
                msgs.setdefault(ch.topic, []).append(json.loads(m.data))
            else:
                msgs.setdefault(ch.topic, []).append({})
        meta = {r.name: r.metadata for r in reader.iter_metadata()}
    return schemas, msgs, meta


def test_units_are_converted_by_hand_values() -> None:
    assert C.convert(math.pi, "rad", "deg") == pytest.approx(180.0)
    assert C.convert(100, "0.229 rev/min", "rev/min") == pytest.approx(22.9)   # XM430 unit
    assert C.convert(11800, "mV", "V") == pytest.approx(11.8)
    assert C.field_key("pitch_rate", "deg/s") == "pitch_rate_deg_s"


def test_robot_time_joins_the_two_clocks() -> None:
    # 5 000 123 us after boot: t_ms = 5000, t_us = 5000123
    assert C.robot_time_us(5_000_123, 5_000) == 5_000_123
    # 80 min after boot t_us has wrapped once (2**32 us = 71.58 min); t_ms has not
    true_us = 80 * 60 * 10**6 + 17
    assert C.robot_time_us(true_us % 2**32, true_us // 1000) == true_us


def test_the_stamper_unwraps_the_sequence() -> None:
    st = C.Stamper()
    seqs = [st.stamp({"seq": s, "host_time": 1.0})["seq_unwrapped"]
            for s in (254, 255, 0, 1, 3)]
    assert seqs == [254, 255, 256, 257, 259]


def test_messages_carry_names_and_display_units() -> None:
    tel = {**P.to_dict(P.TelemetryMsg(mode=3, faults=0x41, pitch=0.1, knee_l=-0.5,
                                      wheel_goal_l=100, battery_mv=11800)), "t": 2.5}
    m = C.messages(tel)
    assert m["/balbot/telemetry"]["mode"] == "track"
    assert m["/balbot/telemetry"]["faults"] == ["tilt", "overrun"]
    assert m["/balbot/attitude"]["pitch_deg"] == pytest.approx(math.degrees(0.1))
    assert m["/balbot/knees"]["knee_l_deg"] == pytest.approx(math.degrees(-0.5))
    assert m["/balbot/wheels"]["wheel_goal_l_rpm"] == pytest.approx(22.9)
    assert m["/balbot/status"]["battery_V"] == pytest.approx(11.8)
    # every telemetry field of the spec is in the raw channel's schema
    props = C.json_schema("/balbot/telemetry")["properties"]
    assert set(P.TelemetryMsg.FIELDS) <= set(props)


def test_telemetry_records_mcap_with_identity_and_parameters(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    # the 40 frames arrive with the hello_reply, before the parameter table is read: the
    # recording still has each of them once (the queued ones first)
    with FakeRobot(telemetry_after_hello=40) as fr:
        fr.mode = 1
        assert main(["telemetry", "--port", fr.port, "--frames", "40", "--record", str(out),
                     "--quiet"]) == 0
    schemas, msgs, meta = _read_mcap(out)
    assert schemas["/balbot/telemetry"] == "balbot.Telemetry"
    assert schemas["/tf"] == "foxglove.FrameTransform"
    assert len(msgs["/balbot/telemetry"]) == 40 and len(msgs["/tf"]) == 40
    assert [m["t_us"] for m in msgs["/balbot/telemetry"]] == [20000 * i for i in range(40)]
    assert {m["mode"] for m in msgs["/balbot/telemetry"]} == {"balance"}
    assert meta["robot"]["firmware_version"] == "fake-1"
    assert meta["robot"]["spec_hash"] == f"0x{P.SPEC_HASH:08x}"
    assert meta["parameters"]["k_alpha"].startswith("5.0 [0.0, 50.0]")   # robot.toml
    now = time.time()
    assert all(now - 60 < m["unix_time"] <= now for m in msgs["/balbot/telemetry"])


def test_sim_records_the_same_channels_plus_truth(tmp_path: Path) -> None:
    out = tmp_path / "sim.mcap"
    assert main(["sim", "--trajectory", "line", "--duration", "2", "--record",
                 str(out)]) == 0
    schemas, msgs, meta = _read_mcap(out)
    robot_topics = set(C.TOPICS) - {"/balbot/truth"}
    assert robot_topics <= set(schemas) and schemas["/balbot/truth"] == "balbot.Truth"
    # 2 s at the 50 Hz telemetry rate (robot.toml telemetry_rate_hz)
    assert len(msgs["/balbot/telemetry"]) == 100
    assert msgs["/balbot/truth"][0]["pitch_deg"] == pytest.approx(2.0)   # init_pitch_deg
    assert meta["sim"]["trajectory"] == "line"


def test_sim_refuses_an_unwritable_record_before_the_run(tmp_path: Path, capsys) -> None:
    (tmp_path / "f").write_text("a file where the folder would be")
    code = main(["sim", "--duration", "60", "--record", str(tmp_path / "f" / "x.mcap")])
    err = capsys.readouterr().err
    assert code == 2 and "is a file, not a folder" in err and err.count("\n") == 1


def test_csv_has_units_names_unwrapped_seq_and_wall_time(tmp_path: Path) -> None:
    path = tmp_path / "r.csv"
    rec = telemetry_io.CsvRecorder(path)
    base = {**P.to_dict(P.TelemetryMsg(mode=1, faults=0x3, t_ms=2, t_us=2000)),
            "lost_before": 0}
    for i, seq in enumerate((255, 0, 1)):
        rec.write({**base, "seq": seq, "host_time": time.monotonic(), "t_us": 2000 + i})
    rec.close()
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header = rows[0]
    assert "pitch [rad]" in header and "battery_mv [mV]" in header
    assert "unix_time [s]" in header and "t [s]" in header
    col = {h: [r[i] for r in rows[1:]] for i, h in enumerate(header)}
    assert col["seq"] == ["255", "256", "257"]
    assert col["mode"] == ["balance"] * 3 and col["faults"] == ["tilt|host_timeout"] * 3
    assert abs(float(col["unix_time [s]"][0]) - time.time()) < 60
    assert col["t [s]"] == ["0.002", "0.002001", "0.002002"]
    back = telemetry_io.read_csv(path)
    assert list(back["seq"]) == [255, 256, 257]
    assert list(back["mode"]) == [1.0] * 3 and list(back["faults"]) == [3.0] * 3


def test_csv_rows_are_on_disk_before_the_recorder_is_closed(tmp_path: Path) -> None:
    """Line-flushed (issue 17): each row is in the file as soon as it is written, so a
    kill -9 (no close, no flush) keeps every row."""
    path = tmp_path / "r.csv"
    rec = telemetry_io.CsvRecorder(path)
    base = {**P.to_dict(P.TelemetryMsg(mode=1)), "lost_before": 0}
    for i in range(3):
        rec.write({**base, "seq": i, "host_time": 0.0, "t_us": 1000 * i, "t_ms": i})
        with open(path, newline="") as f:        # another reader, as after a crash
            assert len(list(csv.reader(f))) == 1 + (i + 1)
    rec.close()


def test_plot_reads_a_non_utf8_file_as_one_clear_line(tmp_path: Path, capsys) -> None:
    path = tmp_path / "x.csv"
    path.write_bytes(b"seq,\xff\xfe\n")
    code = main(["plot", str(path), "-o", str(tmp_path / "x.png")])
    err = capsys.readouterr().err
    assert code == 2 and "not UTF-8 text" in err and "Traceback" not in err


def test_teleop_records_csv(tmp_path: Path, monkeypatch, capsys) -> None:
    import io

    out = tmp_path / "teleop.csv"
    with FakeRobot(telemetry_after_hello=10) as fake:
        monkeypatch.setattr("sys.stdin", io.StringIO("up\nq\n"))
        assert main(["teleop", "--port", fake.port, "--record", str(out)]) == 0
    cols = telemetry_io.read_csv(out)
    assert list(cols["t_us"]) == [20000.0 * i for i in range(10)]
    assert "recorded 10 telemetry frames" in capsys.readouterr().err


def test_the_telemetry_summary_counts_the_rows_of_its_recording(tmp_path: Path,
                                                                 capsys) -> None:
    """Issue 17: the summary said 250 frames where the file had 251 rows (the frames that
    arrived after the last one counted were still recorded). The 40 frames come at once
    with the hello_reply, so more than the 10 asked for are already received."""
    import re

    out = tmp_path / "r.csv"
    with FakeRobot(telemetry_after_hello=40) as fr:
        assert main(["telemetry", "--port", fr.port, "--frames", "10", "--record", str(out),
                     "--quiet"]) == 0
    err = capsys.readouterr().err
    with open(out, newline="") as f:
        rows = len(list(csv.reader(f))) - 1              # without the header
    said = re.search(r"(\d+) telemetry frames", err)
    assert said and int(said.group(1)) == rows >= 10, (err, rows)
