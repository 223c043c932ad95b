"""The emulated board boots with OpenCR's IMU library: setup() blocks in cIMU::begin() while
the gyro calibrates (512 samples), then Madgwick starts from level and turns toward the true
tilt at no more than 2 beta rad/s = 2 x 0.1 x 57.3 = 11.46 deg/s (beta = 0.1)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.hil.plant import initial_state
from balbot.hil.world import World, record_dict

from tests.hil.harness import BOOT_US

pytestmark = pytest.mark.hil
ROBOT = load()


def _boot(lib: Path, pitch_deg: float) -> World:
    """Power on with the body at pitch_deg, leaning on a box there (it rests at that angle)."""
    p = math.radians(pitch_deg)
    return World.create(ROBOT, lib=lib, private=True, seed=2, x0=initial_state(ROBOT, pitch=p),
                        ground_pitch_rad=abs(p) if p else None)


def _try_to_arm(w: World, until_us: int, recs: list | None = None) -> list[P.TelemetryMsg]:
    """Ask for mode balance every 100 ms until ``until_us``; return the telemetry (and the
    world's records into ``recs``)."""
    seq, tel = 1, []
    while w.t_us < until_us:
        w.host_rx(P.encode(P.ModeMsg(mode=P.Mode.BALANCE, controller=0), seq))
        seq = (seq + 1) & 0xFF
        w.run_until(w.t_us + 100_000)
        tel += [f.msg for f in P.Decoder().feed(w.host_tx()) if f.msg.NAME == "telemetry"]
        if recs is not None:
            recs += [record_dict(r) for r in w.records()]
    return tel


def test_the_firmware_starts_after_the_imu_calibration(emu_lib: Path) -> None:
    w = _boot(emu_lib, 0.0)
    w.run_until(1000)
    # begin() blocked until the 512 samples were in; then balbot_init set the servos up
    # (issue 22: ~7 Ping/Read/Write transactions with status per servo, ~0.26 ms each at
    # 1 Mbit/s) and wrote the wheels' Bus Watchdog (4 x 24 B x 10 us = 960 us): < 10 ms
    assert BOOT_US + 960 < w.t_us < BOOT_US + 10_000
    w.run_until(BOOT_US + 200_000)
    tel = [f.msg for f in P.Decoder().feed(w.host_tx()) if f.msg.NAME == "telemetry"]
    assert tel and min(t.t_us for t in tel) >= BOOT_US   # nothing from the firmware before


def test_a_robot_tilted_20_deg_at_boot_cannot_be_armed_however_level_it_looks(
        emu_lib: Path) -> None:
    w = _boot(emu_lib, 20.0)
    w.run_until(BOOT_US + 20_000)
    snap = record_dict(w.snapshot())
    assert abs(math.degrees(snap["pitch"]) - 20.0) < 0.5      # truly 20 deg
    assert abs(snap["imu"][1]) < 1.0                            # the estimate looks level
    recs: list = []
    tel = _try_to_arm(w, BOOT_US + 3_000_000, recs)
    assert tel and all(t.mode == P.Mode.IDLE for t in tel)
    assert all(r["torque_enable"][0] == 0 and r["torque_enable"][1] == 0 for r in recs)
    # the firmware's own estimate (attitude block: accelerometer + gyro) knows the tilt within
    # 0.2 s (the wheels of a robot leaning on a box creep, so it reads 17-18 deg, not 20) ...
    assert all(math.degrees(t.pitch) > 15.0 for t in tel[10:])
    # ... while cIMU's turned toward the truth no faster than 11.46 deg/s
    est = [(r["t_us"], r["imu"][1]) for r in recs]
    one_s = next(p for t, p in est if t >= BOOT_US + 1_000_000)
    assert 3.0 < one_s < 11.46 * 1.0 + 1.0


def test_the_same_robot_upright_at_boot_arms(emu_lib: Path) -> None:
    w = _boot(emu_lib, 0.0)
    # arming waits for the estimate to settle (att_settle_s 0.25 s after the attitude filter's
    # ~0.1 s start): within 0.6 s of boot
    tel = _try_to_arm(w, BOOT_US + 600_000)
    assert tel[-1].mode == P.Mode.BALANCE
    assert w.records()[-1].torque_enable[0] == 1
