"""Both edges of every bound: each live-tunable parameter of robot.toml, set in the compiled
firmware (the emulator's library, balbot_param_set through ctypes), is accepted at its min
and at its max (bounds are inclusive) and refused one float step outside either, unchanged.

The bounds are read from robot.toml itself (tomllib), not through codegen: the oracle is the
file, the thing checked is the table the generator compiled into the firmware."""

from __future__ import annotations

import ctypes as C
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from balbot.hil.world import World

from balbot.paths import PACKAGE_ROOT

pytestmark = pytest.mark.hil


class ParamDef(C.Structure):  # balbot_config.h: { const char *name; float value, min, max; }
    _fields_ = [("name", C.c_char_p), ("value", C.c_float), ("min", C.c_float),
                ("max", C.c_float)]


def _toml_tunables() -> dict[str, dict[str, float]]:
    """[gains.*], [safety], [build] and telemetry_rate_hz (docs/design.md: the live-tunable
    ones), in file order (the firmware's param ids)."""
    doc = tomllib.loads((PACKAGE_ROOT / "codegen" / "robot.toml").read_text())
    out: dict[str, dict[str, float]] = {}
    for sec, entries in doc.items():          # tomllib keeps the file's order
        if sec == "gains":
            for sub in entries.values():
                out.update(sub)
        elif sec in ("safety", "build"):
            out.update(entries)
        elif "telemetry_rate_hz" in entries:
            out["telemetry_rate_hz"] = entries["telemetry_rate_hz"]
    return out


TOML = _toml_tunables()


@pytest.fixture(scope="module")
def fw(emu_lib: Path) -> C.CDLL:
    w = World.create(lib=emu_lib, private=True)     # its own firmware instance
    w.boot()
    lib = w.lib
    lib.balbot_param_count.restype = C.c_size_t
    lib.balbot_param_set.argtypes = [C.c_uint16, C.c_float]
    lib.balbot_param_set.restype = C.c_bool
    lib.balbot_param_get.argtypes = [C.c_uint16, C.POINTER(C.c_float)]
    lib.balbot_param_get.restype = C.c_bool
    lib.balbot_param_refusal.argtypes = [C.c_uint16, C.c_float]
    lib.balbot_param_refusal.restype = C.c_char_p
    lib._world = w  # keep it alive
    return lib


def _table(fw: C.CDLL) -> dict[str, int]:
    n = int(fw.balbot_param_count())
    defs = (ParamDef * n).in_dll(fw, "balbot_param_defs")
    return {defs[i].name.decode(): i for i in range(n)}


def _get(fw: C.CDLL, pid: int) -> float:
    v = C.c_float()
    assert fw.balbot_param_get(pid, C.byref(v))
    return v.value


def test_the_firmware_table_holds_every_tunable_of_robot_toml(fw) -> None:
    assert list(_table(fw)) == list(TOML)
    for name, spec in TOML.items():
        assert {"min", "max"} <= set(spec), f"{name}: a tunable needs both bounds"


def _f32(x: float) -> np.float32:
    return np.float32(x)


def _stable_partner(fw: C.CDLL, table: dict[str, int], name: str, edge: str) -> None:
    """r1/r2 also obey the stability rule r2 < limit * r1 (tests/firmware/test_params.py):
    for r1's min and r2's max, move the other one to the edge that keeps the pair stable."""
    if name == "r1" and edge == "min":
        assert fw.balbot_param_set(table["r2"], _f32(TOML["r2"]["min"]))
    if name == "r2" and edge == "max":
        assert fw.balbot_param_set(table["r1"], _f32(TOML["r1"]["max"]))


@pytest.mark.parametrize("name", list(TOML))
def test_every_bound_is_inclusive_and_one_step_outside_is_refused(fw, name: str) -> None:
    table = _table(fw)
    pid = table[name]
    lo, hi, default = (_f32(TOML[name][k]) for k in ("min", "max", "value"))
    assert lo <= default <= hi
    for edge, value, outside in (("min", lo, np.nextafter(lo, _f32(-math.inf))),
                                 ("max", hi, np.nextafter(hi, _f32(math.inf)))):
        _stable_partner(fw, table, name, edge)
        assert fw.balbot_param_set(pid, value), (
            f"{name} = {value} ({edge}) refused: {fw.balbot_param_refusal(pid, value)}")
        assert _get(fw, pid) == value
        assert not fw.balbot_param_set(pid, outside), f"{name} = {outside!r} accepted"
        assert fw.balbot_param_refusal(pid, outside) == b"outside [min, max]"
        assert _get(fw, pid) == value            # a refused set changes nothing
        _defaults(fw, table, name)


def _defaults(fw: C.CDLL, table: dict[str, int], name: str) -> None:
    """Back to the defaults (twice: r1/r2 may only go back in one order, see above)."""
    for _ in range(2):
        ok = [fw.balbot_param_set(table[o], _f32(TOML[o]["value"])) for o in ("r1", "r2", name)]
    assert all(ok)


@pytest.mark.parametrize("name,value,why", [
    ("wheel_dir_left", 0.0, b"wheel_dir: +1 or -1"),       # a sign: +1 or -1, never 0
    ("wheel_dir_right", 0.5, b"a whole number"),
    ("imu_orientation", 2.5, b"a whole number"),          # an index of the 24
    ("knee_zero_ofs_left", 10.25, b"a whole number"),     # servo ticks
])
def test_build_parameters_take_only_what_a_build_can_be(fw, name: str, value: float,
                                                        why: bytes) -> None:
    table = _table(fw)
    assert fw.balbot_param_refusal(table[name], _f32(value)) == why
    assert not fw.balbot_param_set(table[name], _f32(value))
    assert _get(fw, table[name]) == _f32(TOML[name]["value"])
