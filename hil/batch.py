"""One closed-loop run in process: the C firmware + plant (the emulator library through
hil/world.py, no ptys) driven by a lockstep host loop, for one set of plant parameters.

    job = Job(plant={"body_mass": 3.1}, scenario=Scenario("circle", "circle"), seed=3)
    row = run_one(job)          # {"fell": False, "final_position_error_m": ..., ...}

Plant parameters are passed by name, the way ``--plant-param NAME=VALUE`` takes them: the
simulated robot is ``nominal.with_overrides(plant)`` (an unknown name is refused there). Its
run-time parameters (hil.plant.RUNTIME) go to the world as a vector at the start of the
run, so every robot of a sweep shares one library (built by hil/build.py, cached by the
compile-time digest). The firmware is always the nominal one.

A run is a function of (job) only: the world runs on the simulated clock, the host bytes go
in at fixed robot times (every ``HOST_PERIOD_US``), and the library copy is private to the
run (fresh firmware statics), then unloaded.
"""

from __future__ import annotations

import _ctypes
from typing import Any

from balbot.hil.library_cache import nominal_robot as _nominal
from balbot.hil.library_cache import plant_library
from balbot.hil.lockstep import RECORD_US, SCENARIO_KINDS, Job, drive_scenario
from balbot.hil.world import World

__all__ = ["run_one"]


def run_one(job: Job) -> dict[str, Any]:
    """One run; the row of results (see ROW_KEYS), plus ``series`` when asked."""
    nominal = _nominal()
    sc = job.scenario
    drive = drive_scenario
    if sc.kind == "calibrate":          # hil/sweep/calibration.py: UMBmark on this robot
        from balbot.hil.sweep.calibration import calibrate as drive
    elif sc.kind not in SCENARIO_KINDS:
        raise ValueError(f"scenario {sc.name}: kind must be one of {SCENARIO_KINDS}")
    plant = nominal.with_overrides(job.plant)          # refuses unknown names
    lib = plant_library(nominal, plant)
    world = World.create(nominal, lib=lib, private=True, seed=job.seed, plant_robot=plant,
                         record_every_us=RECORD_US)
    try:
        return drive(world, nominal, job)
    finally:
        handle = world.lib._handle
        del world
        _ctypes.dlclose(handle)
