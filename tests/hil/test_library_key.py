"""The emulator library a sweep runs is keyed by what it is made from (hil/library_cache.py
sources_key: the import closure of the generating modules, their data files, the firmware
tree, the compiler): an edit of any of them gives a new library, never a stale one.

Edits are made in a temporary copy of the checkout (as tests/mutations.py makes one), whose
packages are imported in place of the editable install."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from balbot.hil.library_cache import import_closure, sources_key

from tests.mutations import _copy


@pytest.fixture(scope="module")
def copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    dest = tmp_path_factory.mktemp("checkout")
    _copy(dest)
    return dest


def test_the_closure_reaches_every_plant_module_through_the_lazy_imports(copy: Path) -> None:
    closure = {str(p.relative_to(copy)) for p in import_closure(copy)}
    # hil/build.py imports the plant only inside its functions; the plant imports its parts
    # with relative imports
    plant = {str(p.relative_to(copy)) for p in (copy / "hil" / "plant").glob("*.py")}
    assert plant and plant <= closure
    assert {"hil/build.py", "codegen/controllers.py", "codegen/c_backend.py"} <= closure


def test_editing_any_file_under_hil_plant_changes_the_library_key(copy: Path) -> None:
    base = sources_key(copy)
    assert sources_key(copy) == base                       # a function of content only
    files = sorted(p for p in (copy / "hil" / "plant").rglob("*") if p.is_file()
                   and "__pycache__" not in p.parts)
    assert files
    for f in files:
        text = f.read_bytes()
        f.write_bytes(text + b"\n# edited\n")
        try:
            assert sources_key(copy) != base, f"{f.relative_to(copy)}: edit not seen"
        finally:
            f.write_bytes(text)
    assert sources_key(copy) == base
    # and the compiler's extra flags (hil/build.py adds BALBOT_EMU_CFLAGS to every compile)
    os.environ["BALBOT_EMU_CFLAGS"] = "-DBALBOT_KEY_TEST"
    try:
        assert sources_key(copy) != base
    finally:
        del os.environ["BALBOT_EMU_CFLAGS"]


_BUILD = """
import hashlib, json, sys
from balbot.hil.library_cache import nominal_robot as _nominal, plant_library
n = _nominal()
lib = plant_library(n, n)
print(json.dumps({"lib": str(lib), "sha": hashlib.sha256(lib.read_bytes()).hexdigest()}))
"""


def _library(copy: Path, build: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "BALBOT_BUILD_DIR")}
    env.update(PYTHONPATH=str(copy), BALBOT_BUILD_DIR=str(build))
    r = subprocess.run([sys.executable, "-c", _BUILD], cwd=copy, env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert Path(out["lib"]).is_relative_to(build)           # the copy's, not the checkout's
    return out


def test_editing_the_battery_model_gives_the_sweep_a_new_library(copy: Path,
                                                                 tmp_path: Path) -> None:
    """The failure this guards against: the supply model edited, the sweep's cache marker
    unchanged, the old library run."""
    build = tmp_path / "build"
    first = _library(copy, build)
    assert _library(copy, build) == first                  # cached: the same library
    battery = copy / "hil" / "plant" / "battery.py"
    text = battery.read_text()
    # a 1 % lower supply everywhere (wrapped, so the edit holds whatever the model's body)
    battery.write_text(text + "\n\n_supply_voltage = supply_voltage\n\n\n"
                       "def supply_voltage(*a, **k):  # noqa\n"
                       "    return 0.99 * _supply_voltage(*a, **k)\n")
    try:
        second = _library(copy, build)
    finally:
        battery.write_text(text)
    assert second["sha"] != first["sha"], "the sweep ran the library built before the edit"
    third = _library(copy, build)                          # edit undone: the first again
    assert third["sha"] != second["sha"]
