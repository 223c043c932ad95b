"""The routing hub of `balbot serve` (host/server.py carries its bytes): frames in from the
robot and from each client, frames out to the robot and to each client's queue. No
sockets, no threads of its own; thread-safe. Why it has to exist: both directions carry
u8 sequence numbers, and replies name the request by its seq.

- Robot -> clients: telemetry, log and unknown frames go to every client; ``ack``/``nack``
  to the client whose request had that robot-side seq, rewritten to that client's own seq;
  ``param_value`` to the clients waiting for that id (param_get/param_set) or listing;
  ``hello_reply`` to the clients waiting for one. Each client gets its own consecutive
  sequence, so frames meant for others are not counted as lost; frames the robot lost
  (its sequence gaps) and frames dropped from this client's full queue show as gaps.
- Clients -> robot: only whole, valid host frames are forwarded, renumbered in one
  sequence; garbage from one client never reaches the robot's parser. Commands come only
  from the client in control; each client is held to its in-flight and rate limits.
- A client that stops reading never stalls anybody: its queue is bounded (oldest dropped,
  counted). The hub sends nothing on its own: the robot's host timeout still stops it
  when the client that drives it goes quiet.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from balbot.common import protocol as P
from balbot.host.serve_preamble import CONTROL_TAKEN, NOT_IN_CONTROL

__all__ = ["Hub", "HubStats", "Client", "CLIENT_QUEUE", "MAX_IN_FLIGHT", "REQUEST_RATE",
           "REQUEST_BURST", "STREAM_RATE", "STREAM_BURST", "CLIENT_OUTQ", "COMMANDS", "ACKED",
           "STREAMS"]

#: Frames queued for one client before its oldest are dropped: 40 s of telemetry at 50 Hz.
CLIENT_QUEUE = 2000
#: Per client: requests (anything answered) queued or awaiting an ack, and rates in
#: frames per second of requests and of streams (setpoint, traj_point, heartbeat: a track
#: sends 60/s, teleop 50/s). Beyond them frames are dropped (counted; the client is told
#: once a second); the link's own requests resend every 0.25 s and stay well within.
MAX_IN_FLIGHT = 8
REQUEST_RATE, REQUEST_BURST = 50.0, 50.0
STREAM_RATE, STREAM_BURST = 500.0, 200.0
CLIENT_OUTQ = 256           # frames toward the robot one client may have queued
#: Frames only the client in control may send (modes, motion, parameters, EEPROM).
COMMANDS = frozenset({"mode", "setpoint", "traj_point", "param_set", "param_commit",
                      "param_reset"})
ACKED = frozenset({"mode", "param_set", "param_commit", "param_reset"})
STREAMS = frozenset({"setpoint", "traj_point", "heartbeat"})
_PENDING_S = 3.0            # how long a request waits for its param_value / hello_reply
_ACK_WAIT_S = 0.5           # a command's ack holds other requests this long at most
_LISTING_S = 1.0            # a listing with no param_value for this long has ended
_HOST_IDS = frozenset(m.id for m in P.SPEC.messages if m.sender == "host")
_ACK_IDS = frozenset((P.BY_NAME["ack"].ID, P.BY_NAME["nack"].ID))
_PARAM_LIST_ID = P.BY_NAME["param_list"].ID


@dataclass
class HubStats:
    robot_frames: int = 0       # valid frames from the robot
    robot_gaps: int = 0         # frames the robot's sequence numbers say were lost
    forwarded: int = 0          # client frames written to the robot
    rejected: int = 0           # client frames not forwarded (robot-to-host ids)
    unrouted: int = 0           # replies nobody waited for
    link_down_drops: int = 0    # client frames while the robot link was down
    not_in_control: int = 0     # commands from a client that does not hold control
    rate_limited: int = 0       # frames beyond a client's rate or in-flight limit


class _Bucket:
    """A token bucket: ``rate`` frames per second on average, bursts of ``burst``."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst, self.level = rate, burst, burst
        self.t = time.monotonic()

    def take(self, now: float) -> bool:
        self.level = min(self.burst, self.level + (now - self.t) * self.rate)
        self.t = now
        if self.level < 1.0:
            return False
        self.level -= 1.0
        return True


class Client:
    """One connected client as the hub sees it (the transport subclasses :meth:`_push`)."""

    #: A client that commands takes control when nobody holds it (first come). The
    #: server's own client (Foxglove, recording) never holds it: it commands only when
    #: nobody does.
    claims = True

    def __init__(self, name: str, max_queue: int = CLIENT_QUEUE) -> None:
        self.name = name
        self.decoder = P.Decoder()
        self.tx_seq = 0
        self.max_queue = max_queue
        self.queue: deque[bytes] = deque()
        self.delivered = 0
        self.dropped = 0          # frames dropped because this client did not read them
        self.connected = time.monotonic()
        self.take_control = False  # asked for with the BALBOT-TAKE-CONTROL preamble
        self.outq: deque[P.Frame] = deque()     # frames toward the robot, not yet sent
        self.requests = _Bucket(REQUEST_RATE, REQUEST_BURST)
        self.streams = _Bucket(STREAM_RATE, STREAM_BURST)
        self.limited = 0          # frames of this client dropped by its limits
        self.refused = 0          # commands refused: another client has control
        self._noticed = -math.inf

    def enqueue(self, data: bytes) -> None:
        """Called with the hub lock held."""
        if len(self.queue) >= self.max_queue:
            self.queue.popleft()
            self.dropped += 1
        self.queue.append(data)
        self.delivered += 1
        self._wake()

    def _wake(self) -> None:
        pass


class Hub:
    """Routes frames between one robot and its clients (transport-free: bytes in, bytes
    out through ``write_robot`` and each client's queue). Thread-safe.

    Toward the robot each client has its own queue, served round robin (``pump``), so a
    client that floods waits behind itself only; and since the robot has a small reply
    budget per control period (protocol.toml tx_frames_per_period) that a parameter
    listing spends whole, a command waits for a running listing to end and no other
    client's request goes out while a command waits for its ack: its first try is
    answered. ``robot_room()`` says whether the serial writer takes more now."""

    def __init__(self, write_robot: Callable[[bytes], bool],
                 on_param_value: Callable[[Any], None] | None = None, *,
                 robot_room: Callable[[], bool] | None = None,
                 log: Callable[[str], None] | None = None,
                 max_in_flight: int = MAX_IN_FLIGHT) -> None:
        self.lock = threading.RLock()
        self._write_robot = write_robot
        self._robot_room = robot_room or (lambda: True)
        self._on_param_value = on_param_value
        self._log = log or (lambda _text: None)
        self.max_in_flight = max_in_flight
        self.clients: list[Client] = []
        self.controller: Client | None = None
        self.stats = HubStats()
        self.link_up = True
        self._decoder = P.Decoder()
        self._last_robot_seq: int | None = None
        self._tx_seq = 0
        self._sent: dict[int, tuple[Client, int, int]] = {}   # robot-side seq -> request
        self._pending_params: dict[int, dict[Client, float]] = {}
        self._pending_hello: dict[Client, float] = {}
        self._listers: dict[Client, float] = {}
        self._acks_due: dict[int, tuple[Client, float]] = {}  # commands awaiting ack
        self._listing_since: float | None = None              # a param_list runs
        self._rr = 0

    # --- clients -------------------------------------------------------------------------
    def attach(self, client: Client) -> None:
        with self.lock:
            self.clients.append(client)

    def detach(self, client: Client) -> None:
        with self.lock:
            if client in self.clients:
                self.clients.remove(client)
            if self.controller is client:
                self.controller = None
                self._log(f"control: {client.name} left, nobody holds it")
            client.outq.clear()
            self._pending_hello.pop(client, None)
            self._listers.pop(client, None)
            for waiting in self._pending_params.values():
                waiting.pop(client, None)
            for seq in [s for s, req in self._sent.items() if req[0] is client]:
                del self._sent[seq]
            for seq in [s for s, (c, _) in self._acks_due.items() if c is client]:
                del self._acks_due[seq]

    def take_control(self, client: Client) -> None:
        """``client`` commands from now on; the one that held control is told why."""
        with self.lock:
            old, self.controller = self.controller, client
            if old is not None and old is not client:
                self._log(f"control: {client.name} took it from {old.name}")
                self._notify(old, "warn", CONTROL_TAKEN)
            else:
                self._log(f"control: {client.name} took it")

    def from_client(self, client: Client, data: bytes) -> None:
        """Bytes a client sent: whole valid host frames are queued toward the robot (the
        commands only from the client in control), within the client's limits."""
        now = time.monotonic()
        with self.lock:
            for frame in client.decoder.feed(data):
                msg = frame.msg
                if msg.ID not in _HOST_IDS:
                    self.stats.rejected += 1
                    continue
                if not self.link_up:
                    self.stats.link_down_drops += 1
                    continue
                name = frame.name
                if (name in COMMANDS or name == "heartbeat") and \
                        not self._may_command(client, frame, now):
                    continue
                stream = name in STREAMS
                in_flight = 0 if stream else (
                    sum(f.name not in STREAMS for f in client.outq)
                    + sum(c is client for c, _ in self._acks_due.values()))
                if in_flight >= self.max_in_flight or \
                        not (client.streams if stream else client.requests).take(now):
                    self.stats.rate_limited += 1
                    client.limited += 1
                    if now - client._noticed > 1.0:
                        client._noticed = now
                        self._notify(client, "warn", "serve: too many requests, dropped")
                    continue
                client.outq.append(frame)
                if len(client.outq) > CLIENT_OUTQ:    # the robot link is congested
                    client.outq.popleft()
                    client.limited += 1
                    self.stats.rate_limited += 1
            self.pump(now)

    def _may_command(self, client: Client, frame: P.Frame, now: float) -> bool:
        if self.controller is None:
            if frame.name != "heartbeat" and client.claims:
                self.controller = client
                self._log(f"control: {client.name} took it (first to command)")
            return True
        if self.controller is client:
            return True
        if frame.name == "heartbeat":     # only the controller's keep the robot going
            return False
        self.stats.not_in_control += 1
        client.refused += 1
        if frame.name in ACKED:            # answered as the robot would: a nack
            nack = P.NackMsg(msg_id=frame.msg.ID, seq=frame.seq, code=P.NackCode.REFUSED,
                             reason=NOT_IN_CONTROL)
            self._deliver(client, nack.ID, nack.pack())
        elif now - client._noticed > 1.0:  # streams: told once a second
            client._noticed = now
            self._notify(client, "warn", f"serve: {NOT_IN_CONTROL}: {frame.name} dropped")
        return False

    def _held(self, client: Client, name: str) -> bool:
        """Whether ``client``'s next frame (``name``) must wait (see the class doc)."""
        if name in STREAMS:
            return False
        if self._listing_since is not None:
            return True
        if name in ACKED:
            return False
        return any(c is not client for c, _ in self._acks_due.values()) or any(
            c is not client and c.outq and c.outq[0].name in ACKED for c in self.clients)

    def pump(self, now: float | None = None) -> None:
        """Send what may go now, one frame per client per round (round robin)."""
        now = time.monotonic() if now is None else now
        with self.lock:
            for seq in [s for s, (_, t) in self._acks_due.items() if now - t > _ACK_WAIT_S]:
                del self._acks_due[seq]
            if self._listing_since is not None and now - self._listing_since > _LISTING_S:
                self._listing_since = None
            progressed = True
            while progressed:
                progressed = False
                n = len(self.clients)
                for i in range(n):
                    c = self.clients[(self._rr + i) % n]
                    if not c.outq or self._held(c, c.outq[0].name):
                        continue
                    if not self._robot_room():
                        return
                    self._send(c, c.outq.popleft(), now)
                    progressed = True
                self._rr = (self._rr + 1) % max(1, n)

    def _send(self, client: Client, frame: P.Frame, now: float) -> None:
        msg, name = frame.msg, frame.name
        if name == "hello":
            self._pending_hello[client] = now
        elif name in ("param_get", "param_set"):
            self._pending_params.setdefault(msg.id, {})[client] = now
        elif name == "param_list":
            self._listers[client] = now
            self._listing_since = now
        seq = self._tx_seq
        self._tx_seq = (seq + 1) & 0xFF
        self._sent[seq] = (client, frame.seq, msg.ID)
        if name in ACKED:
            self._acks_due[seq] = (client, now)
        if self._write_robot(P.encode(msg, seq)):
            self.stats.forwarded += 1
        else:
            self.stats.link_down_drops += 1

    # --- robot ---------------------------------------------------------------------------
    def from_robot(self, data: bytes) -> None:
        now = time.monotonic()
        values: list[Any] = []
        with self.lock:
            for frame in self._decoder.feed(data):
                self.stats.robot_frames += 1
                if self._last_robot_seq is not None:
                    gap = (frame.seq - self._last_robot_seq - 1) & 0xFF
                    if gap:
                        self.stats.robot_gaps += gap
                        for c in self.clients:       # everyone may have missed it
                            c.tx_seq = (c.tx_seq + gap) & 0xFF
                self._last_robot_seq = frame.seq
                self._route(frame, now)
                if frame.name == "param_value":
                    values.append(frame.msg)
            self.pump(now)
        if self._on_param_value is not None:
            for v in values:
                self._on_param_value(v)

    def robot_reset(self, up: bool) -> None:
        """The serial link went down (``up=False``) or came back: a new board session."""
        with self.lock:
            self.link_up = up
            self._decoder = P.Decoder()
            self._last_robot_seq = None
            self._sent.clear()
            self._acks_due.clear()
            self._listing_since = None

    def broadcast_log(self, level: str, text: str) -> None:
        """A log frame from the server itself (link lost / back), to every client."""
        with self.lock:
            for c in self.clients:
                self._notify(c, level, text)

    def _notify(self, client: Client, level: str, text: str) -> None:
        value = next(v.value for v in P.SPEC.enums["log_level"].values if v.name == level)
        msg = P.LogMsg(level=value, text=text[:48])
        self._deliver(client, msg.ID, msg.pack())

    def _route(self, frame: P.Frame, now: float) -> None:
        msg = frame.msg
        name = frame.name
        if msg.ID in _ACK_IDS:
            self._acks_due.pop(msg.seq, None)
            req = self._sent.get(msg.seq)
            if req is not None and req[2] == _PARAM_LIST_ID and req[2] == msg.msg_id:
                self._listing_since = None          # refused: no listing runs
            if req is None or req[2] != msg.msg_id or req[0] not in self.clients:
                self.stats.unrouted += 1
                return
            client, client_seq, _ = req
            fields = P.to_dict(msg)
            fields["seq"] = client_seq
            reply = type(msg)(**fields)
            self._deliver(client, reply.ID, reply.pack())
            return
        if name == "param_value":
            if self._listing_since is not None:   # the firmware lists start..count-1
                self._listing_since = None if msg.id >= msg.count - 1 else now
            waiting = self._pending_params.pop(msg.id, {})
            for c, t in list(self._listers.items()):
                if now - t < _PENDING_S:
                    waiting[c] = t
                    self._listers[c] = now      # still listing: keep it a while more
                else:
                    del self._listers[c]
            targets = [c for c, t in waiting.items() if now - t < _PENDING_S]
        elif name == "hello_reply":
            targets = [c for c, t in self._pending_hello.items() if now - t < _PENDING_S]
            self._pending_hello.clear()
        else:
            targets = list(self.clients)
        if not targets:
            if name in ("param_value", "hello_reply"):
                self.stats.unrouted += 1
            return
        payload = msg.pack()
        for c in targets:
            if c in self.clients:
                self._deliver(c, msg.ID, payload)

    def _deliver(self, client: Client, msg_id: int, payload: bytes) -> None:
        client.enqueue(P.encode_payload(msg_id, client.tx_seq, payload))
        client.tx_seq = (client.tx_seq + 1) & 0xFF
