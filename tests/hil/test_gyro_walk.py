"""The raw gyro's in-run bias random walk (issue 8 section 1, bias instability), in the
emulator's C world: per axis a standard Wiener process W from the end of cIMU's calibration
(W += sqrt(dt) N(0, 1) each IMU sample, its own PRNG stream from the seed), the bias moving
by imu_gyro_bias_walk_dps_rts * W (the CasADi side: tests/model/test_plant_parts.py)."""

from __future__ import annotations

import _ctypes
import ctypes as C
import math

import numpy as np
import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.common.metrics import FALL_DEG
from balbot.hil import batch, library_cache, lockstep
from balbot.hil.plant.imu import boot_us
from balbot.hil.world import World

pytestmark = pytest.mark.hil
ROBOT = load()


def _walk(w: World) -> list[float]:
    out = (C.c_double * 3)()
    w.lib.emu_gyro_walk.argtypes = [C.POINTER(C.c_double)]
    w.lib.emu_gyro_walk(out)
    return list(out)


def _close(w: World) -> None:
    handle = w.lib._handle
    del w
    _ctypes.dlclose(handle)


def test_the_bias_walk_variance_grows_as_t(emu_lib) -> None:
    """Var W(T) = T (unit Wiener process), so the bias variance is sigma^2 T. 100 seeds x 3
    axes = 300 draws of W at T1 = 5 s and T2 = 20 s after the calibration ended (BOOT_US:
    the walk starts there). The estimate sum(W^2)/n of a variance v has a standard deviation
    v sqrt(2/n) = 8.2 % of v for n = 300; the tolerance of 30 % is 3.7 of those (a fixed
    seed set: the test is deterministic; sqrt(dt) -> dt would give 2.5e-3 T, no walk 0)."""
    boot = boot_us(ROBOT)
    w1, w2 = [], []
    for seed in range(100):
        w = World.create(ROBOT, lib=emu_lib, private=True, seed=seed)
        w.run_until(boot + 5_000_000)
        w1 += _walk(w)
        w.run_until(boot + 20_000_000)
        w2 += _walk(w)
        _close(w)
    v1, v2 = (float(np.mean(np.square(v))) for v in (w1, w2))
    assert v1 == pytest.approx(5.0, rel=0.30)
    assert v2 == pytest.approx(20.0, rel=0.30)
    # the three axes are independent streams: their mutual correlation is noise only
    # (|r| of 100 pairs of independent draws: 1 sigma = 0.1)
    a = np.array(w2).reshape(-1, 3)
    r = np.corrcoef(a.T)
    assert np.all(np.abs(r[np.triu_indices(3, 1)]) < 0.35)


def test_the_walk_is_fixed_by_the_seed(emu_lib) -> None:
    walks = []
    for seed in (7, 7, 8):
        w = World.create(ROBOT, lib=emu_lib, private=True, seed=seed)
        w.run_until(boot_us(ROBOT) + 2_000_000)
        walks.append(_walk(w))
        _close(w)
    assert walks[0] == walks[1] != walks[2]
    w = World.create(ROBOT, lib=emu_lib, private=True, seed=7)
    w.run_until(boot_us(ROBOT))               # nothing before the calibration ends:
    # only the servo set-up after it (issue 22: ~8 ms of bus packets in balbot_init) has
    # walked; a walk from power-on would have had the 1.28 s calibration (sigma ~1.1)
    since_s = (w.t_us - boot_us(ROBOT)) / 1e6
    assert 0 < since_s < 0.02
    assert all(abs(x) < 5 * math.sqrt(since_s) for x in _walk(w)), _walk(w)
    _close(w)


def _balance(plant: dict[str, float], seed: int, until_s: float
             ) -> tuple[np.ndarray, bool]:
    """Balance in place; rows (t s, firmware pitch - true pitch deg, bias_y dps)."""
    nominal = library_cache.nominal_robot()
    pr = nominal.with_overrides(plant)
    w = World.create(nominal, lib=library_cache.plant_library(nominal, pr), private=True, seed=seed,
                     plant_robot=pr, record_every_us=5000)
    h = lockstep.StreamHost(w)
    t = boot_us(nominal) + 10_000
    h.step_to(t)
    t += int(1e6 * nominal["att_settle_s"]) + 50_000
    h.step_to(t)
    h.send(P.ModeMsg(mode=P.Mode.BALANCE, controller=0))
    rows, fell = [], False
    sigma = pr["imu_gyro_bias_walk_dps_rts"]
    while t < until_s * 1e6:
        t += lockstep.HOST_PERIOD_US
        new = h.step_to(t)
        h.send(P.HeartbeatMsg(host_time_ms=t // 1000))
        truth = w.snapshot().truth
        rows.append((t * 1e-6, math.degrees(new[-1].pitch - truth[3]), sigma * _walk(w)[1]))
        fell = fell or abs(truth[3]) > math.radians(FALL_DEG)
    _close(w)
    return np.array(rows), fell


def test_a_large_drift_shows_in_the_attitude_as_the_complementary_filter_predicts() -> None:
    """sigma 0.2 dps/sqrt(s) (3500 x the typical figure): the attitude block's complementary
    filter (time constant att_tau) integrates the gyro bias b into a pitch error e with
    e' = b - e / att_tau, i.e. e = att_tau x b low-passed: the oracle, integrated here from
    the walk itself. Measured (seed 1, t 20..40 s): RMS error 0.62 deg, RMS of it minus the
    prediction 0.05 deg (the zero-drift estimate's own noise is 0.03 deg RMS; the gyro dead
    band, 3 LSB = 0.18 deg/s, adds the rest); 0.15 deg allowed. Without the walk the error
    would be ~0.03 deg RMS and miss the prediction by its own 0.66 deg; with the wrong sign
    by twice that. The robot stays up."""
    tau = ROBOT["att_tau"]
    # gears without play: a robot leaning on a drifted estimate creeps, and each reversal
    # through the play jerks the body, which adds its own estimate error (0.26 deg RMS off
    # the prediction with the default 0.25 deg play, measured; 0.04 without): that is the
    # backlash's effect, not the filter's, and tests/model/test_backlash.py owns it
    a, fell = _balance({"imu_gyro_bias_walk_dps_rts": 0.2, "gear_backlash_deg": 0.0}, seed=1,
                       until_s=40.0)
    assert not fell
    pred = np.zeros(len(a))
    for k in range(1, len(a)):
        pred[k] = pred[k - 1] + (a[k, 0] - a[k - 1, 0]) * (a[k, 2] - pred[k - 1] / tau)
    last = a[:, 0] > 20.0
    err = a[last, 1]
    assert np.sqrt(np.mean(err ** 2)) > 0.3                       # it shows
    assert np.sqrt(np.mean((err - pred[last]) ** 2)) < 0.15       # as predicted
    print(f"pitch error with a 0.2 dps/sqrt(s) walk: RMS {np.sqrt(np.mean(err ** 2)):.3f} "
          f"deg, max {np.abs(err).max():.3f} deg")


def test_the_nominal_circle_balances_with_the_datasheet_drift() -> None:
    """robot.toml's typical drift (5.7e-5 dps/sqrt(s)): 30 s circle, C firmware + plant, true
    error < 1 cm (the exact-geometry robot: odometry's geometry is the plant's)."""
    assert ROBOT["imu_gyro_bias_walk_dps_rts"] > 0
    row = batch.run_one(lockstep.Job(lockstep.Scenario("circle", "circle", duration=30.0), seed=1))
    assert not row["fell"]
    assert row["final_position_error_m"] < 0.01
    _, fell = _balance({}, seed=1, until_s=10.0)
    assert not fell
