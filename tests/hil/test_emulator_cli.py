"""`balbot emulate` as a user meets it: the banner, the Dynamixel bridge port driven by the
real dynamixel-sdk, and a clean exit on Ctrl-C / SIGTERM."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from balbot.codegen.robot import load
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS, PacketHandler, PortHandler

from tests.hil.harness import BOOT_S, Session

pytestmark = pytest.mark.hil
ROBOT = load()
IDS = [int(ROBOT[k]) for k in ("wheel_id_left", "wheel_id_right", "knee_id_left",
                               "knee_id_right")]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_emulate_prints_its_ports_first_and_cleans_up_on_a_signal(emu_lib: Path, sig) -> None:
    p = subprocess.Popen([sys.executable, "-m", "balbot.cli.main", "emulate", "--speed", "1",
                          "--lib", str(emu_lib)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    assert p.stdout is not None
    lines = [p.stdout.readline().rstrip("\n") for _ in range(3)]
    assert lines[0].startswith("port: /dev/pts/")
    assert lines[1].startswith("dxl-port: /dev/pts/")
    assert lines[2].startswith("truth: ")
    port, dxl, sock = (line.split(": ", 1)[1] for line in lines)
    assert stat.S_ISCHR(os.stat(port).st_mode) and stat.S_ISCHR(os.stat(dxl).st_mode)
    assert stat.S_ISSOCK(os.stat(sock).st_mode)
    born = {pts: os.stat(pts).st_ctime_ns for pts in (port, dxl)}
    time.sleep(0.2)
    p.send_signal(sig)
    out, err = p.communicate(timeout=10)
    assert p.returncode == 0, err
    assert not os.path.exists(sock) and not os.path.exists(os.path.dirname(sock))
    # the ptys go with their masters; another process may get the same number at once (the
    # kernel reuses the lowest free one), which is a new device with a new ctime
    for pts, ctime in born.items():
        assert not os.path.exists(pts) or os.stat(pts).st_ctime_ns != ctime, pts


def _dxl(path: str) -> tuple[PortHandler, _Sdk]:
    port = PortHandler(path)
    assert port.openPort()
    assert port.setBaudRate(int(ROBOT["dxl_baud"]))     # closes and reopens the pty
    return port, _Sdk(port)


class _Sdk:
    """PacketHandler calls on one port (``pk.ping(id)`` for ``PacketHandler.ping(port, id)``)."""

    def __init__(self, port: PortHandler) -> None:
        self.port, self.pk = port, PacketHandler(2.0)

    def __getattr__(self, name: str) -> Callable[..., Any]:
        fn = getattr(self.pk, name)
        return lambda *args: fn(self.port, *args)


def test_the_dynamixel_bridge_answers_the_sdk_from_the_same_servos(
        session: Callable[..., Session], dxl_latency: None) -> None:
    # Paused past boot (the firmware has configured its servos): robot time stands still
    # while the SDK talks, and the emulator waits in select() on the bridge's pty, so it
    # answers as soon as it is scheduled, however busy the machine.
    s = session(seed=1)
    s.step(BOOT_S + 0.1)
    port, pk = _dxl(s.emu.dxl_port)
    try:
        for dxl_id in IDS:
            model, res, err = pk.ping(dxl_id)
            assert (model, res, err) == (1020, COMM_SUCCESS, 0)     # XM430-W350's model number
        mode, res, _ = pk.read1ByteTxRx(IDS[0], 11)
        assert res == COMM_SUCCESS and mode == 1            # wheels: velocity mode
        mode, res, _ = pk.read1ByteTxRx(IDS[2], 11)
        assert res == COMM_SUCCESS and mode == 3            # knees: position mode
        knee, res, _ = pk.read4ByteTxRx(IDS[2], 132)
        assert res == COMM_SUCCESS and knee == int(ROBOT["knee_zero_ticks"])
        # the bridge writes the servo the firmware drives: LED on, seen in the world
        assert pk.write1ByteTxRx(IDS[1], 65, 1)[0] == COMM_SUCCESS
        led, res, _ = pk.read1ByteTxRx(IDS[1], 65)
        assert (led, res) == (1, COMM_SUCCESS)
        # pull a servo's cable: it answers nothing any more
        s.truth.fault(f"servo-missing:id={IDS[3]}")
        s.step(0.005)                  # a fault takes effect as robot time runs on
        _, res, _ = pk.ping(IDS[3])
        assert res == COMM_RX_TIMEOUT
        _, res, _ = pk.ping(IDS[2])                         # the others still do
        assert res == COMM_SUCCESS
    finally:
        port.closePort()


def test_return_delay_time_set_over_the_bridge_slows_the_firmwares_bus_reads(
        emu_lib: Path, dxl_latency: None) -> None:
    s = Session(emu_lib, seed=1)
    try:
        robot = s.connect()
        s.run(0.3)
        # the least over a few frames: one period in 20 also re-sends torque-off (idle)
        before = min(t["loop_time_us"] for t in s.telemetry[-10:])
        port, pk = _dxl(s.emu.dxl_port)
        try:
            for dxl_id in IDS:          # EEPROM: torque is off in idle, so it is writable
                assert pk.write1ByteTxRx(dxl_id, 9, 250)[0] == COMM_SUCCESS
        finally:
            port.closePort()
        s.telemetry.clear()
        s.run(0.3)
        after = min(t["loop_time_us"] for t in s.telemetry[-10:])
        # idle: one Sync Read per period, 8 bytes from 4 servos at 1 Mbit/s, 10 bits a byte:
        # instruction 10 + 4 + 4 bytes, then per servo a status of 10 + 1 + 8 bytes; then
        # the zero wheel goals and the knee goals, two Sync Writes of 4 bytes to 2 servos
        byte_us = 10e6 / ROBOT["dxl_baud"]
        assert before == pytest.approx((18 + 4 * 19 + 2 * (14 + 2 * 5)) * byte_us, abs=1)
        # plus 4 servos x 250 x 2 us of Return Delay Time
        assert after - before == pytest.approx(4 * 250 * 2, abs=1)
        assert robot.info is not None
    finally:
        s.close()
