"""`balbot flash`: exact install instructions when arduino-cli or the OpenCR core is missing,
and the arduino-cli calls it makes (with a fake arduino-cli that logs its arguments)."""

from __future__ import annotations

import json
import os
import stat
import sys
from pathlib import Path

import pytest
from balbot.cli.commands import flash
from balbot.cli.main import main

from tests.firmware.build import compile_c, require_core, require_tool


def fake_cli(bindir: Path, platforms: list[dict[str, str]], log: Path,
             elf: Path | None = None) -> None:
    """A fake arduino-cli that logs its arguments; `compile --build-path B SKETCH` copies
    ``elf`` to B/<sketch>.ino.elf, as the real one writes it there."""
    bindir.mkdir(parents=True, exist_ok=True)
    script = bindir / "arduino-cli"
    script.write_text(
        f"#!{sys.executable}\n"
        "import json, os, shutil, sys\n"
        f"open({str(log)!r}, 'a').write(json.dumps(sys.argv[1:]) + '\\n')\n"
        "if sys.argv[1:3] == ['core', 'list']:\n"
        f"    print(json.dumps({{'platforms': {platforms!r}}}))\n"
        f"if sys.argv[1] == 'compile' and {str(elf) if elf else ''!r}:\n"
        "    b = sys.argv[sys.argv.index('--build-path') + 1]\n"
        "    os.makedirs(b, exist_ok=True)\n"
        f"    shutil.copy({str(elf) if elf else ''!r}, os.path.join(b, os.path.basename("
        "sys.argv[-1]) + '.ino.elf'))\n")
    script.chmod(script.stat().st_mode | stat.S_IXUSR)


def arm_elf(tmp: Path, body: str, name: str) -> Path:
    """A small Cortex-M7 ELF linked like the OpenCR recipe (undefined symbols only warn)."""
    require_tool("arm-none-eabi-gcc")
    c = tmp / f"{name}.c"
    c.write_text(body)
    elf = tmp / f"{name}.elf"
    compile_c(["arm-none-eabi-gcc", "-mcpu=cortex-m7", "-mthumb", "--specs=nosys.specs",
               "-Wl,--warn-unresolved-symbols", "-Wl,--no-warn-rwx-segments", str(c), "-o",
               str(elf)])
    return elf


@pytest.fixture()
def with_core(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BALBOT_OPENCR_CORE", str(require_core().path))


def calls(log: Path) -> list[list[str]]:
    return [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []


def test_without_arduino_cli_it_says_how_to_install_it_and_the_core(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    assert main(["flash", "--port", str(tmp_path / "tty"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "arduino-cli is not on PATH" in err
    assert f"arduino-cli core install OpenCR:OpenCR --additional-urls {flash.INDEX_URL}" in err
    assert flash.INDEX_URL == ("https://raw.githubusercontent.com/ROBOTIS-GIT/OpenCR/master/"
                               "arduino/opencr_release/package_opencr_index.json")


def test_without_the_opencr_core_it_says_how_to_install_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "log"
    fake_cli(tmp_path / "bin", [{"id": "arduino:avr", "installed_version": "1.8.6"}], log)
    monkeypatch.setenv("PATH", f"{tmp_path / 'bin'}{os.pathsep}{os.environ['PATH']}")
    assert main(["flash", "--compile-only", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "the OpenCR board core is not installed" in err
    assert "arduino-cli core update-index --additional-urls " + flash.INDEX_URL in err
    assert calls(log) == [["core", "list", "--format", "json"]]  # nothing compiled


def test_with_the_core_it_compiles_checks_and_uploads_for_the_opencr(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, with_core: None) -> None:
    log = tmp_path / "log"
    good = arm_elf(tmp_path, "int main(void) { for (;;) {} }\n", "good")
    fake_cli(tmp_path / "bin", [{"id": "OpenCR:OpenCR", "installed_version": "1.5.3"}], log,
             good)
    monkeypatch.setenv("PATH", f"{tmp_path / 'bin'}{os.pathsep}{os.environ['PATH']}")
    port = tmp_path / "ttyACM0"  # the port is only passed on: arduino-cli does the 1200-baud reset
    port.write_text("")
    assert main(["flash", "--port", str(port), "--out", str(tmp_path / "fw")]) == 0
    c = calls(log)
    sketch = str(tmp_path / "fw" / "balbot")
    assert c[1][:3] == ["compile", "--fqbn", "OpenCR:OpenCR:OpenCR"] and c[1][-1] == sketch
    assert c[1][3:5] == ["--build-path", str(tmp_path / "fw" / "build")]
    assert c[2][:5] == ["upload", "--fqbn", "OpenCR:OpenCR:OpenCR", "--port", str(port)]
    assert (tmp_path / "fw" / "balbot" / "balbot.ino").is_file()
    assert port.read_text() == ""  # never opened for writing by balbot


@pytest.mark.parametrize("listing", [
    '[{"id": "OpenCR:OpenCR"}, {"id": "arduino:avr"}]',                   # arduino-cli < 0.36
    '{"platforms": [{"id": "arduino:avr"}, {"id": "OpenCR:OpenCR"}]}',    # >= 0.36
])
def test_both_arduino_cli_json_layouts_are_understood(tmp_path: Path, listing: str) -> None:
    script = tmp_path / "arduino-cli"
    script.write_text(f"#!/bin/sh\necho '{listing}'\n")
    script.chmod(0o755)
    assert flash._installed_platforms(str(script)) == (
        ["OpenCR:OpenCR", "arduino:avr"] if listing.startswith("[") else
        ["arduino:avr", "OpenCR:OpenCR"])
    flash.check_core(str(script))
    # the same listing without the OpenCR core is refused with the install line
    script.write_text(f"#!/bin/sh\necho '{listing.replace('OpenCR:OpenCR', 'esp32:esp32')}'\n")
    with pytest.raises(flash.ToolMissingError, match="the OpenCR board core is not installed"):
        flash.check_core(str(script))


def test_a_missing_port_is_reported_before_anything_runs(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["flash", "--port", "/dev/balbot-no-such-port", "--out", str(tmp_path)]) == 2
    assert "no such port /dev/balbot-no-such-port" in capsys.readouterr().err


def test_an_image_with_an_undefined_symbol_is_never_uploaded(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        with_core: None) -> None:
    log = tmp_path / "log"
    bad = arm_elf(tmp_path, "extern unsigned CDC_Itf_TxAvailable(void);\n"
                  "int main(void) { return (int)CDC_Itf_TxAvailable(); }\n", "bad")
    fake_cli(tmp_path / "bin", [{"id": "OpenCR:OpenCR"}], log, bad)
    monkeypatch.setenv("PATH", f"{tmp_path / 'bin'}{os.pathsep}{os.environ['PATH']}")
    port = tmp_path / "ttyACM0"
    port.write_text("")
    assert main(["flash", "--port", str(port), "--out", str(tmp_path / "fw")]) == 2
    err = capsys.readouterr().err
    assert "refusing to upload" in err and "main: bl" in err
    assert "Traceback" not in err
    # ld drops the symbol here (no --gc-sections): the branch to address 0 is what is left
    assert "call(s) to address 0" in err
    assert [c[0] for c in calls(log)] == ["core", "compile"]  # no upload


def test_an_image_too_large_for_the_board_is_never_uploaded(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        with_core: None) -> None:
    log = tmp_path / "log"
    # 800,000 B of initialised data: over boards.txt's 786,432 B of flash (and its RAM)
    big = arm_elf(tmp_path, "volatile char blob[800000] = {1};\n"
                  "int main(void) { return blob[7]; }\n", "big")
    fake_cli(tmp_path / "bin", [{"id": "OpenCR:OpenCR"}], log, big)
    monkeypatch.setenv("PATH", f"{tmp_path / 'bin'}{os.pathsep}{os.environ['PATH']}")
    assert main(["flash", "--compile-only", "--out", str(tmp_path / "fw")]) == 2
    err = capsys.readouterr().err
    assert "exceeds the board's 786432 B" in err
