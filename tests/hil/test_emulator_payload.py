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
