"""codegen/emu_faults.toml is the one table of the emulator's faults: the C enum
(firmware/hal/emu/emu_fault_kinds.h), the `--fault` parser (hil/world.py) and the help
text come from it. Oracles: the C compiler (the enum values as compiled), the C world's
apply_fault (a case per kind), and hand-written specs with their expected (a, b)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
from balbot.codegen import emu_faults
from balbot.codegen.robot import load
from balbot.hil.build import EMU_DIR
from balbot.hil.world import FAULT_KINDS, FaultError, parse_fault

from tests.codegen.cnative import cc

ROBOT = load()


def test_the_c_header_is_the_render_of_todays_table() -> None:
    assert emu_faults.HEADER.read_text() == emu_faults.render_c(), \
        "firmware/hal/emu/emu_fault_kinds.h is stale: python -m balbot.codegen.emu_faults"


def test_the_compiled_enum_has_the_parsers_codes(tmp_path: Path) -> None:
    kinds = emu_faults.load()
    probe = tmp_path / "probe.c"
    probe.write_text('#include <stdio.h>\n#include "emu_fault_kinds.h"\nint main(void) {\n'
                     + "".join(f'  printf("{k.name} %d\\n", (int){k.c_name});\n'
                               for k in kinds.values()) + "  return 0;\n}\n")
    subprocess.run([cc(), "-std=c11", "-Wall", "-Wextra", "-Werror", f"-I{EMU_DIR}",
                    str(probe), "-o", str(tmp_path / "probe")], check=True)
    out = subprocess.run([str(tmp_path / "probe")], capture_output=True, text=True,
                         check=True).stdout
    assert {n: int(v) for n, v in re.findall(r"(\S+) (\d+)", out)} == \
        {n: code for n, (code, _d) in FAULT_KINDS.items()}
    # the two a test driver passes by number (tests/hil/test_emulator_build.py: push is 1)
    assert FAULT_KINDS["push"][0] == 1 and FAULT_KINDS["host-closed"][0] == 12


def test_every_kind_has_its_effect_in_the_c_world() -> None:
    text = (EMU_DIR / "emu_faults.c").read_text()
    missing = [k.c_name for k in emu_faults.load().values() if f"case {k.c_name}:" not in text]
    assert not missing, f"emu_faults.c apply_fault has no case for {missing}"


@pytest.mark.parametrize("spec, a, b, undo", [
    ("push:force=30,duration=0.2", 30.0, 0.2, None),
    ("step:side=right", 1.0, 1.0, None),
    ("servo-stall:id=4", 3.0, 0.0, None),                 # ids 1..4 = roles 0..3 (robot.toml)
    ("imu-bias:axis=roll,value=-1.5", 0.0, -1.5, None),
    ("imu-fail:at=1,until=2", 1.0, 0.0, (2_000_000, 0.0, 0.0)),
    ("link-garble:p=0.25,until=3", 0.25, 0.0, (3_000_000, 0.0, 0.0)),
])
def test_specs_give_the_c_world_its_a_and_b(spec, a, b, undo) -> None:
    f = parse_fault(spec, ROBOT)
    assert (f.a, f.b, f.undo) == (a, b, undo)


def test_every_kind_is_in_the_help_and_the_help_examples_parse() -> None:
    text = emu_faults.help_examples()
    for name, k in emu_faults.load().items():
        assert k.example.split(":")[0] == name and k.example in text
        parse_fault(k.example, ROBOT)


@pytest.mark.parametrize("line, message", [
    ('push2 = { code = 1, keys = { at = 0.0 } }', "code 1 is not new"),
    ('x = { code = 99, keys = { at = 0.0 }, a = "force" }', "names no key"),
    ('x = { code = 99, keys = { at = 0.0, until = -1.0 } }', "undo"),
    ('x = { code = 99, keys = { at = 0.0 }, colour = 1 }', "unknown entries"),
])
def test_a_bad_table_line_is_refused(tmp_path: Path, line: str, message: str) -> None:
    bad = tmp_path / "faults.toml"
    bad.write_text(emu_faults.SPEC_PATH.read_text() + line + "\n")
    with pytest.raises(emu_faults.FaultTableError, match=message):
        emu_faults.load(bad)


def test_one_line_adds_a_kind(tmp_path: Path) -> None:
    spec = tmp_path / "faults.toml"
    spec.write_text(emu_faults.SPEC_PATH.read_text() + 'ballast = { code = 99, keys = '
                    '{ at = 0.0, kg = 1.0 }, a = "kg", example = "ballast:kg=1" }\n')
    kinds = emu_faults.load(spec)
    assert kinds["ballast"].code == 99 and kinds["ballast"].c_name == "EMU_F_BALLAST"
    assert "EMU_F_BALLAST = 99," in emu_faults.render_c(spec)
    with pytest.raises(FaultError, match="unknown fault 'ballast'"):   # not in today's table
        parse_fault("ballast", ROBOT)
