"""host.link.Robot against a fake robot on a pty: handshake, errors a person understands,
parameters (host bounds, robot nack), modes, telemetry order and sequence-gap counting."""

from __future__ import annotations

import errno
import math

import pytest
import serial
from balbot.common import protocol as P
from balbot.host import link
from balbot.host.errors import NoAnswerError, ParamError, PortError, SpecMismatchError
from balbot.host.link import CommandRefused, Robot

from tests.host.fake_robot import FakeRobot


@pytest.fixture
def fake():
    with FakeRobot() as fr:
        yield fr


@pytest.fixture
def robot(fake: FakeRobot):
    with Robot.connect(fake.port, timeout=2.0) as r:
        yield r


def test_connect_handshakes_and_reports_the_robot(robot: Robot, fake: FakeRobot) -> None:
    assert robot.info.spec_hash == P.SPEC_HASH
    assert robot.info.firmware_version == "fake-1"
    assert P.fault_names(robot.info.faults) == ["host_timeout"]
    assert fake.received[0] == P.HelloMsg(protocol_version=P.PROTOCOL_VERSION,
                                          spec_hash=P.SPEC_HASH)


def test_no_such_port_says_so_and_points_to_balbot_ports() -> None:
    with pytest.raises(PortError, match=r"no such port /dev/ttyNOPE0: .*`balbot ports`"):
        Robot.connect("/dev/ttyNOPE0")


def test_unknown_url_scheme_is_a_port_error() -> None:
    with pytest.raises(PortError, match="cannot open bogus://x"):
        Robot.connect("bogus://x")


def test_1200_baud_is_refused_because_it_resets_the_opencr() -> None:
    with pytest.raises(PortError, match="1200 baud.*bootloader"):
        Robot.connect("loop://", baudrate=1200)


@pytest.mark.parametrize("code, match", [
    (errno.EACCES, r"permission denied on /dev/ttyACM0: add yourself to the dialout group"),
    (errno.EAGAIN, r"/dev/ttyACM0 is busy: another program has it open"),
])
def test_os_errors_become_hints(monkeypatch, code: int, match: str) -> None:
    def fail(*a, **k):
        raise serial.SerialException(code, f"could not open port /dev/ttyACM0: [Errno {code}]")
    monkeypatch.setattr(link.serial, "serial_for_url", fail)
    with pytest.raises(PortError, match=match):
        Robot.connect("/dev/ttyACM0")


def test_a_second_open_of_a_busy_port_is_refused(fake: FakeRobot) -> None:
    with Robot.connect(fake.port, timeout=2.0), pytest.raises(PortError, match="is busy"):
        Robot.connect(fake.port, timeout=0.5)


def test_silent_robot_asks_whether_the_firmware_is_flashed() -> None:
    with FakeRobot(silent=True) as fr, pytest.raises(
            NoAnswerError, match=r"no answer from .* within 0.3 s: is the balbot firmware "
                                 r"flashed"):
        Robot.connect(fr.port, timeout=0.3)


def test_loop_url_works_and_an_echo_is_not_an_answer() -> None:
    # loop:// echoes our own hello back: bytes arrive, but no hello_reply.
    with pytest.raises(NoAnswerError, match=r"sent \d+ bytes but no balbot hello_reply"):
        Robot.connect("loop://", timeout=0.3)


def test_spec_mismatch_names_both_versions_and_hashes() -> None:
    with FakeRobot(spec_hash=0xDEADBEEF, version=7) as fr, pytest.raises(
            SpecMismatchError,
            match=rf"robot runs protocol v7 spec 0xdeadbeef, this host v{P.PROTOCOL_VERSION} "
                  rf"spec 0x{P.SPEC_HASH:08x}"):
        Robot.connect(fr.port, timeout=1.0)


def test_mismatch_can_be_overridden_to_inspect_the_robot() -> None:
    with FakeRobot(spec_hash=0xDEADBEEF) as fr, \
            Robot.connect(fr.port, timeout=1.0, check_spec=False) as r:
        assert r.info.spec_hash == 0xDEADBEEF


def test_an_undecodable_hello_reply_is_a_spec_mismatch() -> None:
    with FakeRobot(garbage_hello_reply=True) as fr, pytest.raises(
            SpecMismatchError, match="hello_reply this host cannot decode"):
        Robot.connect(fr.port, timeout=0.6)


def test_param_list_returns_the_robot_table_in_id_order(robot: Robot, fake: FakeRobot) -> None:
    params = robot.param_list()
    assert [p.name for p in params] == [p[0] for p in fake.params]
    assert [p.id for p in params] == list(range(len(fake.params)))


def test_param_set_checks_bounds_before_sending(robot: Robot, fake: FakeRobot) -> None:
    with pytest.raises(ParamError, match=r"k_alpha = 400 is outside its bounds \[0, 50\]"):
        robot.param_set("k_alpha", 400.0)
    with pytest.raises(ParamError, match="k_alpha = nan: not a finite number"):  # issue 11
        robot.param_set("k_alpha", math.nan)
    assert not any(isinstance(m, P.ParamSetMsg) for m in fake.received)


def test_param_set_returns_the_live_value(robot: Robot) -> None:
    p = robot.param_set("k_alpha", 4.5)
    assert (p.name, p.value) == ("k_alpha", 4.5)
    assert robot.param_get("k_alpha").value == 4.5


def test_robot_nack_leaves_the_value_and_says_why(robot: Robot, fake: FakeRobot) -> None:
    pid = [p[0] for p in fake.params].index("k_alpha")
    fake.params[pid][3] = 10.0             # the robot's bound is tighter than the host's
    with pytest.raises(ParamError, match=r"robot refused k_alpha = 20: out_of_range: "
                                         r"outside \[0, 10\] \(value unchanged\)"):
        robot.param_set("k_alpha", 20.0)
    assert robot.param_get("k_alpha").value == fake.params[pid][1] != 20.0


def test_repeated_sets_never_return_a_stale_value(robot: Robot) -> None:
    for value in (1.0, 2.0, 3.0, 2.5):
        assert robot.param_set("k_alpha", value).value == value
        assert robot.param_get("k_alpha").value == value


def test_unknown_param_suggests_a_close_name(robot: Robot) -> None:
    with pytest.raises(ParamError, match=r"unknown parameter 'k_alfa'; did you mean k_alpha"):
        robot.param_set("k_alfa", 1.0)


def test_set_mode_waits_for_ack_and_raises_on_nack(robot: Robot, fake: FakeRobot) -> None:
    with pytest.raises(CommandRefused, match="refused mode track: refused: balance first"):
        robot.set_mode("track")
    robot.set_mode("balance")
    assert fake.mode == 1
    with pytest.raises(ValueError, match="unknown mode 'dance'; one of: idle, balance"):
        robot.set_mode("dance")


def test_set_mode_asks_again_while_the_attitude_is_settling(robot: Robot,
                                                             fake: FakeRobot) -> None:
    fake.settling_refusals = 3       # a robot just booted: the estimate has not converged
    robot.set_mode("balance")
    assert fake.mode == 1 and fake.settling_refusals == 0
    fake.tilted = True               # not transient: refused at once, not retried
    with pytest.raises(CommandRefused, match="not upright"):
        robot.set_mode("balance")


def test_a_lost_reply_is_recovered_by_resending(robot: Robot, fake: FakeRobot) -> None:
    fake.drop_replies = 1
    robot.set_mode("balance")
    fake.drop_replies = 2
    assert robot.param_get("k_alpha").name == "k_alpha"
    # two requests went unanswered; more resends are fine (the 0.25 s retry is wall time)
    assert sum(isinstance(m, P.ParamGetMsg) for m in fake.received) >= 3
    assert fake.drop_replies == 0


def test_fire_and_forget_commands_reach_the_robot(robot: Robot, fake: FakeRobot) -> None:
    robot.send_setpoint(0.2, -0.1, 0.01)
    robot.send_heartbeat()
    robot.send_traj_point(1000, 1.0, 2.0, 0.5, 0.25, 0.5)
    # acked after the others: they have all arrived (a named controller: no param_get first)
    robot.set_mode("idle", controller="smc")
    kinds = [type(m).__name__ for m in fake.received]
    assert kinds[-4:] == ["SetpointMsg", "HeartbeatMsg", "TrajPointMsg", "ModeMsg"]
    assert fake.received[-4] == P.SetpointMsg(v=pytest.approx(0.2), w=pytest.approx(-0.1),
                                              knee_height=pytest.approx(0.01))


def test_telemetry_arrives_in_order_with_seq_and_gaps_are_counted() -> None:
    with FakeRobot(skip_seq_every=4) as fr, Robot.connect(fr.port, timeout=2.0) as r:
        fr.send_telemetry(12)
        got = [r.read_telemetry(timeout=2.0) for _ in range(12)]
        assert [t["t_us"] for t in got] == [i * 20000 for i in range(12)]
        assert all(isinstance(t["seq"], int) and "pitch" in t for t in got)
        # 13 frames sent (hello_reply + 12), every 4th one skipped a seq number.
        assert r.stats.seq_gaps == 13 // 4
        assert r.read_telemetry(timeout=0.05) is None


def test_frames_dropped_by_a_full_host_queue_count_as_lost(monkeypatch, robot: Robot,
                                                          fake: FakeRobot) -> None:
    monkeypatch.setattr(link, "TELEMETRY_QUEUE", 4)
    fake.send_telemetry(10)
    fake.send(P.AckMsg(msg_id=0, seq=0))     # a marker: once it is seen, all 10 have arrived
    assert robot._wait_reply(lambda f: f.name == "ack", 2.0) is not None
    got = [robot.read_telemetry(timeout=0) for _ in range(4)]
    assert [t["t_us"] for t in got] == [i * 20000 for i in range(6, 10)]
    assert robot.stats.telemetry_overflow == 6
    assert [t["lost_before"] for t in got] == [6, 0, 0, 0]


def test_latest_telemetry_skips_to_the_newest_frame(robot: Robot, fake: FakeRobot) -> None:
    fake.send_telemetry(5)
    fake.send(P.AckMsg(msg_id=0, seq=0))     # a marker: once it is seen, all 5 have arrived
    robot._wait_reply(lambda f: f.name == "ack", 2.0)
    assert robot.read_telemetry(timeout=1.0, latest=True)["t_us"] == 4 * 20000
    assert robot.read_telemetry(timeout=0.05) is None


def test_telemetry_iterator_raises_when_the_robot_falls_silent(robot: Robot,
                                                               fake: FakeRobot) -> None:
    fake.send_telemetry(3)
    it = robot.telemetry(timeout=0.3)
    assert [next(it)["t_us"] for _ in range(3)] == [0, 20000, 40000]
    with pytest.raises(NoAnswerError, match="no telemetry for 0.3 s"):
        next(it)


def test_log_messages_are_kept_and_passed_to_on_log(robot: Robot, fake: FakeRobot) -> None:
    seen: list[tuple[str, str]] = []
    robot.on_log = lambda level, text: seen.append((level, text))
    fake.send(P.LogMsg(level=2, text="battery low"))
    fake.send_telemetry(1)
    assert robot.read_telemetry(timeout=2.0) is not None
    assert seen == [("warn", "battery low")] and robot.logs[-1][1:] == ("warn", "battery low")


def test_close_is_idempotent_and_later_sends_fail_clearly(fake: FakeRobot) -> None:
    r = Robot.connect(fake.port, timeout=2.0)
    r.close()
    r.close()
    with pytest.raises(PortError, match="the link is closed"):
        r.send_heartbeat()


def test_list_ports_marks_opencr(monkeypatch) -> None:
    class P_:  # what serial.tools.list_ports.comports() yields
        def __init__(self, device, vid, pid):
            self.device, self.vid, self.pid = device, vid, pid
            self.description, self.serial_number = "OpenCR Virtual ComPort", "X1"
    monkeypatch.setattr(link.serial.tools.list_ports, "comports",
                        lambda: [P_("/dev/ttyUSB0", 0x0403, 0x6014),
                                 P_("/dev/ttyACM0", 0x0483, 0x5740)])
    ports = link.list_ports()
    assert [(p.device, p.is_opencr) for p in ports] == [("/dev/ttyACM0", True),
                                                         ("/dev/ttyUSB0", False)]
    assert link.default_port(None) == "/dev/ttyACM0"


def test_any_pyserial_url_works_socket_for_a_robot_on_the_network() -> None:
    import socket
    import threading

    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]

    def answer() -> None:
        conn, _ = server.accept()
        dec = P.Decoder()
        with conn:
            while True:
                data = conn.recv(4096)
                if not data:
                    return
                for f in dec.feed(data):
                    if f.name == "hello":
                        reply = P.HelloReplyMsg(protocol_version=P.PROTOCOL_VERSION,
                                                spec_hash=P.SPEC_HASH, firmware_version="tcp")
                        conn.sendall(P.encode(reply, 0))

    th = threading.Thread(target=answer, daemon=True)
    th.start()
    try:
        with Robot.connect(f"socket://127.0.0.1:{port}", timeout=2.0) as r:
            assert r.info.firmware_version == "tcp"
    finally:
        server.close()
    th.join(timeout=2)
