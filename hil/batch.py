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
run with the firmware statics as a fresh load has them: a copy loaded once per process and
thread (:class:`_Copy`), its writable data put back to what dlopen left before each run.
"""

from __future__ import annotations

import ctypes as C
import os
import shutil
import struct
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

from balbot.hil.library_cache import nominal_robot as _nominal
from balbot.hil.library_cache import plant_library
from balbot.hil.lockstep import RECORD_US, SCENARIO_KINDS, Job, drive_scenario
from balbot.hil.world import World

__all__ = ["run_one"]

#: False: a fresh private copy per run, loaded and unloaded (the reference for the reset).
REUSE = True
_PT_LOAD, _PT_GNU_RELRO, _PF_W = 1, 0x6474E552, 2


def _writable(path: Path) -> list[tuple[int, int]]:
    """The (offset, size) from the load address of the library's data that a run may write
    (.data, .bss, .got.plt: the writable PT_LOAD segments less PT_GNU_RELRO, read-only once
    relocated); [] when ``path`` is not a 64-bit little-endian ELF file (then no reuse)."""
    head = path.read_bytes()[:64]
    if head[:6] != b"\x7fELF\x02\x01":
        return []
    phoff, = struct.unpack_from("<Q", head, 32)
    phentsize, phnum = struct.unpack_from("<HH", head, 54)
    with open(path, "rb") as fh:
        fh.seek(phoff)
        table = fh.read(phentsize * phnum)
    segs = [struct.unpack_from("<IIQQQQQQ", table, i * phentsize) for i in range(phnum)]
    relro_end = max((v + m for t, _f, _o, v, _p, _fs, m, _a in segs if t == _PT_GNU_RELRO),
                    default=0)
    out = []
    for t, flags, _o, vaddr, _p, _fs, memsz, _a in segs:
        if t == _PT_LOAD and flags & _PF_W:
            start = max(vaddr, min(relro_end, vaddr + memsz)) if relro_end > vaddr else vaddr
            if vaddr + memsz > start:
                out.append((start, vaddr + memsz - start))
    return out


def _load_address(lib: C.CDLL) -> int:
    """The library's load address: ``l_addr``, the first field of its link_map (dlinfo)."""
    libc = C.CDLL(None)
    lm = C.c_void_p()
    if libc.dlinfo(C.c_void_p(lib._handle), 2, C.byref(lm)) != 0:   # RTLD_DI_LINKMAP
        raise OSError("dlinfo failed")
    return C.c_size_t.from_address(lm.value).value


class _Copy:
    """A private copy of the library loaded once, with a copy of every byte of its writable
    data as dlopen left it (the firmware's and the world's statics, initialised or zero):
    writing those back makes it a fresh load again, without the file copy, dlopen,
    relocation and page faults of one (~7 ms of a ~110 ms run)."""

    def __init__(self, path: Path) -> None:
        fd, tmp = tempfile.mkstemp(prefix="balbot_emu_", suffix=".so")
        os.close(fd)
        try:
            shutil.copyfile(path, tmp)
            self.lib = C.CDLL(tmp)
        finally:
            os.unlink(tmp)          # dlopen keeps the mapping; nothing left behind
        base = _load_address(self.lib)
        self.regions = [(base + off, C.string_at(base + off, n)) for off, n in _writable(path)]

    def reset(self) -> C.CDLL:
        for addr, data in self.regions:
            C.memmove(addr, data, len(data))
        return self.lib


_FREE: dict[Path, list[_Copy]] = {}      # copies not in use, per library file
_LOCK = threading.Lock()


def _take(path: Path) -> _Copy | None:
    if not REUSE or sys.platform != "linux" or not _writable(path):
        return None
    with _LOCK:
        free = _FREE.setdefault(path, [])
        if free:
            return free.pop()
    return _Copy(path)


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
    kw: dict[str, Any] = {"seed": job.seed, "plant_robot": plant, "record_every_us": RECORD_US}
    copy = _take(lib)
    if copy is None:
        world = World.create(nominal, lib=lib, private=True, **kw)
        try:
            return drive(world, nominal, job)
        finally:
            handle = world.lib._handle
            del world
            import _ctypes

            _ctypes.dlclose(handle)
    try:
        return drive(World(copy.reset(), nominal, **kw), nominal, job)
    finally:
        with _LOCK:
            _FREE[lib].append(copy)
