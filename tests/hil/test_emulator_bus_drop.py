"""A noisy Dynamixel bus (issue 22): `--fault bus-drop:p=0.02` loses 2 % of the packets both
ways (an instruction no servo hears, a status that never arrives: the SDK's rxPacket then
waits for the packet timeout, protocol2_packet_handler.cpp), `bus-corrupt` damages status
packets (a CRC error: COMM_RX_CORRUPT at once; truncated: the timeout). Outcome: the circle
tracks within 2 cm, no wheel limp for longer than 3 control periods, no motor fault, no
overrun. The defences: a servo may miss 3 group reads in a row (safety.h), a knee's miss
does not skip the step, torque is read back from the period after it was switched on and a
read-back that got no answer is repeated next period. Robot time only."""

from __future__ import annotations

import json
from typing import Any

import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.hil.trajectories import make
from balbot.host.track import track

from tests.hil.harness import Session, balancing
from tests.hil.test_emulator_motion import _truth_metrics

pytestmark = pytest.mark.hil
ROBOT = load()
T_US = int(1e6 / ROBOT["control_rate_hz"])


def _longest_limp_us(recs: list[dict[str, Any]], t0: int, t1: int) -> int:
    """The longest stretch in [t0, t1] with a wheel's Torque Enable 0 (1 ms records)."""
    longest, since = 0, None
    for r in recs:
        if not t0 <= r["t_us"] <= t1:
            continue
        limp = r["torque_enable"][0] == 0 or r["torque_enable"][1] == 0
        if limp and since is None:
            since = r["t_us"]
        elif not limp and since is not None:
            longest, since = max(longest, r["t_us"] - since), None
    if since is not None:
        longest = max(longest, t1 - since)
    return longest


def test_the_circle_tracks_within_2_cm_with_2_percent_of_bus_packets_lost(session) -> None:
    duration = 30.0
    s: Session = session(seed=5, faults=["bus-drop:p=0.02"], record_every_us=1000)
    robot = s.connect()
    seen: dict[str, int] = {}

    def progress(t: float, tel: dict[str, Any]) -> None:
        seen["t_us"] = tel["t_us"]

    res = s.call(track, robot, make("circle", ROBOT, duration=duration + 2.0), duration,
                 progress=progress, gate=lambda: seen.get("t_us"), wall_timeout=600.0)
    m = _truth_metrics(s, res.telemetry)
    stats = s.truth.stats()
    recs = s.records()
    armed = next(r["t_us"] for r in recs
                 if r["torque_enable"][0] == 1 and r["torque_enable"][1] == 1)
    limp = _longest_limp_us(recs, armed, res.telemetry[-1]["t_us"])
    print(json.dumps({"truth": m, "lost": stats["bus_packets_lost"], "limp_us": limp,
                      "bus_timeouts": stats["bus_timeouts"]}, indent=1))
    # premise: ~2 % of ~7 packets per period over 30 s at 200 Hz
    packets = 7 * ROBOT["control_rate_hz"] * duration
    assert 0.01 * packets < stats["bus_packets_lost"] < 0.03 * packets
    assert not res.stopped_early and not m["fell"]
    assert m["final_position_error_m"] < 0.02, m
    assert limp <= 3 * T_US, limp
    tel = res.telemetry
    assert not any(t["faults"] & (P.Fault.MOTOR_MISSING | P.Fault.MOTOR_ERROR) for t in tel)
    assert tel[-1]["overruns"] == 0 and tel[-1]["mode"] == P.Mode.TRACK


@pytest.mark.parametrize("kind", ["crc", "truncated"])
def test_corrupt_status_packets_keep_the_robot_balancing(session, kind: str) -> None:
    s = balancing(session, record_every_us=1000)
    t0 = s.t_us
    s.truth.fault(f"bus-corrupt:p=0.05,kind={kind}")
    s.run(5.0)
    stats = s.truth.stats()
    tel = [t for t in s.drain() if t["t_us"] > t0]
    # premise: 5 % of ~4.4 status packets per period (4 per read, 2 every 4th period)
    assert stats["bus_status_corrupt"] > 0.02 * 4 * ROBOT["control_rate_hz"] * 5.0
    assert tel and all(t["mode"] == P.Mode.BALANCE and not t["faults"] for t in tel), (
        {t["faults"] for t in tel})
    assert tel[-1]["overruns"] == tel[0]["overruns"]
    assert _longest_limp_us(s.records(), t0, s.t_us) == 0
    if kind == "truncated":   # the SDK waits for the rest until the packet timeout
        assert stats["bus_timeouts"] > 0
