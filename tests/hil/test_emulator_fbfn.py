"""SMC + FBFN selected at run time on the emulated board through the host, as the issue asks:
`balbot param set controller fbfn`, then a mode request that keeps the robot's controller;
the robot balances and drives with it, and it is not the SMC's run (same seed, same
setpoints). The weights themselves are firmware state, not telemetry: their reset on every
arming is tested on control_step (tests/controllers/test_fbfn.py), the same graph as the C."""

from __future__ import annotations

import math

import numpy as np
import pytest
from balbot.cli.main import main
from balbot.common import protocol as P

from tests.hil.harness import Session

pytestmark = pytest.mark.hil


def _drive(s: Session, capsys: pytest.CaptureFixture[str], controller: str) -> np.ndarray:
    capsys.readouterr()
    code = s.call(main, ["param", "set", "controller", controller, "--port", s.emu.port,
                         "--timeout", "3"])
    out = capsys.readouterr().out
    assert code == 0, out
    robot = s.connect()
    # protocol.toml: smc = 0, fbfn = 2
    assert s.call(robot.current_controller) == {"smc": 0, "fbfn": 2}[controller]
    s.call(robot.set_mode, "teleop")          # no controller given: the robot's own
    t0 = s.t_us
    s.run(3.0, each=lambda t: robot.send_setpoint(0.2, 0.0), period_s=0.02)
    assert s.call(robot.current_controller) == {"smc": 0, "fbfn": 2}[controller]
    tel = s.drain()[-1]
    assert tel["mode"] == P.Mode.TELEOP and not tel["faults"]
    recs = [r for r in s.records() if r["t_us"] >= t0]
    assert max(abs(r["pitch"]) for r in recs) < math.radians(10)
    assert recs[-1]["x"] - recs[0]["x"] > 0.3          # 0.2 m/s for 3 s, after the start
    return np.array([[r["pitch"], r["x"]] for r in recs])


def test_param_set_controller_fbfn_through_the_host_and_it_balances_with_it(
        session, capsys: pytest.CaptureFixture[str]) -> None:
    fbfn = _drive(session(seed=4), capsys, "fbfn")
    smc = _drive(session(seed=4), capsys, "smc")
    n = min(len(fbfn), len(smc))
    assert n > 100 and not np.allclose(fbfn[:n], smc[:n], rtol=0, atol=1e-6)
