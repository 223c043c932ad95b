"""Robot time is simulated time: the same seed and host bytes give the same telemetry, byte
for byte, however the run is chunked, paced or paused."""

from __future__ import annotations

import math
import random
from pathlib import Path

import numpy as np
import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.hil.world import World, parse_fault, record_dict

from tests.hil.harness import BOOT_S, BOOT_US, Session

pytestmark = pytest.mark.hil
ROBOT = load()


def _script() -> list[tuple[int, bytes]]:
    # robot times from power-on: the firmware runs after the IMU calibration (BOOT_US), and
    # arms after att_settle_s (0.25 s) of a steady attitude estimate
    out = [(BOOT_US + 350_000, P.encode(P.ModeMsg(mode=P.Mode.BALANCE, controller=0), 1)),
           (BOOT_US + 600_000, P.encode(P.ModeMsg(mode=P.Mode.TELEOP, controller=0), 2))]
    out += [(BOOT_US + 620_000 + 20_000 * k,
             P.encode(P.SetpointMsg(v=0.2, w=0.5, knee_height=0.0),
                      (3 + k) & 0xFF)) for k in range(100)]
    return out


def _run(lib: Path, seed: int, chunks: list[int] | None = None,
         end_us: int = BOOT_US + 2_500_000,
         faults: tuple[str, ...] = ("imu-noise:scale=3", f"push:force=4,at={BOOT_S + 1.5}")
         ) -> tuple[bytes, list[dict]]:
    w = World.create(ROBOT, lib=lib, private=True, seed=seed)
    w.faults(parse_fault(f, ROBOT) for f in faults)
    script = _script()
    points = sorted({t for t, _ in script} | set(chunks or []) | {end_us})
    tx = bytearray()
    recs: list[dict] = []
    for t in points:
        w.run_until(t)
        for when, data in script:
            if when == t:
                w.host_rx(data)
        tx += w.host_tx()
        recs += [record_dict(r) for r in w.records()]
    return bytes(tx), recs


def test_same_seed_same_telemetry_byte_for_byte(emu_lib: Path) -> None:
    a_tx, a_rec = _run(emu_lib, seed=7)
    b_tx, b_rec = _run(emu_lib, seed=7)
    assert len(a_tx) > 5000 and a_tx == b_tx
    assert a_rec == b_rec
    tel = [f.msg for f in P.Decoder().feed(a_tx) if f.msg.NAME == "telemetry"]
    assert tel[-1].mode == P.Mode.TELEOP and tel[-1].x > 0.2      # it did something


def _gyro_data(lib: Path, seed: int, scale: float) -> np.ndarray:
    """cIMU's gyroData (LSB) of a robot standing still in mode idle (torque off: nothing the
    noise does moves it, so two seeds see the same body), 0.1..4 s after the calibration."""
    w = World.create(ROBOT, lib=lib, private=True, seed=seed, record_every_us=5000)
    w.faults([parse_fault(f"imu-noise:scale={scale:g}", ROBOT)])
    w.run_until(BOOT_US + 4_000_000)
    recs = [record_dict(r) for r in w.records()]
    assert max(abs(r["pitch_rate"]) for r in recs) == 0.0           # truly still
    return np.array([r["imu"][2:5] for r in recs if r["t_us"] > BOOT_US + 100_000])


def test_another_seed_draws_independent_noise_of_the_specified_size(emu_lib: Path) -> None:
    """robot.toml: imu_gyro_noise_dps = 0.15 deg/s 1-sigma per sample of the words cIMU
    reads; x20 (imu-noise fault) that is 0.15 * 20 * 16.4 = 49.2 LSB. Those words come out of
    the MPU-9250's DLPF (41 Hz at 400 Hz: a 2nd-order Butterworth, bilinear), so neighbours
    are correlated: rho_k = sum h[n] h[n+k] / sum h^2 from its impulse response (worked
    here from the hand coefficients: 0.882, 0.609). cIMU averages 3 samples (FILTER_NUM):
    variance 49.2^2 (3 + 4 rho_1 + 2 rho_2) / 9, sigma 45.6 LSB; truncated toward zero
    (minus a fraction u ~ U(0, 1) of |x|'s sign): variance sigma^2 - E|x| + 1/3 with E|x| =
    sigma sqrt(2/pi), so 45.2 LSB (measured 45.0-46.0); its 3 LSB dead band takes < 0.1 %
    off. Two seeds: independent draws, so their difference has sqrt(2) times that, and no
    correlation. (One stream for both seeds, or noise of another size, fails here; bytes
    merely differing would not.)"""
    c = 1 / math.tan(math.pi * 41.0 / 400.0)
    a0 = c * c + math.sqrt(2) * c + 1
    b, a1, a2 = (1 / a0, 2 / a0, 1 / a0), (2 - 2 * c * c) / a0, (c * c - math.sqrt(2) * c + 1) / a0
    h, x1, x2, y1, y2 = [], 0.0, 0.0, 0.0, 0.0
    for n in range(400):
        x0 = 1.0 if n == 0 else 0.0
        y0 = b[0] * x0 + b[1] * x1 + b[2] * x2 - a1 * y1 - a2 * y2
        h.append(y0)
        x2, x1, y2, y1 = x1, x0, y1, y0
    h = np.array(h)
    rho = [np.dot(h[:len(h) - k], h[k:]) / np.dot(h, h) for k in (1, 2)]
    sigma = 0.15 * 20 * 16.4 * np.sqrt((3 + 4 * rho[0] + 2 * rho[1]) / 9)
    expect = np.sqrt(sigma**2 - sigma * np.sqrt(2 / np.pi) + 1 / 3)
    a, b = _gyro_data(emu_lib, 7, 20), _gyro_data(emu_lib, 8, 20)
    assert len(a) == len(b) > 700
    assert expect == pytest.approx(45.24, abs=0.02)
    # ~750 samples 5 ms (2 cIMU periods) apart, neighbours strongly correlated (the DLPF
    # and one shared tap): the standard deviation is known to ~5 %, the correlation to ~0.05
    np.testing.assert_allclose(a.std(axis=0), expect, rtol=0.08)
    np.testing.assert_allclose(b.std(axis=0), expect, rtol=0.08)
    np.testing.assert_allclose((a - b).std(axis=0), np.sqrt(2) * expect, rtol=0.08)
    for i in range(3):
        assert abs(np.corrcoef(a[:, i], b[:, i])[0, 1]) < 0.15
    # and the same seed gives the same draws
    assert np.array_equal(a, _gyro_data(emu_lib, 7, 20))


def test_how_the_run_is_chunked_changes_nothing(emu_lib: Path) -> None:
    rng = random.Random(3)
    q = 50  # the poll quantum: the emulator aligns its chunks to it
    chunks = sorted({rng.randrange(1, (BOOT_US + 2_500_000) // q) * q for _ in range(400)})
    assert _run(emu_lib, seed=7, chunks=chunks) == _run(emu_lib, seed=7)


def _process_records(lib: Path, speed: str, step: list[float] | None) -> list[dict]:
    faults = [f"push:force=3,at={BOOT_S + 0.3}", "imu-noise:scale=2"]
    end = BOOT_US + 1_500_000
    s = Session(lib, seed=4, faults=faults, record_every_us=1000)
    try:
        if step is None:                        # paced: the speed decides, robot time rules
            s.truth.request("speed", value=speed)
            s.truth.resume()
            recs = list(s.truth.records(every_us=1000, until_us=end))
        else:                                   # paused and stepped in uneven chunks
            for dt in step:
                s.step(dt)
            recs = s.records()
        return [r for r in recs if BOOT_US < r["t_us"] <= end]
    finally:
        s.close()


def test_the_same_run_at_any_speed_and_across_pauses(emu_lib: Path) -> None:
    fast = _process_records(emu_lib, "max", None)
    slow = _process_records(emu_lib, "3", None)
    rng = random.Random(1)
    steps = [rng.choice([0.001, 0.0137, 0.05, 0.2]) for _ in range(60)]
    stepped = _process_records(emu_lib, "1", [BOOT_S] + steps + [1.5])
    key = {r["t_us"]: r for r in fast}
    assert len(key) >= 1400
    for other in (slow, stepped):
        common = [r for r in other if r["t_us"] in key]
        assert len(common) >= 1000
        assert all(r == key[r["t_us"]] for r in common)
    assert max(abs(r["pitch"]) for r in fast) > 0.3   # the push did happen (torque is off)
