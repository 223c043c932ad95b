"""The OpenCR core's EEPROM emulation as the emulator now has it (issue 22): a fresh board
reads garbage (drv_eeprom_read_byte's uninitialised stack byte), not 0xFF; a write to a
full 32 KB page stalls the CPU ~1 s for the page transfer and sector erase. Outcomes the
firmware must show: a fresh store reads "empty"; a first commit writes every cell (a stale
read that happens to match must not leave a cell unwritten) and survives a reboot; 60
commits in a row succeed through the erase stall, each acknowledged to the host.

Oracles: drv_eeprom.c (page of (0x8000 - 4) / 4 = 8191 entries, one per byte written),
the parameter table's size from param_store.h (28 + 4 x count + 2 bytes) and the
emulator's stale byte, a stated function of the seed (emu_world.c: seed 1 -> 0x9E, not an
erased or zeroed value; seed 233 -> 0x00, a byte the table holds)."""

from __future__ import annotations

from pathlib import Path

import pytest
from balbot.codegen.robot import load
from balbot.common import protocol as P

from tests.hil.harness import Session

pytestmark = pytest.mark.hil
ROBOT = load()
TABLE = 28 + 4 * len(ROBOT.tunables()) + 2


def store(s: Session):
    return s.call(s.robot.param_store)


@pytest.mark.parametrize("with_file", [False, True])
def test_a_fresh_board_reads_empty_not_bad_crc(emu_lib: Path, tmp_path: Path,
                                               with_file: bool) -> None:
    extra = ["--eeprom", str(tmp_path / "new.bin")] if with_file else []
    with Session(emu_lib, seed=1, extra=extra) as s:      # stale byte 0x9E
        s.connect()
        st = store(s)
        assert st.state == P.ParamStoreState.EMPTY, P.enum_name("param_store_state", st.state)
        assert st.source == P.ParamSource.DEFAULTS


def test_a_first_commit_writes_every_cell_and_survives_a_reboot(emu_lib: Path,
                                                                 tmp_path: Path) -> None:
    eeprom = tmp_path / "opencr-eeprom.bin"
    with Session(emu_lib, seed=233, extra=["--eeprom", str(eeprom)]) as s:   # stale 0x00
        s.connect()
        assert s.call(s.robot.param_set, "k_alpha", 4.0).value == 4.0
        st = s.call(s.robot.param_commit)
        assert st.state == P.ParamStoreState.OK
    raw = eeprom.read_bytes()
    assert raw[:4] == b"BBPT" and raw[4:8] == bytes([1, 0, len(ROBOT.tunables()), 0])
    with Session(emu_lib, seed=233, extra=["--eeprom", str(eeprom)]) as s:
        s.connect()
        st = store(s)
        assert (st.state, st.source) == (P.ParamStoreState.OK, P.ParamSource.STORED)
        assert s.call(s.robot.param_get, "k_alpha").value == 4.0


def test_sixty_commits_in_a_row_succeed_through_the_erase_stall(emu_lib: Path,
                                                               tmp_path: Path) -> None:
    # a long-used board: TABLE + 9 entries left, one first commit (TABLE bytes) fits
    used = 8191 - (TABLE + 9)
    with Session(emu_lib, seed=1, extra=["--eeprom", str(tmp_path / "e.bin")],
                 faults=[f"eeprom-page:used={used}"]) as s:
        robot = s.connect()
        stalls = []
        for i in range(60):
            s.call(robot.param_set, "k_alpha", 4.0 + 0.125 * (i % 8))
            before = s.truth.stats()
            t0 = s.t_us
            st = s.call(robot.param_commit)
            assert st.state == P.ParamStoreState.OK, (i, st.state)
            after = s.truth.stats()
            if after["nv_page_transfers"] > before["nv_page_transfers"]:
                stalls.append((i, s.t_us - t0))
        # The first commit (fresh store: every cell) takes TABLE of the entries left; each
        # later one writes 3..6 bytes (1..4 changed value bytes and the CRC, always), so
        # the 9 left run out at commit 2..4; the transfer leaves 8191 - TABLE: no second one.
        assert len(stalls) == 1 and 2 <= stalls[0][0] <= 4, stalls
        assert stalls[0][1] >= 1_000_000          # the ack came after the ~1 s stall
        assert s.call(robot.param_get, "k_alpha").value == 4.0 + 0.125 * (59 % 8)
