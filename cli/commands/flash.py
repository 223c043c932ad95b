"""`balbot flash --port P`: render the sketch, build it for the OpenCR, check the image and
upload it.

With arduino-cli on PATH (and its OpenCR:OpenCR core installed) it compiles with
`arduino-cli compile --fqbn OpenCR:OpenCR:OpenCR --build-path DIR/build` and uploads with
`arduino-cli upload`. Without arduino-cli it builds against the OpenCR core itself, as
`balbot gen --check` does (core from $BALBOT_OPENCR_CORE, ~/.arduino15 or
../shared/opencr-core; image DIR/opencr-build/balbot.ino.bin) and uploads with the board
package's `opencr_ld` (found beside the core, in the arduino-cli / IDE data folder, from
$BALBOT_OPENCR_LD or on PATH), running the core's own upload recipe
(platform.txt `tools.opencr_ld.upload.pattern`: `opencr_ld PORT 115200 FILE.bin 1`).

The check refuses an image with any undefined symbol (the core links with
--warn-unresolved-symbols: such a call HardFaults on the board) or one larger than the
board's flash / RAM (boards.txt upload.flash.maximum_size / upload.ram.maximum_size).

The board needs no 1200-baud touch (boards.txt asks for none): opencr_ld itself asks the
running firmware to jump to the bootloader over the port at 115200 baud, writes the image
and starts it (the final `1`). Close any terminal, `balbot telemetry` or `balbot serve` on
the port first. On Linux the port needs the udev rule for 0483:5740 (README) and no
ModemManager probing it."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
from pathlib import Path

from balbot.cli.commands.gen import add_robot_arguments, load_robot
from balbot.codegen import opencr_build
from balbot.host.errors import BalbotError, PortError

__all__ = ["add_parser", "run", "FQBN", "CORE", "INDEX_URL", "find_arduino_cli",
           "check_core", "ToolMissingError", "check_image", "UDEV_RULE"]

FQBN = "OpenCR:OpenCR:OpenCR"
CORE = "OpenCR:OpenCR"
INDEX_URL = ("https://raw.githubusercontent.com/ROBOTIS-GIT/OpenCR/master/arduino/"
             "opencr_release/package_opencr_index.json")
INSTALL_CLI = (
    "arduino-cli is not on PATH. Install it (https://arduino.github.io/arduino-cli/latest/"
    "installation/), e.g.\n"
    "  curl -fsSL https://raw.githubusercontent.com/arduino/arduino-cli/master/install.sh"
    " | BINDIR=$HOME/.local/bin sh\n"
    "then install the OpenCR core:\n"
    f"  arduino-cli core update-index --additional-urls {INDEX_URL}\n"
    f"  arduino-cli core install {CORE} --additional-urls {INDEX_URL}")
INSTALL_CORE = (
    "the OpenCR board core is not installed in arduino-cli. Install it with\n"
    f"  arduino-cli core update-index --additional-urls {INDEX_URL}\n"
    f"  arduino-cli core install {CORE} --additional-urls {INDEX_URL}")


NEITHER = ("balbot flash: arduino-cli is not on PATH and no opencr_ld was found: install "
           "arduino-cli with the OpenCR core (below), or point BALBOT_OPENCR_LD at the board "
           "package's opencr_ld (tools/opencr_tools/<version>/linux/opencr_ld)\n")
# ROBOTIS' 99-opencr-cdc.rules for the running board (0483:5740) and its DFU bootloader
# (0483:df11): readable by users, and ModemManager told to leave the CDC port alone (it
# probes new ttyACM ports with AT commands for ~10 s, which garbles the first frames).
UDEV_RULE = ('ATTRS{idVendor}=="0483", ATTRS{idProduct}=="5740", ENV{ID_MM_DEVICE_IGNORE}="1", '
             'MODE:="0666"\n'
             'ATTRS{idVendor}=="0483", ATTRS{idProduct}=="df11", MODE:="0666"\n')


class ToolMissingError(BalbotError):
    """arduino-cli or the OpenCR core is missing; the message says how to install it."""


def find_arduino_cli() -> str:
    path = shutil.which("arduino-cli")
    if path is None:
        raise ToolMissingError(INSTALL_CLI)
    return path


def _installed_platforms(cli: str) -> list[str]:
    try:
        out = subprocess.run([cli, "core", "list", "--format", "json"], check=True,
                             capture_output=True, text=True, timeout=60).stdout
        data = json.loads(out or "null")
    except (subprocess.SubprocessError, OSError, json.JSONDecodeError) as exc:
        raise ToolMissingError(f"`arduino-cli core list` failed ({exc}); {INSTALL_CORE}") from None
    # arduino-cli >= 0.36: {"platforms": [{"id": ...}]}; older: a bare list.
    plats = data.get("platforms") if isinstance(data, dict) else data
    return [str(p.get("id", "")) for p in plats or [] if isinstance(p, dict)]


def check_core(cli: str) -> None:
    if CORE not in _installed_platforms(cli):
        raise ToolMissingError(INSTALL_CORE)


def _run(cmd: list[str]) -> None:
    print("+ " + " ".join(cmd), flush=True)
    rc = subprocess.run(cmd).returncode
    if rc != 0:
        raise BalbotError(f"{Path(cmd[0]).name} {cmd[1]} failed (exit status {rc})")


def check_image(elf: Path) -> opencr_build.Image:
    """The undefined-symbol and size check of ``balbot gen --check``, on arduino-cli's ELF."""
    try:
        core = opencr_build.find_core()
        image = opencr_build.check_elf(core, elf)
    except opencr_build.BuildError as exc:
        raise BalbotError(f"cannot check the image: {exc}") from None
    bad = image.problems()
    if bad:
        raise BalbotError("refusing to upload " + str(elf) + ": " + "; ".join(bad))
    return image


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("flash", help="compile the sketch and upload it to the OpenCR",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--port", default=None, help="serial port of the OpenCR, e.g. /dev/ttyACM0")
    p.add_argument("--out", type=Path, default=Path("build/firmware"), metavar="DIR",
                   help="where the sketch is rendered (DIR/balbot; default build/firmware)")
    p.add_argument("--compile-only", action="store_true", help="compile, do not upload")
    p.add_argument("--print-udev-rule", action="store_true",
                   help="print the Linux udev rule for the OpenCR's port and exit (README)")
    add_robot_arguments(p)
    p.set_defaults(func=run)


def _check_port(port: str | None) -> None:
    if port and "://" in port:      # e.g. a `balbot serve` URL
        raise PortError(f"flash needs the OpenCR's own serial port (e.g. /dev/ttyACM0), not "
                        f"{port}: stop `balbot serve` (it holds the port), flash, then "
                        "start it again")
    if port and port.startswith("/dev/"):
        if not Path(port).exists():
            raise PortError(f"no such port {port} (is the OpenCR plugged in? `balbot ports`)")
        if not os.access(port, os.R_OK | os.W_OK):
            raise PortError(f"no permission to open {port}: install the udev rule for the "
                            "OpenCR (README, 'Linux: the OpenCR's port') or add yourself to "
                            "the dialout group, then replug the board")


def run(args: argparse.Namespace) -> int:
    from balbot.codegen import firmware

    if args.print_udev_rule:
        print(UDEV_RULE, end="")
        return 0
    if not args.compile_only and not args.port:
        raise BalbotError("--port is required to upload (or use --compile-only)")
    _check_port(args.port)
    # the tools are checked before any time is spent generating
    cli = shutil.which("arduino-cli")
    if cli is None:
        return _run_with_core(args)
    check_core(cli)
    sketch = firmware.render_sketch(load_robot(args), args.out)
    build = args.out / "build"
    _run([cli, "compile", "--fqbn", FQBN, "--build-path", str(build), str(sketch)])
    image = check_image(build / f"{sketch.name}.ino.elf")
    print(f"balbot flash: {image.elf}: {image.summary()}")
    if args.compile_only:
        return 0
    _run([cli, "upload", "--fqbn", FQBN, "--port", args.port, "--input-dir", str(build),
          str(sketch)])
    print(f"balbot flash: uploaded to {args.port}; keep the robot still ~3 s (IMU calibration)")
    return 0


def _run_with_core(args: argparse.Namespace) -> int:
    """No arduino-cli: the real-core build of `gen --check`, then the core's opencr_ld."""
    from balbot.codegen import firmware

    try:
        core = opencr_build.find_core()
        ld = None if args.compile_only else opencr_build.find_opencr_ld(core)
    except opencr_build.CoreNotFoundError as exc:
        raise ToolMissingError(f"{NEITHER}{INSTALL_CLI}\n({exc})") from None
    except opencr_build.UploaderNotFoundError as exc:
        raise ToolMissingError(f"{NEITHER}{INSTALL_CLI}\n({exc})") from None
    sketch = firmware.render_sketch(load_robot(args), args.out)
    print(f"balbot flash: no arduino-cli; building against the OpenCR core in {core.path}",
          flush=True)
    try:
        image = opencr_build.build(core, sketch, args.out / "opencr-build")
    except opencr_build.BuildError as exc:
        raise BalbotError(f"balbot flash: {exc}") from None
    bad = image.problems()
    if bad:
        raise BalbotError(f"refusing to upload {image.elf}: " + "; ".join(bad))
    print(f"balbot flash: {image.elf}: {image.summary()}")
    if args.compile_only or ld is None:
        return 0
    if image.bin is None or not image.bin.is_file():  # the objcopy recipe wrote none
        raise BalbotError(f"balbot flash: no .bin beside {image.elf} (the core's "
                          "recipe.objcopy.hex.pattern produced none); nothing was uploaded")
    cmd = opencr_build.upload_command(core, ld, args.port, image.bin)
    print("+ " + " ".join(cmd), flush=True)
    rc = subprocess.run(cmd).returncode
    if rc != 0:
        raise BalbotError(
            f"opencr_ld failed (exit status {rc}): is the OpenCR on {args.port} with nothing "
            "else holding the port? If the firmware on it is broken, start the bootloader by "
            "hand: hold PUSH SW2, press and release RESET, release SW2; then flash again")
    print(f"balbot flash: uploaded {image.bin} to {args.port}; keep the robot still ~3 s "
          "(IMU calibration)")
    return 0
