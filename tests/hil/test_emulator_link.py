"""The emulated OpenCR through its pty with the real host code (host.link): handshake,
parameters, bad input, reconnect."""

from __future__ import annotations

import os

import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.host.errors import ParamError

from tests.hil.harness import Session

pytestmark = pytest.mark.hil


def test_handshake_reports_the_spec_and_robot_this_checkout_generates(session) -> None:
    s: Session = session()
    robot = s.connect()
    info = robot.info
    assert info.protocol_version == P.PROTOCOL_VERSION
    assert info.spec_hash == P.SPEC_HASH
    r = load()
    assert info.robot_digest.rstrip("\x00") == r.digest()[:16]
    assert info.control_rate_hz == int(r["control_rate_hz"])
    assert info.param_count == len(r.tunables())


def test_telemetry_runs_on_robot_time_at_the_configured_rate(session) -> None:
    s: Session = session()
    s.connect()
    s.run(1.0)
    ts = [t["t_us"] for t in s.telemetry]
    period = 1e6 / load()["telemetry_rate_hz"]
    gaps = [b - a for a, b in zip(ts, ts[1:], strict=False)]
    assert len(ts) >= 45
    assert all(abs(g - period) <= 5000 for g in gaps), gaps


def test_out_of_range_parameter_is_nacked_and_left_unchanged(session) -> None:
    s: Session = session()
    robot = s.connect()
    s.call(robot.param_list)
    s.step(0.02)   # the listing spends the period's reply budget (link.c reply_budget)
    before = s.call(robot.param_get, "k_alpha")
    # the host checks bounds first; bypass it to make the firmware do the refusing
    robot._params["k_alpha"] = type(before)(before.id, "k_alpha", before.value, -1e9, 1e9)
    with pytest.raises(ParamError, match="refused"):
        s.call(robot.param_set, "k_alpha", before.max + 1.0)
    after = s.call(robot.param_get, "k_alpha")
    assert after.value == before.value
    ok = s.call(robot.param_set, "k_alpha", 4.0)
    assert ok.value == pytest.approx(4.0)


def test_an_unstable_r2_over_r1_is_refused_with_the_firmwares_reason(session) -> None:
    s: Session = session()
    robot = s.connect()
    r1 = s.call(robot.param_get, "r1")
    r2 = s.call(robot.param_get, "r2")
    bad = 9.0 * r1.value                 # inside r2's [min, max], far past r2/r1 ~ 2.3
    assert r2.min <= bad <= r2.max
    with pytest.raises(ParamError, match=r"unstable: need r2<\d\.\d{3}\*r1"):
        s.call(robot.param_set, "r2", bad)
    assert s.call(robot.param_get, "r2").value == r2.value


def _write_raw(s: Session, data: bytes) -> None:
    assert s.robot is not None
    s.robot._write(data)


def test_garbage_bad_crc_truncated_and_oversized_frames_are_counted_and_ignored(session):
    s: Session = session(seed=3)
    robot = s.connect()
    s.call(robot.set_mode, "balance")
    s.run(0.2)
    base = s.telemetry[-1]
    rng = __import__("random").Random(7)
    good = P.encode(P.SetpointMsg(v=0.0, w=0.0, knee_height=0.0), seq=9)
    raw = bytearray(P.cobs_decode(good[:-1]))
    raw[-1] ^= 0x5A                      # the CRC's last byte
    bad_crc = P.cobs_encode(bytes(raw)) + b"\x00"
    oversized = P.cobs_encode(bytes([P.SetpointMsg.ID, 1]) + bytes(200)) + b"\x00"
    for _ in range(20):
        _write_raw(s, bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
        _write_raw(s, b"\x00" + bytes(bad_crc))
        _write_raw(s, good[: len(good) // 2] + b"\x00")
        _write_raw(s, oversized)
        s.step(0.02)
    s.run(0.3)
    last = s.telemetry[-1]
    assert last["crc_errors"] > base["crc_errors"]
    assert last["rx_dropped"] >= base["rx_dropped"] + 20
    assert last["mode"] == P.Mode.BALANCE
    # telemetry kept flowing through it all, on time
    ts = [t["t_us"] for t in s.telemetry if t["t_us"] >= base["t_us"]]
    assert max(b - a for a, b in zip(ts, ts[1:], strict=False)) <= 25_000
    assert abs(s.records()[-1]["pitch"]) < 0.05
    # and the link still works
    assert s.call(robot.param_get, "k_alpha").value == pytest.approx(load()["k_alpha"])


def test_host_disconnect_and_reconnect(session) -> None:
    s: Session = session()
    robot = s.connect()
    s.call(robot.set_mode, "balance")
    s.run(0.5)
    robot.close()
    s.robot = None
    s.run_without_host = s.step(1.0)
    robot2 = s.connect()
    s.telemetry.clear()
    s.run(0.5)
    assert robot2.info.mode == P.Mode.BALANCE
    assert s.telemetry and s.telemetry[-1]["t_us"] > 1_400_000
    assert abs(s.records()[-1]["pitch"]) < 0.05
    assert os.path.exists(s.emu.port)


def test_a_host_built_from_another_spec_is_refused_at_the_handshake(session, monkeypatch):
    from balbot.host.errors import SpecMismatchError

    s: Session = session()
    monkeypatch.setattr(P, "SPEC_HASH", P.SPEC_HASH ^ 0x5A5A5A5A)
    with pytest.raises(SpecMismatchError, match="spec"):
        s.connect()
