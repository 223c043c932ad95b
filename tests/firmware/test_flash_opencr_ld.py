"""`balbot flash` without arduino-cli: the real-core build of `gen --check` writes the raw
image, and a stand-in `opencr_ld` (found where arduino-cli installs the board package's
tools, or from $BALBOT_OPENCR_LD) receives exactly the core's upload arguments
(platform.txt: "PORT" "115200" "FILE.bin" "1") and that image."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from balbot.cli.main import main
from balbot.codegen import opencr_build

from tests.firmware.build import require_core, require_tool

pytestmark = pytest.mark.target


def stand_in_ld(path: Path, log: Path) -> Path:
    """An opencr_ld that checks its arguments as the real one needs them (port, 115200, an
    existing .bin, 1), logs them, keeps a copy of the image and exits 0."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(
        f"#!{sys.executable}\n"
        "import json, shutil, sys\n"
        "a = sys.argv[1:]\n"
        "ok = len(a) == 4 and a[1] == '115200' and a[2].endswith('.bin') and a[3] == '1'\n"
        f"open({str(log)!r}, 'a').write(json.dumps(a) + '\\n')\n"
        f"shutil.copy(a[2], {str(log)!r} + '.bin') if ok else None\n"
        "sys.exit(0 if ok else 3)\n")
    path.chmod(0o755)
    return path


def no_arduino_cli(monkeypatch: pytest.MonkeyPatch, tmp: Path) -> None:
    """PATH with the cross tools but without arduino-cli; HOME without an arduino folder."""
    require_tool("arm-none-eabi-gcc")
    bindir = tmp / "bin"
    bindir.mkdir(exist_ok=True)
    for tool in ("arm-none-eabi-gcc", "arm-none-eabi-g++", "arm-none-eabi-ar",
                 "arm-none-eabi-objcopy", "arm-none-eabi-size", "arm-none-eabi-nm",
                 "arm-none-eabi-objdump"):
        found = subprocess.run(["which", tool], capture_output=True, text=True).stdout.strip()
        if found:
            (bindir / tool).symlink_to(found)
    monkeypatch.setenv("PATH", str(bindir))
    monkeypatch.setenv("HOME", str(tmp / "home"))
    monkeypatch.delenv("BALBOT_OPENCR_LD", raising=False)
    monkeypatch.setenv("BALBOT_OPENCR_CORE", str(require_core().path))


def reset_vector(elf: Path) -> int:
    """Reset_Handler's address from the ELF's symbol table (nm), the oracle for the image's
    second vector-table word (Cortex-M: initial SP, then the reset handler | 1 for Thumb)."""
    out = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True,
                         check=True).stdout
    return next(int(line.split()[0], 16) for line in out.splitlines()
                if line.split()[-1] == "Reset_Handler")


@pytest.mark.timeout(900)
def test_gen_check_writes_the_raw_image_and_flash_uploads_it_with_opencr_ld(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    no_arduino_cli(monkeypatch, tmp_path)
    out = tmp_path / "fw"
    assert main(["gen", "--check", "--out", str(out)]) == 0
    image = out / "opencr-build" / "balbot.ino.bin"
    elf = out / "opencr-build" / "balbot.ino.elf"
    assert f"image for opencr_ld: {image}" in capsys.readouterr().out
    built = image.read_bytes()
    sp, reset = struct.unpack_from("<II", built)
    assert reset == reset_vector(elf) | 1                 # a Thumb entry at Reset_Handler
    assert 0x20000000 <= sp <= 0x20050000                 # the stack in the F746's SRAM
    # opencr_flash.ld: the application starts at 0x08040000 behind the bootloader, so the image
    # is that flash area; its size is between .text and the board's limit
    size = subprocess.run(["arm-none-eabi-size", str(elf)], capture_output=True, text=True,
                          check=True).stdout.splitlines()[1].split()
    assert int(size[0]) <= len(built) <= 786432
    assert 0x08040000 <= reset < 0x08040000 + 786432

    # the board package's tools, where arduino-cli puts them
    log = tmp_path / "ld.log"
    stand_in_ld(tmp_path / "home" / ".arduino15" / "packages" / "OpenCR" / "tools"
                / "opencr_tools" / "1.0.0" / "linux" / "opencr_ld", log)
    port = tmp_path / "ttyACM0"
    port.write_text("")
    assert main(["flash", "--port", str(port), "--out", str(out)]) == 0
    calls = [json.loads(line) for line in log.read_text().splitlines()]
    assert calls == [[str(port), "115200", str(image), "1"]]
    assert Path(str(log) + ".bin").read_bytes() == built   # the image gen --check built
    assert port.read_text() == ""                          # balbot itself never wrote to it


def test_opencr_ld_is_found_from_the_environment_and_beside_the_core(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = require_core().path               # (it needs the cross tools: before PATH goes)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    monkeypatch.delenv("BALBOT_OPENCR_LD", raising=False)
    # arduino-cli's layout: packages/OpenCR/hardware/OpenCR/<v> beside tools/opencr_tools/<v>
    pkg = tmp_path / "data" / "packages" / "OpenCR"
    core_dir = pkg / "hardware" / "OpenCR" / "1.5.3"
    core_dir.mkdir(parents=True)
    for f in ("platform.txt", "boards.txt"):
        (core_dir / f).write_text((src / f).read_text())
    core = opencr_build.OpenCRCore(core_dir)
    with pytest.raises(opencr_build.UploaderNotFoundError, match="tools/opencr_tools"):
        opencr_build.find_opencr_ld(core)
    old = stand_in_ld(pkg / "tools" / "opencr_tools" / "1.0.0" / "linux" / "opencr_ld",
                      tmp_path / "a")
    assert opencr_build.find_opencr_ld(core) == old
    env = stand_in_ld(tmp_path / "elsewhere" / "opencr_ld", tmp_path / "b")
    monkeypatch.setenv("BALBOT_OPENCR_LD", str(env))
    assert opencr_build.find_opencr_ld(core) == env
    monkeypatch.setenv("BALBOT_OPENCR_LD", str(tmp_path / "nothing"))
    with pytest.raises(opencr_build.UploaderNotFoundError, match="BALBOT_OPENCR_LD"):
        opencr_build.find_opencr_ld(core)


def test_the_upload_command_is_the_cores_recipe(tmp_path: Path) -> None:
    core = require_core()
    ld = tmp_path / "opencr_ld"
    cmd = opencr_build.upload_command(core, ld, "/dev/ttyACM3", tmp_path / "x" / "s.ino.bin")
    # platform.txt tools.opencr_ld.upload.pattern, by hand
    assert cmd == [str(ld), "/dev/ttyACM3", "115200", str(tmp_path / "x" / "s.ino.bin"), "1"]
    with pytest.raises(opencr_build.BuildError, match=".bin"):
        opencr_build.upload_command(core, ld, "/dev/ttyACM3", tmp_path / "s.ino.elf")


def test_with_neither_tool_one_line_says_what_to_install(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    no_arduino_cli(monkeypatch, tmp_path)
    port = tmp_path / "ttyACM0"
    port.write_text("")
    assert main(["flash", "--port", str(port), "--out", str(tmp_path / "fw")]) == 2
    err = capsys.readouterr().err
    first = err.strip().splitlines()[0]
    assert "arduino-cli is not on PATH" in first and "opencr_ld" in first
    assert "BALBOT_OPENCR_LD" in first
    assert not (tmp_path / "fw").exists()             # nothing generated before the check


def test_an_unreadable_port_names_the_udev_rule(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from balbot.cli.commands import flash

    real = os.access
    monkeypatch.setattr(flash.os, "access",
                        lambda p, m: False if str(p) == "/dev/null" else real(p, m))
    assert main(["flash", "--port", "/dev/null", "--out", str(tmp_path)]) == 2
    assert "udev rule" in capsys.readouterr().err


def test_the_udev_rule_covers_the_opencr_and_tells_modemmanager_to_keep_off(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["flash", "--print-udev-rule"]) == 0
    rules = capsys.readouterr().out.splitlines()
    run = [r for r in rules if 'ATTRS{idProduct}=="5740"' in r]
    # USB IDs of the OpenCR's CDC port (STMicroelectronics VCP, as `balbot ports` matches)
    assert len(run) == 1 and 'ATTRS{idVendor}=="0483"' in run[0]
    assert 'ENV{ID_MM_DEVICE_IGNORE}="1"' in run[0] and 'MODE:="0666"' in run[0]
