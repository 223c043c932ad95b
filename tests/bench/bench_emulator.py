"""The emulated OpenCR: how fast it runs without a host, how long a setpoint takes from the
host's pty to the plant, and a bounded fuzz run of the firmware's link input path."""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any

from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.hil.build import build_emulator
from balbot.hil.world import World

SIM_SECONDS = 60.0
SETPOINTS = 60
FUZZ_RUNS = 20_000


def _realtime_factor(lib: Path) -> float:
    """Robot s per wall s: firmware at 200 Hz balancing, plant at 1 kHz, no host."""
    w = World.create(load(), lib=lib, private=True, seed=1)
    w.run_until(10_000)
    w.host_rx(P.encode(P.ModeMsg(mode=P.Mode.BALANCE, controller=0), 1))
    w.run_until(100_000)
    t0 = time.perf_counter()
    w.run_until(int((SIM_SECONDS + 0.1) * 1e6))
    wall = time.perf_counter() - t0
    w.host_tx()
    w.records()
    return SIM_SECONDS / wall


def _setpoint_latency(lib: Path) -> dict[str, float]:
    """Setpoints sent by host.link over the pty to the emulator at real time (--speed 1).

    ``setpoint_to_actuation_ms``: from the robot time just before the host writes the frame
    (asked over the truth socket, so it over-counts by that round trip) to the plant using
    the goals computed from it: pty + pacing delivery, the wait for the next control step
    (0..5 ms) and the actuation latency of robot.toml (5 ms). ``..._delivery_ms``: the pty +
    pacing part alone."""
    from balbot.hil.truth import EmulatorProcess
    from balbot.host.link import Robot

    total, delivery = [], []
    with EmulatorProcess(speed="1", seed=1, lib=lib) as emu:
        truth = emu.truth
        assert truth is not None
        with Robot.connect(emu.port) as robot:
            robot.set_mode("teleop")
            last = truth.stats()["rx_to_actuation_count"]
            for k in range(SETPOINTS):
                before = truth.t_us()
                robot.send_setpoint(0.05 if k % 2 else 0.0, 0.0)
                time.sleep(0.015)                   # > one control period + latency
                st = truth.stats()
                if st["rx_to_actuation_count"] > last and st["last_rx_us"] >= before:
                    d = (st["last_rx_us"] - before) / 1e3
                    delivery.append(d)
                    total.append(d + st["rx_to_actuation_us"] / 1e3)
                last = st["rx_to_actuation_count"]
                time.sleep(0.005 * (k % 3))         # spread the phase against the period
    return {"setpoint_to_actuation_ms": statistics.median(total),
            "setpoint_to_actuation_ms_max": max(total),
            "setpoint_delivery_ms": statistics.median(delivery),
            "setpoint_samples": float(len(total))}


def run() -> dict[str, Any]:
    lib = build_emulator().path
    out: dict[str, Any] = {"emulator_realtime_factor": round(_realtime_factor(lib), 1)}
    out.update({k: round(v, 2) for k, v in _setpoint_latency(lib).items()})
    from balbot.hil.fuzz import fuzz

    res = fuzz(runs=FUZZ_RUNS, out=Path("build/bench-fuzz"))
    out.update(fuzz_executions=res.executions, fuzz_crashes=res.crashes,
               fuzz_execs_per_s=round(res.executions / res.seconds) if res.seconds else 0)
    return out
