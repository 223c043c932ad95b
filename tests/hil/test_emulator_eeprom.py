"""Persistent parameters end to end through the real CLI and host link: `balbot param set`,
`balbot param commit`, a restart of the emulator with the same `--eeprom FILE`, then
`balbot param get` shows the committed value; a corrupted EEPROM file boots on the defaults
and `balbot param status` says so. (The emulator runs paused and is stepped: lockstep.)"""

from __future__ import annotations

from pathlib import Path

import pytest
from balbot.cli.main import main
from balbot.codegen.robot import load

from tests.hil.harness import Session

pytestmark = pytest.mark.hil
ROBOT = load()
N = len(ROBOT.tunables())
TABLE = 28 + 4 * N + 2   # header, f32 per parameter, CRC-16 (firmware/core/param_store.h)


def ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE bit by bit (poly 0x1021, init 0xFFFF): check value 0x29B1."""
    c = 0xFFFF
    for b in data:
        c ^= b << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) & 0xFFFF if c & 0x8000 else (c << 1) & 0xFFFF
    return c


def k_alpha_row(out: str) -> list[str]:
    row = next(line for line in out.splitlines() if "k_alpha" in line)
    return [c.strip() for c in row.replace("┃", "│").split("│")]


def cli(s: Session, capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    capsys.readouterr()
    code = s.call(main, [*argv, "--port", s.emu.port, "--timeout", "3"])
    out, err = capsys.readouterr()
    return code, out, err


def test_a_committed_parameter_survives_a_restart_and_corruption_falls_back(
        emu_lib: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    eeprom = tmp_path / "opencr-eeprom.bin"
    default = ROBOT.params["k_alpha"].value
    assert default != 4.0
    with Session(emu_lib, extra=["--eeprom", str(eeprom)]) as s:
        code, out, _ = cli(s, capsys, "param", "status")
        assert code == 0 and "generated defaults" in out and "EEPROM: empty" in out
        code, out, _ = cli(s, capsys, "param", "set", "k_alpha", "4")
        assert code == 0 and "-> 4" in out
        code, out, _ = cli(s, capsys, "param", "commit")
        assert code == 0 and "written to EEPROM" in out and "stored in EEPROM" in out
    raw = eeprom.read_bytes()
    assert len(raw) == 4096 and raw[TABLE:] == b"\xff" * (4096 - TABLE)
    # independent check of the stored table: magic 'BBPT', layout 1, count, CRC-16/
    # CCITT-FALSE (computed here bit by bit) over everything before it, little endian
    assert ccitt_false(b"123456789") == 0x29B1
    assert raw[:4] == b"BBPT" and raw[4:6] == b"\x01\x00" and int.from_bytes(raw[6:8],
                                                                                "little") == N
    assert int.from_bytes(raw[TABLE - 2:TABLE], "little") == ccitt_false(raw[:TABLE - 2])

    with Session(emu_lib, extra=["--eeprom", str(eeprom)]) as s:   # a reboot
        code, out, _ = cli(s, capsys, "param", "get", "k_alpha")
        assert code == 0 and "4" in k_alpha_row(out), out
        code, out, _ = cli(s, capsys, "param", "status")
        assert code == 0 and "stored in EEPROM" in out and "EEPROM: ok" in out

    bad = bytearray(raw)
    bad[28 + 4 * 2] ^= 0x01          # one bit of a stored value
    eeprom.write_bytes(bytes(bad))
    with Session(emu_lib, extra=["--eeprom", str(eeprom)]) as s:
        code, out, _ = cli(s, capsys, "param", "status")
        assert code == 0 and "generated defaults" in out and "bad_crc" in out
        code, out, _ = cli(s, capsys, "param", "get", "k_alpha")
        assert code == 0 and f"{default:g}" in k_alpha_row(out), out
        code, out, _ = cli(s, capsys, "param", "reset", "--commit")
        assert code == 0 and "defaults live and stored" in out
    assert eeprom.read_bytes()[:4] == b"BBPT"


def test_a_bad_eeprom_path_is_one_clear_error(capsys: pytest.CaptureFixture[str],
                                              tmp_path: Path) -> None:
    code = main(["emulate", "--eeprom", str(tmp_path / "no" / "such" / "eeprom.bin")])
    assert code == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and "Traceback" not in err


def test_commit_while_balancing_is_refused_with_a_clear_error(
        emu_lib: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    eeprom = tmp_path / "e.bin"
    with Session(emu_lib, extra=["--eeprom", str(eeprom)]) as s:
        robot = s.connect()
        s.call(robot.set_mode, "balance")
        robot.close()
        s.robot = None
        code, _, err = cli(s, capsys, "param", "commit")
        assert code == 2 and "mode idle" in err and "Traceback" not in err
    assert not eeprom.exists()        # nothing written
