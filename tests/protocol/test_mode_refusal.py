"""Mode refusals are an enum of the protocol spec (mode_refusal, with the text a nack
carries), not strings kept in step by hand between firmware/core and host/link.py."""

from __future__ import annotations

from pathlib import Path

import pytest
from balbot.codegen import protocol
from balbot.codegen.protocol.parser import SpecError, parse
from balbot.common import protocol as P
from balbot.host import link

# the nack reasons the firmware sent before issue 22 (docs/design.md, "Modes")
TEXTS = {"no such mode", "IMU fault", "servo fault", "no sensor data yet", "not upright",
         "attitude settling",
         "servo set-up"}   # issue 22: a servo failed its set-up check or rebooted


def test_every_refusal_has_its_text_and_fits_the_nack() -> None:
    values = protocol.load().enums["mode_refusal"].values
    assert {v.text for v in values} == TEXTS
    reason = next(f for m in protocol.load().messages if m.name == "nack"
                  for f in m.fields if f.name == "reason")
    assert all(len(v.text) < reason.array_len for v in values)


def test_the_host_reads_a_reason_text_back_as_the_enum() -> None:
    assert P.enum_by_text("mode_refusal", "attitude settling") == P.ModeRefusal.ATTITUDE_SETTLING
    assert P.enum_by_text("mode_refusal", "not upright") == P.ModeRefusal.NOT_UPRIGHT
    assert P.enum_by_text("mode_refusal", "tilted") is None
    assert set(link.TRANSIENT_REFUSALS) == {P.ModeRefusal.ATTITUDE_SETTLING,
                                            P.ModeRefusal.NO_SENSOR_DATA_YET}


def test_the_c_header_defines_each_text(tmp_path: Path) -> None:
    header = protocol.generate_c(tmp_path)[0].read_text()
    assert '#define BALBOT_PROTO_MODE_REFUSAL_ATTITUDE_SETTLING_TEXT "attitude settling"' in header
    assert "#define BALBOT_PROTO_MODE_REFUSAL_ATTITUDE_SETTLING 6u" in header


def test_a_text_is_part_of_the_wire_meaning_but_a_doc_is_not(tmp_path: Path) -> None:
    base = protocol.SPEC_PATH.read_text()
    a, b, c = (tmp_path / n for n in ("a.toml", "b.toml", "c.toml"))
    a.write_text(base)
    b.write_text(base.replace('text = "not upright"', 'text = "tilted"'))
    c.write_text(base.replace('doc = "a pitch estimate beyond rearm_tilt_deg"', 'doc = "x"'))
    assert parse(a).spec_hash != parse(b).spec_hash
    assert parse(a).spec_hash == parse(c).spec_hash


def test_a_text_with_a_quote_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(protocol.SPEC_PATH.read_text().replace('text = "not upright"',
                                                          "text = 'not \"upright\"'"))
    with pytest.raises(SpecError, match="text must be a plain string"):
        parse(bad)
