"""codegen/xm430.toml: the XM430-W350 control table written once, rendered for C
(balbot_xm430.h) and Python (common/xm430.py). Oracle: the ROBOTIS e-Manual's XM430-W350
control table, copied into this test by hand (address, size, initial value)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
from balbot.codegen import xm430
from balbot.common import xm430 as rendered
from balbot.hil import dxl_control_table as ct

from tests.codegen.cnative import cc
from tests.firmware.build import WARNINGS

# e-Manual XM430-W350, "Control Table of EEPROM Area" / "of RAM Area" (Protocol 2.0)
E_MANUAL = {"MODEL_NUMBER": (0, 2, 1020), "FIRMWARE_VERSION": (6, 1, None), "ID": (7, 1, 1),
            "BAUD_RATE": (8, 1, 1), "RETURN_DELAY_TIME": (9, 1, 250), "DRIVE_MODE": (10, 1, 0),
            "OPERATING_MODE": (11, 1, 3), "VELOCITY_LIMIT": (44, 4, 350),
            "MAX_POSITION_LIMIT": (48, 4, 4095), "MIN_POSITION_LIMIT": (52, 4, 0),
            "SHUTDOWN": (63, 1, 52), "TORQUE_ENABLE": (64, 1, 0),
            "HARDWARE_ERROR_STATUS": (70, 1, 0), "VELOCITY_I_GAIN": (76, 2, 1920),
            "VELOCITY_P_GAIN": (78, 2, 100), "BUS_WATCHDOG": (98, 1, 0),
            "GOAL_VELOCITY": (104, 4, None), "PROFILE_ACCELERATION": (108, 4, 0),
            "PROFILE_VELOCITY": (112, 4, 0), "GOAL_POSITION": (116, 4, None),
            "PRESENT_VELOCITY": (128, 4, None), "PRESENT_POSITION": (132, 4, None),
            "PRESENT_INPUT_VOLTAGE": (144, 2, None), "PRESENT_TEMPERATURE": (146, 1, None)}


def test_python_module_is_the_render_of_todays_table() -> None:
    assert Path(rendered.__file__).read_text() == xm430.render_py(xm430.load()), \
        "common/xm430.py is stale: python -m balbot.codegen.xm430"


@pytest.mark.parametrize("name", sorted(E_MANUAL))
def test_python_table_matches_the_e_manual(name: str) -> None:
    addr, size, default = E_MANUAL[name]
    assert int(getattr(ct.Addr, name)) == addr
    f = ct.FIELDS[addr]
    assert f.size == size
    if default is not None:
        assert f.default == default
    assert f.eeprom == (addr < 64)          # e-Manual: EEPROM area 0-63, RAM from 64


def test_c_header_matches_the_e_manual(tmp_path: Path) -> None:
    (h,) = xm430.generate_c(tmp_path)
    probe = tmp_path / "probe.c"
    body = "".join(f'  printf("{n} %u %u\\n", (unsigned)XM430_ADDR_{n}, '
                   f"(unsigned)XM430_SIZE_{n});\n" for n in E_MANUAL)
    probe.write_text('#include <stdio.h>\n#include "balbot_xm430.h"\n'
                     "int main(void) {\n  static const unsigned rates[] = XM430_BAUD_RATES;\n"
                     '  printf("RATE3 %u\\n", rates[3]);\n' + body + "  return 0;\n}\n")
    exe = tmp_path / "probe"
    subprocess.run([cc(), "-std=c11", *WARNINGS, f"-I{h.parent}", str(probe), "-o", str(exe)],
                   check=True)
    got = dict(re.findall(r"(\w+) (\d+ ?\d*)", subprocess.run(
        [str(exe)], check=True, capture_output=True, text=True).stdout))
    assert got.pop("RATE3") == "1000000"      # Baud Rate 3 = 1 Mbps (e-Manual)
    assert {n: tuple(map(int, v.split())) for n, v in got.items()} == \
        {n: (a, s) for n, (a, s, _d) in E_MANUAL.items()}


def test_overlapping_fields_are_refused(tmp_path: Path) -> None:
    text = xm430.SPEC_PATH.read_text().replace("addr = 6,   size = 1", "addr = 5,   size = 1")
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(xm430.TableError, match="firmware_version"):
        xm430.load(bad)
