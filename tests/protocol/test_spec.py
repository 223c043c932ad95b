"""The protocol spec: the real one is valid and within its limits; every kind of spec error
is reported as file:line with a message naming what is wrong (one tiny bad spec each)."""

from __future__ import annotations

from pathlib import Path

import pytest
from balbot.codegen import protocol
from balbot.codegen.protocol import SpecError, parse
from balbot.codegen.protocol.model import crc_extra
from balbot.codegen.robot import load as load_robot

BAD = Path(__file__).with_name("bad_specs")


@pytest.fixture(scope="module")
def spec() -> protocol.Protocol:
    return protocol.load()


def test_real_spec_has_every_required_message(spec: protocol.Protocol) -> None:
    required = {"hello", "hello_reply", "heartbeat", "setpoint", "traj_point", "mode",
                "param_get", "param_set", "param_list", "param_value", "telemetry", "ack",
                "nack", "log"}
    assert required <= set(spec.by_name)


def test_ids_and_crc_extras_are_fixed_by_the_spec(spec: protocol.Protocol) -> None:
    assert len({m.id for m in spec.messages}) == len(spec.messages)
    for m in spec.messages:
        assert m.crc_extra == crc_extra(m.name, [(f.spec_type, f.name) for f in m.fields])


def test_telemetry_has_every_field_of_issue_4_with_its_type(spec: protocol.Protocol) -> None:
    types = {f.name: f.spec_type for f in spec.by_name["telemetry"].fields}
    assert types["t_us"] == "u32" and types["mode"] == "u8" and types["faults"] == "u16"
    assert types["wheel_goal_l"] == types["wheel_goal_r"] == "i32"
    for name in ("loop_time_us", "overruns", "rx_dropped", "crc_errors", "tx_skipped",
                 "battery_mv", "setpoint_age_ms"):
        assert types[name] == "u16"
    floats = ("pitch pitch_rate roll yaw_rate x y theta v x_ref y_ref theta_ref v_ref w_ref "
              "e1 e2 e3 c_theta c_y knee_l knee_r").split()
    assert all(types[n] == "f32" for n in floats)


def test_payload_offsets_are_packed_in_field_order(spec: protocol.Protocol) -> None:
    for m in spec.messages:
        offset = 0
        for f in m.fields:
            assert f.offset == offset
            offset += f.size
        assert m.payload_len == offset


def test_worst_tx_burst_fits_the_opencr_usb_buffer(spec: protocol.Protocol) -> None:
    robot = load_robot()
    # At most one telemetry frame per control period, whatever telemetry_rate_hz says.
    assert robot.params["telemetry_rate_hz"].max <= robot["control_rate_hz"]
    assert spec.tx_burst_max() <= spec.usb_tx_buffer
    assert spec.by_name["telemetry"].frame_max <= 128  # one 2 KB ring holds 16 of them


def test_every_tunable_name_fits_param_value(spec: protocol.Protocol) -> None:
    (name_field,) = [f for f in spec.by_name["param_value"].fields if f.name == "name"]
    assert name_field.array_len is not None
    for t in load_robot().tunables():
        assert len(t.name.encode()) <= name_field.array_len, t.name


def test_handshake_layout_is_frozen(spec: protocol.Protocol) -> None:
    for name in ("hello", "hello_reply"):
        head = [(f.name, f.spec_type) for f in spec.by_name[name].fields[:2]]
        assert head == [("protocol_version", "u16"), ("spec_hash", "u32")]


def test_spec_hash_ignores_docs_but_not_layout(tmp_path: Path) -> None:
    text = protocol.SPEC_PATH.read_text()
    base = parse(protocol.SPEC_PATH).spec_hash
    (tmp_path / "doc.toml").write_text(text.replace('doc = "motors off"', 'doc = "off"'))
    assert parse(tmp_path / "doc.toml").spec_hash == base
    (tmp_path / "layout.toml").write_text(
        text.replace('{ name = "knee_height", type = "f32"', '{ name = "knee", type = "f32"'))
    assert parse(tmp_path / "layout.toml").spec_hash != base


@pytest.mark.parametrize("fixture, line, message", [
    ("duplicate_id.toml", 18, r"message pong: duplicate id 7 \(already used by 'ping'\)"),
    ("payload_too_large.toml", 16, r"blob: payload is 24 bytes, more than max_payload = 16"),
    ("unknown_type.toml", 16, r"ping.x: unknown type 'f64'; known: u8, i8"),
    ("duplicate_field.toml", 16, r"ping: duplicate field 't'"),
    ("unknown_enum.toml", 18, r"mode.mode: unknown enum 'modes'; known: mode"),
    ("bad_bit_enum.toml", 13, r"fault.both: bit enum values must be single bits, got 0x3"),
    ("syntax_error.toml", 11, r"TOML syntax"),
    ("tx_burst_too_large.toml", 7, r"may send 150 bytes .* USB TX buffer holds 100"),
    ("no_handshake.toml", 10, r"'hello' must exist and start with protocol_version u16"),
    ("bad_constant.toml", 12, r"constant word: value must be a u32, got 4294967296"),
])
def test_bad_spec_is_reported_at_its_file_and_line(fixture: str, line: int,
                                                   message: str) -> None:
    path = BAD / fixture
    with pytest.raises(SpecError, match=message) as info:
        parse(path)
    assert str(info.value).startswith(f"{path}:{line}: ")
    assert info.value.line == line


def test_commit_confirm_word_is_cmit_in_both_generated_codecs(tmp_path: Path) -> None:
    """The one definition ([constants] param_commit_confirm) reaches the C header and the
    Python codec; the word is the ASCII 'CMIT' read little endian (issue 9)."""
    from balbot.common import protocol as P
    word = int.from_bytes(b"CMIT", "little")
    assert word == 0x54494D43 and P.PARAM_COMMIT_CONFIRM == word
    header = protocol.generate_c(tmp_path)[0].read_text()
    assert "#define BALBOT_PROTO_PARAM_COMMIT_CONFIRM 0x54494D43u" in header
    assert P.ParamCommitMsg(confirm=P.PARAM_COMMIT_CONFIRM).pack() == b"CMIT"


def test_cli_entry_point_reports_spec_errors(tmp_path: Path, capsys) -> None:
    from balbot.codegen.protocol.__main__ import main
    assert main(["--out", str(tmp_path), "--spec", str(BAD / "duplicate_id.toml")]) == 2
    assert "duplicate_id.toml:18: message pong: duplicate id 7" in capsys.readouterr().err


def test_generate_writes_bannered_files(tmp_path: Path, spec: protocol.Protocol) -> None:
    paths = (protocol.generate_c(tmp_path) + protocol.generate_py(tmp_path)
             + protocol.generate_md(tmp_path))
    assert [p.name for p in paths] == ["balbot_proto.h", "balbot_proto.c", "balbot_proto.py",
                                       "protocol.md"]
    for p in paths:
        head = p.read_text().splitlines()[0]
        assert "GENERATED by codegen.protocol from codegen/protocol.toml" in head
        assert spec.source_sha256[:16] in head
    assert f"#define BALBOT_PROTO_SPEC_HASH {spec.spec_hash_hex}u" in paths[0].read_text()
