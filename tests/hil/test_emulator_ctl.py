"""`balbot ports`, `emulate-ctl`, `mode` and `stop` against a running `balbot emulate`:
the emulator registers itself while it runs (and not after), its truth-socket controls
act on the simulated robot, and mode/stop reach the firmware."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from balbot.cli.main import main
from balbot.hil.truth import EmulatorProcess

pytestmark = pytest.mark.hil


def cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_ports_emulate_ctl_mode_and_stop_on_a_running_emulator(emu_lib: Path,
                                                               capsys) -> None:
    with EmulatorProcess(speed="1", seed=3, lib=emu_lib, extra=["--paused"]) as emu:
        code, out, _ = cli(capsys, "ports", "--json")
        listed = json.loads(out)["emulators"]
        assert code == 0 and {"pid": emu.proc.pid, "port": emu.port, "dxl_port": emu.dxl_port,
                              "truth": emu.truth_path} in listed
        sock = emu.truth_path
        # Paused: the robot's clock stands still, so what place sets is what truth reads.
        assert cli(capsys, "emulate-ctl", "--truth", sock, "place", "--x", "1.5", "--yaw",
                   "90", "--pitch", "20")[0] == 0
        state = json.loads(cli(capsys, "emulate-ctl", "--truth", sock, "state")[1])
        assert state["x"] == pytest.approx(1.5, abs=1e-9)
        assert state["yaw"] == pytest.approx(math.pi / 2, abs=1e-9)      # 90 deg
        assert state["pitch"] == pytest.approx(math.radians(20), abs=1e-9)
        assert cli(capsys, "emulate-ctl", "--truth", sock, "reset")[0] == 0
        state = json.loads(cli(capsys, "emulate-ctl", "--truth", sock, "state")[1])
        assert (state["x"], state["y"], state["pitch"]) == pytest.approx((0, 0, 0), abs=1e-9)
        t0 = state["t_us"]
        code, _, err = cli(capsys, "emulate-ctl", "--truth", sock, "fault", "warp:x=1")
        # refused before it is sent (the fault grammar is checked on this side too)
        assert code == 2 and "unknown fault 'warp'" in err and "push" in err
        assert len(err.strip().splitlines()) == 1
        assert cli(capsys, "emulate-ctl", "--truth", sock, "resume")[0] == 0
        # Running: mode balance arms the upright robot, stop leaves it idle.
        code, out, err = cli(capsys, "mode", "balance", "--port", emu.port)
        assert code == 0 and "mode balance" in out, err
        code, out, err = cli(capsys, "stop", "--port", emu.port)
        assert code == 0, err
        info = json.loads(cli(capsys, "info", "--json", "--port", emu.port)[1])
        assert info["mode"] == "idle"
        assert cli(capsys, "emulate-ctl", "--truth", sock, "pause")[0] == 0
        t1 = json.loads(cli(capsys, "emulate-ctl", "--truth", sock, "state")[1])["t_us"]
        t2 = json.loads(cli(capsys, "emulate-ctl", "--truth", sock, "state")[1])["t_us"]
        assert t0 < t1 == t2                 # it ran while resumed, stands still paused
    code, out, _ = cli(capsys, "ports", "--json")
    assert all(e["truth"] != sock for e in json.loads(out)["emulators"])   # gone on exit
