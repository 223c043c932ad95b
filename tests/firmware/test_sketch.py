"""`balbot gen` / `make firmware`: the rendered sketch folder, its banners and constants, and
the portable core compiling -Werror with every host compiler (gcc, clang, g++ as C++11)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
from balbot.cli.main import main
from balbot.codegen import robot as robot_description

from tests.firmware.build import WARNINGS, compile_c, generate, require_tool

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def sketch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("gen")
    assert main(["gen", "--out", str(out)]) == 0
    return out / "balbot"


def test_gen_writes_a_complete_arduino_sketch_folder(sketch: Path) -> None:
    assert (sketch / "balbot.ino").is_file()
    src = {p.name for p in (sketch / "src").iterdir()}
    assert {"balbot.h", "balbot.c", "hal.h", "link.c", "link.h", "balbot_blocks.c",
            "balbot_blocks.h", "balbot_config.h", "balbot_params.c", "balbot_proto.c",
            "balbot_proto.h", "hal_opencr.cpp", "hal_opencr.h"} <= src


def test_every_generated_or_copied_file_has_a_banner_with_source_and_hash(sketch: Path) -> None:
    for p in [sketch / "balbot.ino", *(sketch / "src").glob("*.[ch]*")]:
        head = p.read_text().splitlines()[0]
        assert re.search(r"GENERATED|COPIED", head), p.name
        assert re.search(r"[0-9a-f]{8,}", head), p.name  # a content hash or digest


def test_the_sketch_carries_ids_rates_and_limits_from_the_robot_description(sketch: Path
                                                                            ) -> None:
    robot = robot_description.load()
    cfg = (sketch / "src" / "balbot_config.h").read_text()
    assert f"#define BALBOT_DXL_ID_WHEEL_L {int(robot['wheel_id_left'])} " in cfg
    assert f"#define BALBOT_DXL_ID_KNEE_R {int(robot['knee_id_right'])} " in cfg
    assert f"#define BALBOT_DXL_BAUD {int(robot['dxl_baud'])} " in cfg
    assert f"#define BALBOT_CONTROL_RATE_HZ {int(robot['control_rate_hz'])} " in cfg
    assert f"#define BALBOT_WHEEL_GOAL_LIMIT {int(robot['velocity_limit_units'])} " in cfg
    assert f'#define BALBOT_ROBOT_DIGEST "{robot.digest()}"' in cfg
    params = (sketch / "src" / "balbot_params.c").read_text()
    tun = robot.tunables()
    assert f"#define BALBOT_PARAM_COUNT {len(tun)}u" in cfg
    names = re.findall(r'\{"(\w+)", ', params)
    assert names == [p.name for p in tun]  # param id = index in robot.tunables()


def test_overrides_change_the_generated_constants(tmp_path: Path) -> None:
    assert main(["gen", "--out", str(tmp_path), "--set", "wheel_id_left=7"]) == 0
    cfg = (tmp_path / "balbot" / "src" / "balbot_config.h").read_text()
    assert "#define BALBOT_DXL_ID_WHEEL_L 7 " in cfg


def test_a_bad_override_is_one_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                           ) -> None:
    assert main(["gen", "--out", str(tmp_path), "--set", "no_such_param=1"]) == 2
    assert "no_such_param" in capsys.readouterr().err


def test_regenerating_removes_stale_files(tmp_path: Path) -> None:
    assert main(["gen", "--out", str(tmp_path)]) == 0
    stale = tmp_path / "balbot" / "src" / "old.c"
    stale.write_text("int old;\n")
    assert main(["gen", "--out", str(tmp_path)]) == 0
    assert not stale.exists()


def test_make_firmware_renders_from_a_clean_tree(tmp_path: Path) -> None:
    require_tool("make")
    r = subprocess.run(["make", "-s", "firmware", f"BUILD={tmp_path}"], cwd=ROOT,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "firmware" / "balbot" / "balbot.ino").is_file()


@pytest.mark.parametrize("compiler", [["gcc", "-std=gnu11"], ["clang", "-std=gnu11"],
                                      ["g++", "-x", "c++", "-std=gnu++11"]],
                         ids=["gcc-c11", "clang-c11", "g++-cxx11"])
def test_the_portable_core_compiles_warning_free(compiler: list[str], tmp_path: Path) -> None:
    require_tool(compiler[0])
    gen = tmp_path / "gen"
    extra = ["-Wno-missing-field-initializers"] if compiler[0] == "g++" else []
    for src in generate(gen):
        compile_c([*compiler, "-O2", *WARNINGS, *extra, f"-I{gen}", "-c", str(src),
                   "-o", str(tmp_path / (src.name + ".o"))])


def test_velocity_gains_outside_the_xm430_range_are_one_clear_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # XM430-W350 e-manual: Velocity P Gain (78) and I Gain (76) range 0 ~ 16,383
    assert main(["gen", "--out", str(tmp_path), "--set", "velocity_p_gain=16384"]) == 2
    assert "velocity_p_gain" in capsys.readouterr().err
    assert main(["gen", "--out", str(tmp_path), "--set", "velocity_i_gain=16383"]) == 0
    cfg = (tmp_path / "balbot" / "src" / "balbot_config.h").read_text()
    assert "#define BALBOT_DXL_VELOCITY_I_GAIN 16383 " in cfg
