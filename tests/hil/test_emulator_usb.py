"""The emulated OpenCR's USB transmit path has the real core's semantics (CDC_Itf_Write,
variants/OpenCR/hw/usb_cdc/usbd_cdc_interface.c): a write is taken whole or refused, with no
host it is refused. The firmware then skips whole frames and never sends a partial one."""

from __future__ import annotations

from pathlib import Path

import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.hil.world import World, parse_fault

from tests.hil.harness import BOOT_S, BOOT_US

pytestmark = pytest.mark.hil
ROBOT = load()
RATE = ROBOT["telemetry_rate_hz"]


def _frames(data: bytes) -> tuple[list[P.Frame], int]:
    d = P.Decoder()
    frames = d.feed(data)
    return frames, d.stats.dropped


def test_no_host_no_bytes_then_whole_frames_again(emu_lib: Path) -> None:
    w = World.create(ROBOT, lib=emu_lib, private=True, seed=1)
    # robot times from power-on: the firmware starts after the IMU calibration (BOOT_US)
    w.faults([parse_fault(f"host-closed:at={BOOT_S + 1},until={BOOT_S + 2}", ROBOT)])
    w.run_until(BOOT_US + 1_000_000)
    before, bad = _frames(w.host_tx())
    assert len(before) >= RATE * 0.9 and bad == 0
    w.run_until(BOOT_US + 2_000_000)       # 1 s with the port closed
    closed = w.host_tx()
    refused = w.stats()["usb_writes_refused"]
    # telemetry_rate_hz frames per second were due: each refused, none sent
    assert refused >= RATE * 0.9
    assert len(closed) <= 2 * 256          # at most what was already on the wire at t=1 s
    w.run_until(BOOT_US + 3_000_000)
    after, bad = _frames(w.host_tx())
    assert len(after) >= RATE * 0.9 and bad == 0  # resumes on a frame boundary


def test_a_full_tx_ring_gets_no_partial_frame(emu_lib: Path) -> None:
    # a link that drains 1 byte/ms (about 1/3 of the telemetry stream): the 2 KB ring fills
    w = World.create(ROBOT, lib=emu_lib, private=True, seed=1, usb_bytes_per_ms=1)
    w.run_until(BOOT_US + 10_000_000)
    st = w.stats()
    assert st["usb_writes_refused"] > 0
    frames, bad = _frames(w.host_tx())
    assert bad == 0 and frames             # whatever crossed is whole frames only
    assert st["host_tx_bytes"] <= 10_000 + 64   # 1 byte/ms over the 10 s it ran
