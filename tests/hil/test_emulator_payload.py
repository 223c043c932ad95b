"""The emulator's payload fault (emu_faults.c, issue 18) against the other implementation of
the same rule, hil.plant.payload_overrides: a payload fault at t = 0 must give the run of a
plant built with those overrides; one mid-run must change the balancing robot's motion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.hil.plant import payload_overrides
from balbot.hil.world import FaultError, World, parse_fault

from tests.hil.harness import BOOT_US

pytestmark = pytest.mark.hil
ROBOT = load()


def _balance_run(lib: Path, **kw) -> np.ndarray:
    faults = kw.pop("faults", [])
    w = World.create(ROBOT, lib=lib, private=True, seed=3, **kw)
    for f in faults:
        w.fault(parse_fault(f, ROBOT))
    w.run_until(BOOT_US + 400_000)
    w.host_rx(P.encode(P.ModeMsg(mode=P.Mode.BALANCE, controller=2), 1))
    w.run_until(BOOT_US + 2_400_000)
    return np.array([list(r.truth) for r in w.records()])


def test_a_payload_from_the_start_is_the_plant_with_that_payload(emu_lib: Path) -> None:
    a = _balance_run(emu_lib, faults=["payload:mass=1.5,height=0.15,at=0"])
    b = _balance_run(emu_lib, plant_robot=ROBOT.with_overrides(
        payload_overrides(ROBOT, 1.5, 0.15)))
    c = _balance_run(emu_lib)
    assert a.shape == b.shape and len(a) > 1000
    assert np.allclose(a, b, rtol=0, atol=1e-9)
    assert not np.allclose(a, c, rtol=0, atol=1e-6)  # and the payload does change the run


def test_payload_spec_refuses_a_negative_mass() -> None:
    with pytest.raises(FaultError):
        parse_fault("payload:mass=-1", ROBOT)
    f = parse_fault("payload:mass=2,height=0.3,at=4", ROBOT)
    assert (f.a, f.b, f.t_us) == (2.0, 0.3, 4_000_000)


def test_on_a_ramp_the_robot_is_held_until_it_arms_then_leans_into_the_slope(
        emu_lib: Path) -> None:
    """ground_slope_deg = 5 (issue 18's ramp): until armed the robot stands still, upright
    against the true vertical (the plant's pitch, against the ground's normal, is the 5 deg;
    x unchanged), held as one holds the real robot there. Balancing, the tyres hold the
    whole robot: lean = asin(2.646 / 2.6 sin 5 deg 0.1 / 0.2414) = 2.11 deg against the
    vertical (the sim's test, tests/sim/test_fbfn_scenarios.py), 7.11 deg in the plant."""
    ramp = ROBOT.with_overrides({"ground_slope_deg": 5.0})
    w = World.create(ROBOT, lib=emu_lib, private=True, seed=3, plant_robot=ramp)
    w.run_until(BOOT_US + 400_000)
    held = np.array([list(r.truth) for r in w.records()])
    assert len(held) > 100
    assert np.allclose(held[:, 3], np.radians(5.0), rtol=0, atol=1e-12)   # pitch
    assert np.allclose(held[:, :2], 0.0, rtol=0, atol=1e-12)              # x, y
    w.host_rx(P.encode(P.ModeMsg(mode=P.Mode.BALANCE, controller=2), 1))
    w.run_until(BOOT_US + 10_400_000)
    late = np.array([list(r.truth) for r in w.records() if r.t_us > BOOT_US + 6_400_000])
    assert abs(np.degrees(late[:, 3].mean()) - 7.11) < 0.3
    assert np.degrees(np.abs(late[:, 3])).max() < 12.0
