"""The fault matrix (issue 22): every emulator fault at two times, while balancing in place
and while driving (teleop at 0.3 m/s, a setpoint every 50 ms: the host side of `track`
reduced to what the firmware sees), each run in its own emulated board (World, robot time,
1 ms truth records). A run is classified from ground truth and telemetry only:

- keeps balancing: upright (|pitch| < 15 deg) to the end, wheels' torque on, no latched
  fault;
- stops safely: within 1 s of the fault both wheels are off or still (torque off, or goal
  velocity 0: a tripped Bus Watchdog) and stay so to the end, with a named fault bit in the
  telemetry (or, after a hang, the board reset by its IWDG and back in mode idle);
- runaway: a wheel still commanded (torque on and a goal velocity) 1 s after the firmware
  hung or after a latched fault.

Figures: fault_matrix_runs, fault_safe_rate (must be 1.0), fault_runaway_runs (0),
silent_servo_blocked_ms (the longest control step with a wheel silent: <= one period),
hang_to_wheel_stop_ms (hang -> both wheels' goal 0 by their Bus Watchdog: <= 150)."""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.hil.build import build_emulator
from balbot.hil.world import World, parse_fault, record_dict

from tests.hil.harness import BOOT_US

ROBOT = load()
T_US = int(1e6 / ROBOT["control_rate_hz"])
ARM_US = BOOT_US + 400_000            # booted, attitude settled
AFTER_US = 2_500_000                  # observed after the fault
# fault -> what a safe outcome is ("keep": keeps balancing; "stop": stops safely)
FAULTS: dict[str, str] = {
    "servo-missing:id=1": "stop", "servo-missing:id=3": "stop", "servo-stall:id=2": "stop",
    "torque-lost:id=1": "keep", "hang": "stop", "imu-fail": "stop",
    "host-silence": "keep", "bus-drop:p=0.02": "keep",
    "bus-corrupt:p=0.05,kind=truncated": "keep", "bus-corrupt:p=0.05,kind=crc": "keep",
    "servo-reboot:id=1": "stop", "servo-reboot:id=4": "stop", "servo-brownout": "stop",
    "push:force=10,duration=0.1": "keep", "battery:v=10.8": "keep",
}
TIMES_S = (1.0, 2.3)                  # after arming
PHASES = ("balance", "drive")
LATCHING = P.Fault.MOTOR_MISSING | P.Fault.MOTOR_ERROR | P.Fault.IMU | P.Fault.TILT | \
    P.Fault.SERVO_SETUP


def _tel(w: World, dec: P.Decoder, out: list[Any]) -> None:
    out += [f.msg for f in dec.feed(w.host_tx()) if f.name == "telemetry"]


def _run(job: tuple[str, str, float, str]) -> dict[str, Any]:
    spec, phase, at_s, lib = job
    w = World.create(ROBOT, lib=Path(lib), private=True, seed=11, record_every_us=1000)
    dec, tel, seq = P.Decoder(), [], 1
    w.run_until(ARM_US)
    w.host_tx()
    recs: list[dict[str, Any]] = []
    mode = P.Mode.TELEOP if phase == "drive" else P.Mode.BALANCE
    w.host_rx(P.encode(P.ModeMsg(mode=mode, controller=0), seq))
    t_fault = ARM_US + int(at_s * 1e6)
    kind = spec.split(":")[0]
    sep = "," if ":" in spec else ":"
    f = parse_fault(f"{spec}{sep}at={t_fault / 1e6:.6f}", ROBOT)
    w.fault(f)
    # a hang: the IWDG (2 s) resets the board, cIMU calibrates again (~1.3 s), then idle
    end = t_fault + (AFTER_US + 2_000_000 if kind == "hang" else AFTER_US)
    while w.t_us < end:
        seq = (seq + 1) & 0xFF
        if phase == "drive":
            w.host_rx(P.encode(P.SetpointMsg(v=0.3, w=0.0, knee_height=0.0), seq))
        else:
            w.host_rx(P.encode(P.HeartbeatMsg(host_time_ms=0), seq))
        w.run_until(w.t_us + 50_000)
        _tel(w, dec, tel)
        recs += [record_dict(r) for r in w.records()]      # (the ring holds 4096)
    stats = w.stats()
    after = [r for r in recs if r["t_us"] >= t_fault]
    tel_after = [t for t in tel if t.t_us >= t_fault]

    def still(r: dict[str, Any]) -> bool:   # both wheels off, or their goals 0
        return (r["torque_enable"][0] == 0 and r["torque_enable"][1] == 0) or (
            r["u"][0] == 0 and r["u"][1] == 0)

    upright = all(abs(r["pitch"]) < math.radians(15) for r in after)
    driving_end = after[-1]["torque_enable"][:2] == [1, 1]
    latched = any(t.faults & LATCHING for t in tel_after)
    keep = upright and driving_end and not (tel_after and tel_after[-1].faults & LATCHING)
    stop_at = next((r["t_us"] for r in after
                    if still(r) and all(still(q) for q in after if q["t_us"] >= r["t_us"])),
                   None)
    reset = stats["board_resets"] > 0
    named = latched or (reset and tel_after and tel_after[-1].mode == P.Mode.IDLE)
    stopped = stop_at is not None and stop_at - t_fault <= 1_000_000 and bool(named)
    # runaway: a wheel still driven 1 s after a hang or a latched fault
    t_latch = next((t.t_us for t in tel_after if t.faults & LATCHING), None)
    t_bad = t_fault if kind == "hang" else t_latch
    runaway = t_bad is not None and any(
        not still(r) for r in after if r["t_us"] >= t_bad + 1_000_000)
    hang_stop_ms = None
    if kind == "hang":
        first = next((r["t_us"] for r in after if still(r)), None)
        hang_stop_ms = None if first is None else (first - t_fault) / 1000.0
    blocked_ms = None
    if spec == "servo-missing:id=1":
        blocked_ms = max((t.loop_time_us for t in tel_after), default=0) / 1000.0
    return {"spec": spec, "phase": phase, "at": at_s, "expect": FAULTS[spec],
            "keep": keep, "stopped": stopped, "safe": keep or stopped, "runaway": runaway,
            "overruns": tel[-1].overruns if tel else None, "hang_stop_ms": hang_stop_ms,
            "blocked_ms": blocked_ms}


def run() -> dict[str, object]:
    lib = str(build_emulator(ROBOT).path)
    jobs = [(spec, phase, at, lib) for spec in FAULTS for phase in PHASES for at in TIMES_S]
    with ProcessPoolExecutor(max_workers=2) as ex:
        rows = list(ex.map(_run, jobs))
    unsafe = [(r["spec"], r["phase"], r["at"]) for r in rows if not r["safe"]]
    if unsafe:
        print("unsafe runs:", unsafe)
    hang = [r["hang_stop_ms"] for r in rows if r["hang_stop_ms"] is not None]
    blocked = [r["blocked_ms"] for r in rows if r["blocked_ms"] is not None]
    return {
        "fault_matrix_runs": len(rows),
        "fault_safe_rate": sum(r["safe"] for r in rows) / len(rows),
        "fault_runaway_runs": sum(r["runaway"] for r in rows),
        "fault_outcome_as_expected_rate": sum(
            (r["keep"] if r["expect"] == "keep" else r["stopped"]) for r in rows) / len(rows),
        "silent_servo_blocked_ms": max(blocked) if blocked else float("nan"),
        "hang_to_wheel_stop_ms": max(hang) if hang else float("nan"),
    }
