"""The emulated robot with the firmware generated for another control rate (as
`balbot gen --set control_rate_hz=R` / `balbot emulate --set ...`), balancing for a while in
lockstep; shared by tests/hil/test_emulator_rate.py and the bench."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from balbot.codegen.robot import Robot, load
from balbot.common import protocol as P
from balbot.hil.build import build_emulator
from balbot.hil.world import World


@dataclass
class RateRun:
    robot: Robot
    bus_reads: int
    telemetry: list[P.TelemetryMsg]


def rate_robot(rate_hz: int) -> Robot:
    return load(overrides={"control_rate_hz": rate_hz})


def build_rate_emulator(rate_hz: int, out: Path) -> Path:
    # its own folder: the default emulator library path stays the 200 Hz one
    return build_emulator(rate_robot(rate_hz), out=out).path


def balance_for(lib: Path, rate_hz: int, seconds: float) -> RateRun:
    robot = rate_robot(rate_hz)
    w = World.create(robot, lib=lib, private=True, seed=1)
    # the firmware starts after cIMU::begin()'s 512-sample calibration at 2 x the loop rate,
    # and arms once the attitude estimate has settled (att_settle_s, 0.25 s)
    t0 = 512 * 1_000_000 // (2 * rate_hz) + 300_000
    w.run_until(t0)
    w.host_tx()                        # what it sent before: not part of the measured run
    w.host_rx(P.encode(P.ModeMsg(mode=P.Mode.BALANCE, controller=0), 1))
    dec = P.Decoder()
    tel: list[P.TelemetryMsg] = []
    reads0 = None
    for k in range(1, int(seconds * 10) + 1):       # 0.1 s chunks, a heartbeat each
        w.run_until(t0 + k * 100_000)
        if reads0 is None:
            reads0 = w.stats()["bus_reads"]
        tel += [f.msg for f in dec.feed(w.host_tx()) if f.name == "telemetry"]
        w.host_rx(P.encode(P.HeartbeatMsg(host_time_ms=0), 2))
    return RateRun(robot, w.stats()["bus_reads"] - (reads0 or 0), tel)
