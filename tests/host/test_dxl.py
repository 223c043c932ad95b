"""`balbot dxl` against the emulated servo bus over a pty (the real dynamixel-sdk)."""

from __future__ import annotations

import errno
import sys
import termios
from collections.abc import Iterator

import pytest
from balbot.cli.main import main
from balbot.hil.dxl_bus import DxlBus
from balbot.hil.dxl_control_table import Addr
from balbot.hil.dxl_servo import Servo
from balbot.hil.pty import open_pty
from balbot.host import dxl
from balbot.host.errors import NoAnswerError, PortError
from dynamixel_sdk import port_handler


class Bench:
    """A pty with emulated servos behind it; ``run`` calls the CLI on its port."""

    def __init__(self, bus: DxlBus, path: str, capsys: pytest.CaptureFixture[str]) -> None:
        self.bus, self.path, self._capsys = bus, path, capsys

    def run(self, *argv: str) -> tuple[int, str, str]:
        self._capsys.readouterr()
        argv = (argv[0], argv[1], "--port", self.path, *argv[2:])
        code = main(list(argv))
        out, err = self._capsys.readouterr()
        return code, out, err

    def servo(self, dxl_id: int) -> Servo:
        s = self.bus.servo(dxl_id)
        assert s is not None, f"no servo {dxl_id}: {self.bus.servos}"
        return s


@pytest.fixture(autouse=True)
def generous_sdk_timeout(monkeypatch: pytest.MonkeyPatch) -> None:
    """The SDK waits 2 * LATENCY_TIMER + 2 ms for a status packet: 34 ms by default, which a
    loaded CI machine can miss. 100 ms makes that wait a failure guard, not a race (an
    absent servo then costs ~0.2 s)."""
    monkeypatch.setattr(port_handler, "LATENCY_TIMER", 100)


@pytest.fixture
def bench_of(capsys: pytest.CaptureFixture[str]) -> Iterator:
    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)        # the SDK busy-waits; let the bus thread answer soon
    opened: list[tuple] = []

    def make(*servos: Servo) -> Bench:
        pty = open_pty()
        bus = DxlBus(servos, fd=pty.master).start()
        opened.append((pty, bus))
        return Bench(bus, pty.path, capsys)

    yield make
    for pty, bus in opened:
        bus.stop()
        pty.close()
    sys.setswitchinterval(old)


def factory_servos() -> list[Servo]:
    """Four servos with the robot's IDs but factory settings (57600, position, 500 us)."""
    return [Servo(i) for i in (1, 2, 3, 4)]


def test_scan_finds_servos_at_each_baud(bench_of) -> None:
    b = bench_of(Servo(1), Servo(7, baud=1_000_000))
    code, out, _ = b.run("dxl", "scan", "--baud", "57600", "--baud", "1M")
    assert code == 0
    assert "57600    1  XM430-W350" in out
    assert "1000000    7  XM430-W350" in out


def test_scan_of_chosen_ids_at_the_wrong_baud_finds_nothing(bench_of) -> None:
    b = bench_of(Servo(1))
    code, out, _ = b.run("dxl", "scan", "--baud", "1000000", "--ids", "1-4")
    assert code == 1
    assert "no servo answered" in out


def test_info_reads_the_servo(bench_of) -> None:
    b = bench_of(Servo(2, operating_mode=1, return_delay_time=0))
    b.servo(2).present_input_voltage = 118
    b.servo(2).hardware_error = 0x20
    code, out, _ = b.run("dxl", "info", "--baud", "57600", "--id", "2")
    assert code == 0, out
    assert "XM430-W350 (1020)" in out and "1 (velocity)" in out
    assert "0 us" in out and "11.8 V" in out and "0x20 (overload)" in out


def test_info_at_the_wrong_baud_says_no_answer_and_how_to_find_it(bench_of) -> None:
    b = bench_of(Servo(1))
    code, _, err = b.run("dxl", "info", "--baud", "1M", "--id", "1")
    assert code == 2
    assert "servo 1 did not answer at 1000000 bit/s" in err and "balbot dxl scan" in err


def test_set_id_turns_torque_off_and_moves_the_servo(bench_of) -> None:
    b = bench_of(Servo(1), Servo(2))
    b.servo(1).set(Addr.TORQUE_ENABLE, 1)
    code, out, _ = b.run("dxl", "set-id", "--baud", "57600", "--id", "1", "3")
    assert code == 0 and "now ID 3" in out
    assert sorted(s.id for s in b.bus.servos) == [2, 3]
    assert not b.servo(3).torque_enabled


def test_set_id_refuses_an_id_already_taken(bench_of) -> None:
    b = bench_of(Servo(1), Servo(2))
    code, _, err = b.run("dxl", "set-id", "--baud", "57600", "--id", "1", "2")
    assert code == 2 and "ID 2 is already taken" in err
    assert sorted(s.id for s in b.bus.servos) == [1, 2]


def test_set_baud_switches_servo_and_checks_it_answers_there(bench_of) -> None:
    b = bench_of(Servo(1))
    code, out, _ = b.run("dxl", "set-baud", "--baud", "57600", "--id", "1", "1M")
    assert code == 0 and "1000000 bit/s" in out
    assert b.servo(1).baud == 1_000_000


def test_setup_configures_factory_servos_as_the_description_says(bench_of) -> None:
    b = bench_of(*factory_servos())
    code, out, _ = b.run("dxl", "setup", "--baud", "57600", "--baud", "1M")
    assert code == 0, out
    modes = {s.id: s.operating_mode for s in b.bus.servos}
    assert modes == {1: 1, 2: 1, 3: 3, 4: 3}
    assert {(s.baud, s.return_delay_time, s.torque_enabled) for s in b.bus.servos} == {
        (1_000_000, 0, False)}
    assert "knee_left: ID 3, position mode, 1000000 bit/s, return delay 0 us" in out
    code, out, _ = b.run("dxl", "setup", "--baud", "1M")          # idempotent
    assert code == 0 and out.count("(already set)") == 4


def test_setup_with_a_role_gives_the_only_servo_that_roles_id(bench_of) -> None:
    b = bench_of(Servo(1))
    code, out, _ = b.run("dxl", "setup", "--baud", "57600", "--baud", "1M",
                         "--role", "knee_right")
    assert code == 0, out
    s = b.bus.servos[0]
    assert (s.id, s.operating_mode, s.baud, s.return_delay_time) == (4, 3, 1_000_000, 0)


def test_setup_with_a_role_refuses_a_bus_with_two_servos(bench_of) -> None:
    b = bench_of(Servo(1), Servo(5))
    code, _, err = b.run("dxl", "setup", "--baud", "57600", "--role", "wheel_left")
    assert code == 2 and "exactly one servo" in err
    assert sorted(s.id for s in b.bus.servos) == [1, 5]


def test_setup_with_no_servo_answering_says_so(bench_of) -> None:
    b = bench_of()
    code, _, err = b.run("dxl", "setup", "--baud", "57600")
    assert code == 2 and "no servo answers" in err


@pytest.mark.parametrize("argv", [
    ("dxl", "scan", "--baud", "1200"),
    ("dxl", "info", "--baud", "1200"),
    ("dxl", "set-baud", "--id", "1", "1200"),
])
def test_1200_baud_is_refused_before_the_port_is_touched(bench_of, capsys, argv) -> None:
    b = bench_of(Servo(1))
    before = termios.tcgetattr(b.bus.fd)
    with pytest.raises(SystemExit) as exc:
        b.run(*argv)
    assert exc.value.code == 2
    assert "refusing 1200 bit/s" in capsys.readouterr().err
    assert termios.tcgetattr(b.bus.fd) == before


def test_library_refuses_1200_and_non_dynamixel_bauds() -> None:
    with pytest.raises(dxl.BaudError, match="bootloader"):
        dxl.DxlPort("/dev/null-never-opened", 1200)
    with pytest.raises(dxl.BaudError, match="not a Dynamixel baud"):
        dxl.parse_baud("38400")


def test_a_missing_port_is_named() -> None:
    with pytest.raises(PortError, match="no such port /dev/ttyNOPE"):
        dxl.DxlPort("/dev/ttyNOPE", 57_600)


def test_a_port_in_use_is_busy(bench_of) -> None:
    b = bench_of(Servo(1))
    with dxl.DxlPort(b.path, 57_600), pytest.raises(PortError, match="busy"):
        dxl.DxlPort(b.path, 57_600)


def test_permission_denied_hints_at_the_dialout_group() -> None:
    exc = dxl._port_error("/dev/ttyACM0", OSError(errno.EACCES, "Permission denied"))
    assert "dialout" in str(exc)


def test_no_answer_is_a_no_answer_error(bench_of) -> None:
    b = bench_of(Servo(1))
    with dxl.DxlPort(b.path, 57_600) as port, pytest.raises(NoAnswerError):
        dxl.info(port, 9)


def test_reboot_clears_a_latched_hardware_error(bench_of) -> None:
    """XM430 e-manual: a Hardware Error Status alert (here overload, bit 5, in Shutdown's
    default 52) keeps the torque off until a Reboot instruction (or a power cycle)."""
    b = bench_of(Servo(1))
    b.servo(1).hardware_error = 0x20
    assert not b.servo(1).torque_enabled
    code, out, err = b.run("dxl", "reboot", "--baud", "57600", "--id", "1")
    assert code == 0 and "servo 1 rebooted" in out and "overload" in out, (out, err)
    assert b.servo(1).hardware_error == 0 and b.servo(1).reboots == 1
