"""The sketch against the REAL OpenCR core (marker `target`; `make target-check`): compile and
link with the recipes read from the core's platform.txt/boards.txt (codegen/opencr_build.py),
zero undefined symbols, sizes within the board; a deliberately unresolved call fails the
check; the stand-in headers declare what the real ones declare.

The core is found as balbot finds it (BALBOT_OPENCR_CORE, ~/.arduino15, ../shared/opencr-core);
locally a missing core or toolchain skips, with CI=true it fails."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from balbot.codegen import firmware, opencr_build
from balbot.codegen import robot as robot_description

from tests.firmware.build import ARM_CXX, HERE, WARNINGS, compile_c, require_core
from tests.firmware.target import OPENCR_API

pytestmark = pytest.mark.target
DECLS = HERE / "c" / "opencr_api_decls.cpp"


@pytest.fixture(scope="module")
def core() -> opencr_build.OpenCRCore:
    return require_core()


@pytest.fixture(scope="module")
def image(core: opencr_build.OpenCRCore, tmp_path_factory: pytest.TempPathFactory
          ) -> opencr_build.Image:
    out = tmp_path_factory.mktemp("real")
    sketch = firmware.render_sketch(robot_description.load(), out / "fw")
    return opencr_build.build(core, sketch, out / "build", extra_sketch_flags=["-Werror"])


def test_the_sketch_links_against_the_real_core_with_no_undefined_symbol(
        image: opencr_build.Image) -> None:
    assert image.undefined == [] and image.link_warnings == []
    assert image.problems() == []
    # the image holds the core and the libraries, not only balbot's code: the OpenCR core's
    # HAL init and the DynamixelSDK packet handler are in it
    syms = subprocess.run(["arm-none-eabi-nm", "-C", str(image.elf)], capture_output=True,
                          text=True, check=True).stdout
    assert "HAL_Init" in syms and "Protocol2PacketHandler" in syms and "balbot_poll" in syms


def test_the_sizes_are_within_the_boards_limits(image: opencr_build.Image,
                                                core: opencr_build.OpenCRCore) -> None:
    # boards.txt of OpenCR 1.5.3: upload.flash.maximum_size=786432 (768 KB, the linker
    # script's FLASH LENGTH = 768K), upload.ram.maximum_size=256788
    assert core.max_flash() == 768 * 1024
    assert 0 < image.flash <= core.max_flash() and 0 < image.ram <= core.max_ram()
    # flash per recipe.size.regex (.text .data .rodata .ARM.exidx ...) >= text alone
    assert image.flash >= image.text - 1024 and image.ram >= image.data


def test_an_unresolved_call_in_the_opencr_layer_fails_the_check(
        core: opencr_build.OpenCRCore, tmp_path: Path) -> None:
    sketch = firmware.render_sketch(robot_description.load(), tmp_path / "fw")
    hal = sketch / "src" / "hal_opencr.cpp"
    text = hal.read_text()
    hook = "void balbot_opencr_setup(void) {\n"
    assert hook in text
    hal.write_text(text.replace(hook, hook + "  balbot_no_such_core_function();\n").replace(
        'extern "C" {\n\nvoid balbot_opencr_setup',
        'extern "C" {\nvoid balbot_no_such_core_function(void);\n\nvoid balbot_opencr_setup'))
    img = opencr_build.build(core, sketch, tmp_path / "build")
    assert img.undefined == ["balbot_no_such_core_function"]  # the recipe only warned
    with pytest.raises(opencr_build.BuildError, match="balbot_no_such_core_function"):
        img.check()


def test_the_stand_in_headers_declare_what_the_real_core_declares(
        core: opencr_build.OpenCRCore, tmp_path: Path) -> None:
    inc = firmware.OPENCR_DIR
    real = opencr_build.compile_command(core, DECLS, tmp_path / "real.o", [inc])
    compile_c([*real, "-Werror"])
    compile_c([ARM_CXX, "-std=gnu++11", "-mcpu=cortex-m7", "-mthumb", *WARNINGS,
               "-fno-exceptions", "-fno-rtti", f"-I{OPENCR_API}", f"-I{inc}", "-c", str(DECLS),
               "-o", str(tmp_path / "stub.o")])


def test_a_stand_in_that_drifts_from_the_real_header_is_caught(
        core: opencr_build.OpenCRCore, tmp_path: Path) -> None:
    # the old stub's USB call: not in the real core's public header
    bad = tmp_path / "drift.cpp"
    bad.write_text(DECLS.read_text().replace(
        "int32_t (*const cdc_write)(uint8_t *, uint32_t) = &CDC_Itf_Write;",
        "uint32_t (*const cdc_write)(void) = &CDC_Itf_TxAvailable;"))
    cmd = opencr_build.compile_command(core, bad, tmp_path / "d.o", [firmware.OPENCR_DIR])
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode != 0 and "CDC_Itf_TxAvailable" in r.stderr


def test_recipes_come_from_platform_txt_not_from_balbot(core: opencr_build.OpenCRCore,
                                                        tmp_path: Path) -> None:
    # a core whose platform.txt adds a flag: the compile command follows it
    fake = tmp_path / "core"
    fake.mkdir()
    plat = (core.path / "platform.txt").read_text().replace(
        "compiler.cpp.flags=-c ", "compiler.cpp.flags=-c -DBALBOT_NEWER_CORE_FLAG ")
    (fake / "platform.txt").write_text(plat)
    (fake / "boards.txt").write_text((core.path / "boards.txt").read_text())
    for d in ("cores", "variants", "libraries"):
        (fake / d).symlink_to(core.path / d)
    c = opencr_build.OpenCRCore(fake)
    cmd = opencr_build.compile_command(c, DECLS, tmp_path / "x.o", [])
    assert "-DBALBOT_NEWER_CORE_FLAG" in cmd
    assert "-mcpu=cortex-m7" in cmd and "-DSTM32F746xx" in cmd  # boards.txt build.* values
    assert cmd[0].endswith("arm-none-eabi-g++")


def test_an_unknown_placeholder_is_an_error_not_a_wrong_build() -> None:
    with pytest.raises(opencr_build.BuildError, match="no_such_key"):
        opencr_build.expand("gcc {compiler.x} {no_such_key}", {"compiler.x": "-O2"})
    assert opencr_build.expand("{a} {b}", {"a": "{b}-x", "b": "y"}) == "y-x y"


def test_core_discovery_order(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    home = tmp_path / "home"
    base = home / ".arduino15" / "packages" / "OpenCR" / "hardware" / "OpenCR"
    for v in ("1.4.9", "1.5.3", "1.5.10"):
        (base / v).mkdir(parents=True)
    checkout = tmp_path / "ci" / "balbot"
    checkout.mkdir(parents=True)
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("BALBOT_OPENCR_CORE", str(tmp_path / "mine"))
    c = opencr_build.core_candidates(checkout)
    assert c[0] == tmp_path / "mine"
    assert c[1:4] == [base / "1.5.10", base / "1.5.3", base / "1.4.9"]  # newest first
    assert c[4] == tmp_path / "ci" / "shared" / "opencr-core"  # <checkout>/../shared
    with pytest.raises(opencr_build.CoreNotFoundError, match="BALBOT_OPENCR_CORE"):
        opencr_build.find_core(checkout)


def test_gen_check_builds_against_the_real_core_without_arduino_cli(
        core: opencr_build.OpenCRCore, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    from balbot.cli.main import main

    monkeypatch.setenv("BALBOT_OPENCR_CORE", str(core.path))
    monkeypatch.setenv("PATH", "/usr/bin:/bin")  # no arduino-cli needed
    assert main(["gen", "--out", str(tmp_path), "--check"]) == 0
    out = capsys.readouterr().out
    assert "0 undefined symbols" in out and (tmp_path / "opencr-build" / "balbot.ino.elf").is_file()
    monkeypatch.setenv("BALBOT_OPENCR_CORE", str(tmp_path / "nothing"))
    assert main(["gen", "--out", str(tmp_path), "--check"]) == 2
    assert "BALBOT_OPENCR_CORE" in capsys.readouterr().err


def test_a_rebuild_compiles_no_core_or_library_object(core: opencr_build.OpenCRCore,
                                                      tmp_path: Path) -> None:
    sketch = firmware.render_sketch(robot_description.load(), tmp_path / "fw")
    opencr_build.build(core, sketch, tmp_path / "a")            # fills the cache if needed
    again = opencr_build.build(core, sketch, tmp_path / "b")
    assert again.cached_objects_compiled == 0 and again.undefined == []
