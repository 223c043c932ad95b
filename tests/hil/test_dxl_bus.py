"""The emulated Dynamixel bus: wire format and servo rules byte by byte (feed), then the
real dynamixel-sdk talking to it over a pty."""

from __future__ import annotations

import struct
import sys
from collections.abc import Iterator

import pytest
from balbot.codegen.robot import load
from balbot.hil.dxl_bus import DxlBus
from balbot.hil.dxl_control_table import Addr
from balbot.hil.dxl_packet import ALERT, Err, Inst, crc16, instruction_packet, stuff, unstuff
from balbot.hil.dxl_servo import Servo, robot_servos
from balbot.hil.pty import open_pty
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupBulkRead,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
    Protocol2PacketHandler,
    port_handler,
)


def parse_status(data: bytes) -> list[tuple[int, int, bytes]]:
    """Split status packets into (id, error, params), checking CRC and instruction."""
    out = []
    while data:
        assert data[:4] == b"\xff\xff\xfd\x00"
        length = struct.unpack_from("<H", data, 5)[0]
        pkt, data = data[:7 + length], data[7 + length:]
        assert crc16(pkt[:-2]) == struct.unpack("<H", pkt[-2:])[0]
        body = unstuff(pkt[7:-2])
        assert body[0] == Inst.STATUS
        out.append((pkt[4], body[1], body[2:]))
    return out


def read(dxl_id: int, addr: int, length: int) -> bytes:
    return instruction_packet(dxl_id, Inst.READ, struct.pack("<HH", addr, length))


def write(dxl_id: int, addr: int, data: bytes) -> bytes:
    return instruction_packet(dxl_id, Inst.WRITE, struct.pack("<H", addr) + data)


@pytest.fixture
def bus() -> DxlBus:
    return DxlBus([Servo(1), Servo(2)], baud=57_600)


# --- wire format ---------------------------------------------------------------------
def test_crc_matches_the_manuals_ping_example_and_the_sdk() -> None:
    assert instruction_packet(1, Inst.PING).hex() == "fffffd0001030001194e"
    data = bytes(range(256)) * 2
    assert crc16(data) == Protocol2PacketHandler().updateCRC(0, list(data), len(data))


def test_stuffing_inserts_fd_after_a_header_pattern_and_round_trips() -> None:
    body = b"\x55\x00\xff\xff\xfd\x01\xff\xff\xfd"
    assert stuff(body) == b"\x55\x00\xff\xff\xfd\xfd\x01\xff\xff\xfd\xfd"
    assert unstuff(stuff(body)) == body


def test_status_packet_is_stuffed_and_its_length_counts_the_stuffing(bus: DxlBus) -> None:
    bus.servo(1).present_velocity = 0x00FDFFFF            # LE bytes FF FF FD 00
    reply = bus.feed(read(1, Addr.PRESENT_VELOCITY, 4))
    assert b"\xff\xff\xfd\xfd" in reply[4:]
    assert parse_status(reply) == [(1, 0, b"\xff\xff\xfd\x00")]


def test_stuffed_instruction_is_unstuffed_before_it_is_applied(bus: DxlBus) -> None:
    bus.feed(write(1, Addr.OPERATING_MODE, b"\x04"))          # extended position: wide range
    pkt = write(1, Addr.GOAL_POSITION, b"\xff\xff\xfd\xff")   # instruction_packet stuffs
    assert b"\xff\xff\xfd\xfd" in pkt[4:]
    assert parse_status(bus.feed(pkt)) == [(1, 0, b"")]
    assert bus.servo(1).goal_position == -131073


def test_noise_and_split_packets_are_resynchronised(bus: DxlBus) -> None:
    pkt = instruction_packet(2, Inst.PING)
    assert bus.feed(b"\x00\xff\x12\xff\xff\xfd" + pkt[:5]) == b""
    assert parse_status(bus.feed(pkt[5:])) == [(2, 0, struct.pack("<HB", 1020, 48))]


def test_a_bad_crc_is_answered_with_a_crc_error(bus: DxlBus) -> None:
    pkt = bytearray(instruction_packet(1, Inst.PING))
    pkt[-1] ^= 0xFF
    assert parse_status(bus.feed(bytes(pkt))) == [(1, Err.CRC, b"")]
    assert bus.stats.crc_errors == 1


# --- control table rules -------------------------------------------------------------
def test_read_returns_the_xm430_identity(bus: DxlBus) -> None:
    [(_, err, data)] = parse_status(bus.feed(read(1, Addr.MODEL_NUMBER, 12)))
    assert err == 0
    assert struct.unpack_from("<H", data)[0] == 1020
    assert data[Addr.ID] == 1 and data[Addr.BAUD_RATE] == 1
    assert data[Addr.RETURN_DELAY_TIME] == 250 and data[Addr.OPERATING_MODE] == 3


def test_eeprom_is_writable_only_with_torque_off(bus: DxlBus) -> None:
    bus.feed(write(1, Addr.TORQUE_ENABLE, b"\x01"))
    assert parse_status(bus.feed(write(1, Addr.OPERATING_MODE, b"\x01")))[0][1] == Err.ACCESS
    assert bus.servo(1).operating_mode == 3
    bus.feed(write(1, Addr.TORQUE_ENABLE, b"\x00"))
    assert parse_status(bus.feed(write(1, Addr.OPERATING_MODE, b"\x01")))[0][1] == 0
    assert bus.servo(1).operating_mode == 1


@pytest.mark.parametrize(("addr", "data", "err"), [
    (Addr.MODEL_NUMBER, b"\x00\x00", Err.ACCESS),          # read-only
    (Addr.PRESENT_POSITION, b"\x00" * 4, Err.ACCESS),
    (Addr.OPERATING_MODE, b"\x02", Err.DATA_RANGE),        # no mode 2
    (Addr.BAUD_RATE, b"\x08", Err.DATA_RANGE),
    (Addr.ID, b"\xfd", Err.DATA_RANGE),
    (Addr.GOAL_VELOCITY, struct.pack("<i", 351), Err.DATA_LIMIT),   # > Velocity Limit
    (Addr.GOAL_POSITION, struct.pack("<i", 4096), Err.DATA_LIMIT),  # > Max Position Limit
    (200, b"\x00", Err.ACCESS),                            # past the table
])
def test_bad_writes_are_refused_and_change_nothing(bus: DxlBus, addr: int, data: bytes,
                                                   err: int) -> None:
    before = bytes(bus.servo(1).table)
    assert parse_status(bus.feed(write(1, addr, data)))[0][1] == err
    assert bytes(bus.servo(1).table) == before


def test_a_new_id_answers_after_the_old_id_acknowledged(bus: DxlBus) -> None:
    assert parse_status(bus.feed(write(1, Addr.ID, b"\x07"))) == [(1, 0, b"")]
    assert bus.feed(instruction_packet(1, Inst.PING)) == b""
    assert parse_status(bus.feed(instruction_packet(7, Inst.PING)))[0][0] == 7


def test_a_servo_answers_only_at_its_own_baud(bus: DxlBus) -> None:
    assert parse_status(bus.feed(write(1, Addr.BAUD_RATE, b"\x03"))) == [(1, 0, b"")]
    assert bus.feed(instruction_packet(1, Inst.PING)) == b""        # line still 57600
    bus.baud = 1_000_000
    assert parse_status(bus.feed(instruction_packet(1, Inst.PING)))[0][0] == 1
    assert bus.feed(instruction_packet(2, Inst.PING)) == b""


def test_status_return_level_silences_writes_but_not_reads_or_pings(bus: DxlBus) -> None:
    bus.feed(write(1, Addr.STATUS_RETURN_LEVEL, b"\x01"))
    assert bus.feed(write(1, Addr.LED, b"\x01")) == b""
    assert bus.servo(1).get(Addr.LED) == 1
    assert parse_status(bus.feed(read(1, Addr.LED, 1))) == [(1, 0, b"\x01")]
    bus.feed(write(1, Addr.STATUS_RETURN_LEVEL, b"\x00"))
    assert bus.feed(read(1, Addr.LED, 1)) == b""
    assert len(parse_status(bus.feed(instruction_packet(1, Inst.PING)))) == 1


def test_hardware_error_sets_alert_and_only_reboot_clears_it(bus: DxlBus) -> None:
    s = bus.servo(1)
    bus.feed(write(1, Addr.TORQUE_ENABLE, b"\x01"))
    s.hardware_error = 0x20                                  # overload
    assert not s.torque_enabled
    [(_, err, data)] = parse_status(bus.feed(read(1, Addr.HARDWARE_ERROR_STATUS, 1)))
    assert err == ALERT and data == b"\x20"
    assert parse_status(bus.feed(write(1, Addr.TORQUE_ENABLE, b"\x01")))[0][1] == ALERT | Err.ACCESS
    assert parse_status(bus.feed(instruction_packet(1, Inst.REBOOT))) == [(1, ALERT, b"")]
    assert s.hardware_error == 0 and s.reboots == 1
    assert parse_status(bus.feed(write(1, Addr.TORQUE_ENABLE, b"\x01"))) == [(1, 0, b"")]


def test_reboot_resets_ram_but_keeps_eeprom_and_position(bus: DxlBus) -> None:
    s = bus.servo(1)
    bus.feed(write(1, Addr.OPERATING_MODE, b"\x01") + write(1, Addr.TORQUE_ENABLE, b"\x01")
             + write(1, Addr.GOAL_VELOCITY, struct.pack("<i", 50)))
    s.present_position = 1234
    bus.feed(instruction_packet(1, Inst.REBOOT))
    assert (s.torque_enabled, s.goal_velocity, s.operating_mode) == (False, 0, 1)
    assert s.goal_position == s.present_position == 1234


@pytest.mark.parametrize(("option", "expect_id", "expect_baud"), [
    (0xFF, 1, 57_600), (0x01, 9, 57_600), (0x02, 9, 1_000_000)])
def test_factory_reset_options_keep_what_they_say(option: int, expect_id: int,
                                                  expect_baud: int) -> None:
    s = Servo(9, baud=1_000_000, operating_mode=1, return_delay_time=0)
    bus = DxlBus([s], baud=1_000_000)
    assert parse_status(bus.feed(instruction_packet(9, Inst.FACTORY_RESET, bytes([option])))) \
        == [(9, 0, b"")]
    assert (s.id, s.baud, s.operating_mode, s.return_delay_time) == (
        expect_id, expect_baud, 3, 250)


def test_reg_write_waits_for_action(bus: DxlBus) -> None:
    pkt = instruction_packet(BROADCAST := 0xFE, Inst.REG_WRITE,
                             struct.pack("<H", Addr.LED) + b"\x01")
    assert bus.feed(pkt) == b""
    assert bus.servo(1).get(Addr.REGISTERED_INSTRUCTION) == 1
    assert bus.servo(1).get(Addr.LED) == 0
    bus.feed(instruction_packet(BROADCAST, Inst.ACTION))
    assert [s.get(Addr.LED) for s in bus.servos] == [1, 1]


def test_sync_read_answers_in_the_order_asked_and_skips_absent_ids(bus: DxlBus) -> None:
    bus.servo(1).present_position, bus.servo(2).present_position = 11, -22
    pkt = instruction_packet(0xFE, Inst.SYNC_READ,
                             struct.pack("<HH", Addr.PRESENT_POSITION, 4) + bytes([2, 5, 1]))
    assert parse_status(bus.feed(pkt)) == [
        (2, 0, struct.pack("<i", -22)), (1, 0, struct.pack("<i", 11))]


def test_a_disconnected_servo_answers_nothing(bus: DxlBus) -> None:
    bus.servo(2).connected = False
    assert bus.feed(instruction_packet(2, Inst.PING)) == b""
    assert len(parse_status(bus.feed(instruction_packet(0xFE, Inst.PING)))) == 1


def test_hooks_see_writes_and_refresh_reads(bus: DxlBus) -> None:
    writes: list[tuple[int, int, int]] = []
    s = bus.servo(1)
    s.on_write = lambda servo, addr, n: writes.append((servo.id, addr, n))
    s.on_read = lambda servo, addr, n: setattr(servo, "present_velocity", 77)
    bus.feed(write(1, Addr.TORQUE_ENABLE, b"\x01"))
    assert writes == [(1, Addr.TORQUE_ENABLE, 1)] and s.torque_enabled
    assert parse_status(bus.feed(read(1, Addr.PRESENT_VELOCITY, 4)))[0][2] == \
        struct.pack("<i", 77)


def test_robot_servos_are_configured_as_the_description_says() -> None:
    robot = load()
    servos = robot_servos(robot)
    assert [s.id for s in servos] == [1, 2, 3, 4]
    assert [s.operating_mode for s in servos] == [1, 1, 3, 3]
    assert {s.baud for s in servos} == {int(robot["dxl_baud"])}
    assert {s.return_delay_time for s in servos} == {0}


# --- the real SDK over a pty -------------------------------------------------------------
@pytest.fixture
def sdk(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[DxlBus, PortHandler, PacketHandler]]:
    # The SDK waits 2 * LATENCY_TIMER + 2 ms for a status packet (34 ms by default): make
    # that a failure guard a loaded machine cannot miss, not a race.
    monkeypatch.setattr(port_handler, "LATENCY_TIMER", 100)
    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)      # the SDK busy-waits; let the bus thread answer soon
    with open_pty() as pty:
        bus = DxlBus([Servo(1), Servo(2), Servo(3, baud=1_000_000)], fd=pty.master)
        with bus:
            port = PortHandler(pty.path)
            assert port.setBaudRate(57_600)
            try:
                yield bus, port, PacketHandler(2.0)
            finally:
                port.closePort()
    sys.setswitchinterval(old)


def test_sdk_pings_and_reads_at_the_ports_baud(sdk: tuple) -> None:
    bus, port, pk = sdk
    assert pk.ping(port, 1) == (1020, COMM_SUCCESS, 0)
    assert pk.ping(port, 3)[1] == COMM_RX_TIMEOUT           # it listens at 1M
    assert pk.read1ByteTxRx(port, 2, Addr.RETURN_DELAY_TIME) == (250, COMM_SUCCESS, 0)


def test_sdk_baud_change_follows_the_pty_termios(sdk: tuple) -> None:
    bus, port, pk = sdk
    assert pk.write1ByteTxRx(port, 1, Addr.BAUD_RATE, 3) == (COMM_SUCCESS, 0)
    assert pk.ping(port, 1)[1] == COMM_RX_TIMEOUT
    assert port.setBaudRate(1_000_000)
    ids, result = pk.broadcastPing(port)
    assert result == COMM_SUCCESS and sorted(ids) == [1, 3]


def test_sdk_group_sync_read_write_and_bulk_read(sdk: tuple) -> None:
    bus, port, pk = sdk
    with bus.lock:
        bus.servo(1).present_velocity, bus.servo(2).present_position = -5, 4000
    rd = GroupSyncRead(port, pk, Addr.PRESENT_VELOCITY, 8)
    assert rd.addParam(1) and rd.addParam(2)
    assert rd.txRxPacket() == COMM_SUCCESS
    assert rd.getData(1, Addr.PRESENT_VELOCITY, 4) == (-5) & 0xFFFFFFFF
    assert rd.getData(2, Addr.PRESENT_POSITION, 4) == 4000
    wr = GroupSyncWrite(port, pk, Addr.LED, 1)
    assert wr.addParam(1, [1]) and wr.addParam(2, [1])
    assert wr.txPacket() == COMM_SUCCESS
    assert pk.read1ByteTxRx(port, 2, Addr.LED) == (1, COMM_SUCCESS, 0)  # after the write
    bulk = GroupBulkRead(port, pk)
    assert bulk.addParam(1, Addr.ID, 1) and bulk.addParam(2, Addr.PRESENT_POSITION, 4)
    assert bulk.txRxPacket() == COMM_SUCCESS
    assert bulk.getData(2, Addr.PRESENT_POSITION, 4) == 4000


def test_sdk_sees_status_errors_and_the_alert_bit(sdk: tuple) -> None:
    bus, port, pk = sdk
    assert pk.write1ByteTxRx(port, 1, Addr.TORQUE_ENABLE, 1) == (COMM_SUCCESS, 0)
    assert pk.write1ByteTxRx(port, 1, Addr.ID, 9) == (COMM_SUCCESS, Err.ACCESS)
    with bus.lock:
        bus.servo(2).hardware_error = 0x04
    value, result, error = pk.read1ByteTxRx(port, 2, Addr.HARDWARE_ERROR_STATUS)
    assert (value, result, error) == (0x04, COMM_SUCCESS, ALERT)
