"""The lockstep host: one scenario driven into an in-process world (the C firmware + plant
through hil/world.py, no ptys) at fixed robot times, the way `balbot track` / `teleop`
would send it, and what came back.

A run is a function of (job) only: the world runs on the simulated clock, the host bytes go
in at fixed robot times (every ``HOST_PERIOD_US``)."""

from __future__ import annotations

import ctypes as C
import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from balbot.codegen.robot import Robot
from balbot.common import protocol as P
from balbot.common.metrics import FALL_DEG
from balbot.common.truth_layout import TRUTH
from balbot.hil.library_cache import nominal_robot as _nominal
from balbot.hil.plant.imu import boot_us
from balbot.hil.run_rows import run_row
from balbot.hil.world import World, parse_fault

__all__ = ["Scenario", "Job", "StreamHost", "LockstepHost", "drive_scenario", "SCENARIO_KINDS",
           "HOST_PERIOD_US", "RECORD_US"]

HOST_PERIOD_US = 20_000          # the host exchanges bytes every 20 ms of robot time (50 Hz)
SETTLE_US = 500_000              # balance in place before the scenario starts
RECORD_US = 5_000                # truth sampled every 5 ms (one control period)
DRAIN_EVERY = 25                 # host periods between reads of the truth records (0.5 s)
POINT_RATE_HZ, LOOKAHEAD_S, LEAD_S = 50.0, 0.15, 0.1   # as `balbot track` streams points
#: track: motion generator (eq. 40-45) on a reference; *_step: the paper's first two
#: simulations, a step of the yaw-rate / speed setpoint in mode teleop.
SCENARIO_KINDS = ("track", "yaw_step", "speed_step")
_PITCH = TRUTH.index("pitch")


@dataclass(frozen=True)
class Scenario:
    """What the robot is asked to do. ``trajectory``: line|circle|figure8 or a CSV file
    (kind track); ``speed`` (m/s) and ``rate`` (rad/s) replace robot.toml's
    trajectory_speed / trajectory_rate for the built-in shapes; for the step kinds
    ``step`` is the setpoint after ``step_at`` s (m/s or rad/s)."""

    name: str
    trajectory: str = "circle"
    kind: str = "track"
    duration: float = 30.0
    speed: float | None = None
    rate: float | None = None
    step: float = 0.0
    step_at: float = 1.0
    faults: tuple[str, ...] = ()


@dataclass(frozen=True)
class Job:
    scenario: Scenario
    plant: dict[str, float] = field(default_factory=dict)
    seed: int = 0
    controller: str = "smc"
    params: dict[str, float] = field(default_factory=dict)   # live (tunable) parameters
    robot: int = 0                                           # index in the sweep
    series: bool = False                                     # also return the time series



@functools.lru_cache(maxsize=32)
def _trajectory(name: str, speed: float | None, rate: float | None, duration: float) -> Any:
    from balbot.hil.trajectories import make

    over = {k: v for k, v in (("trajectory_speed", speed), ("trajectory_rate", rate))
            if v is not None}
    return make(name, _nominal().with_overrides(over), duration=duration)


def _drain_records(world: World, view: np.ndarray, out: list[np.ndarray]) -> None:
    """Append the records the world has (``view``: numpy over world._rec_buf)."""
    buf = world._rec_buf
    while True:
        n = int(world.lib.emu_records(buf, len(buf)))
        if n:
            out.append(view[:n].copy())
        if n < len(buf):
            return


class LockstepHost:
    """The host side of the USB link, in lockstep: frames in, the robot's bytes kept as they
    came. ``marks[i]`` is how many bytes had arrived after exchange ``i`` (at robot time
    ``times[i]``; the world's clock then ``nows[i]``), so each frame belongs to the exchange
    that completed it. The bytes are decoded at once (protocol.decode_batch): decoding them
    frame by frame into objects cost more than the C world. A run makes ~1,500 exchanges:
    ``exchanges`` makes many in one call into the library (emu_host_exchanges)."""

    def __init__(self, world: World) -> None:
        world.boot()
        lib = world.lib
        self._run, self._rx, self._tx = lib.emu_run_until, lib.emu_host_rx, lib.emu_host_tx
        self._many = lib.emu_host_exchanges
        self._many.restype = C.c_size_t
        self._many.argtypes = [C.c_size_t, C.c_void_p, C.c_char_p, C.c_void_p, C.c_void_p,
                               C.c_size_t, C.c_void_p, C.c_void_p]
        self._buf = world._rx_buf
        self._usb = world.config.usb_bytes_per_ms
        self.seq = 0
        self.data = bytearray()
        self.marks: list[int] = []
        self.times: list[int] = []
        self.nows: list[int] = []

    def send(self, msg: Any) -> None:
        self.send_bytes(P.encode(msg, self.seq))
        self.seq = (self.seq + 1) & 0xFF

    def send_bytes(self, data: bytes) -> None:
        """Frames already encoded (with the sequence numbers ``seq`` on: see ``take_seq``)."""
        if data:
            self._rx(data, len(data))

    def take_seq(self, n: int) -> np.ndarray:
        """Sequence numbers for the next ``n`` frames, in the order they will be sent."""
        seqs = (self.seq + np.arange(n)) & 0xFF
        self.seq = (self.seq + n) & 0xFF
        return seqs

    def step_to(self, t_us: int) -> None:
        self.nows.append(self._run(t_us))
        n = self._tx(self._buf, len(self._buf))
        if n:
            self.data += C.string_at(self._buf, n)
        self.marks.append(len(self.data))
        self.times.append(t_us)

    def exchanges(self, times: np.ndarray, blob: bytes, offsets: np.ndarray) -> None:
        """``step_to(times[i])`` after sending ``blob[offsets[i]:offsets[i + 1]]``, for
        every i, in one call (``times`` uint64, ``offsets`` uint32, contiguous)."""
        n = len(times)
        # room for everything the link can carry in that robot time, plus a full wire
        room = self._usb * (int(times[-1]) - (self.times[-1] if self.times else 0)) // 1000
        tx = np.empty(room + len(self._buf), dtype=np.uint8)
        marks = np.empty(n, dtype=np.uint32)
        nows = np.empty(n, dtype=np.uint64)
        used = self._many(n, times.ctypes.data, blob, offsets.ctypes.data, tx.ctypes.data,
                          len(tx), marks.ctypes.data, nows.ctypes.data)
        self.marks.extend((marks.astype(np.int64) + len(self.data)).tolist())
        self.data += tx[:used].tobytes()
        self.nows.extend(nows.tolist())
        self.times.extend(times.tolist())

    def last_telemetry(self) -> Any:
        """The newest telemetry frame so far (what the streaming decoder returned last):
        complete frames scanned from the end, so only the last few are decoded."""
        end = self.data.rfind(b"\0")
        while end > 0:
            start = self.data.rfind(b"\0", 0, end) + 1
            chunk = bytes(self.data[start:end])
            if 0 < len(chunk) <= P.MAX_FRAME - 1:     # longer: refused as oversized
                try:
                    msg = P.decode_raw(P.cobs_decode(chunk)).msg
                except P.FrameError:
                    msg = None
                if isinstance(msg, P.TelemetryMsg):
                    return msg
            end = start - 1
        raise RuntimeError("no telemetry from the robot before the scenario started")

    def telemetry(self) -> tuple[np.ndarray, np.ndarray]:
        """Every telemetry frame so far (a record array in the spec's layout) and the
        exchange that completed each."""
        b = P.decode_batch(bytes(self.data))
        tel = b.records.get(P.TelemetryMsg.NAME, np.zeros(0, P.record_dtype(P.TelemetryMsg.ID)))
        ends = b.ends[b.order[:, 0] == P.TelemetryMsg.ID]
        return tel, np.searchsorted(np.asarray(self.marks), ends, side="right")


class StreamHost:
    """The host side as a streaming host sees it, period by period: ``step_to`` returns the
    telemetry that arrived (decoded as it comes), ``tel`` keeps it all. For the paths that
    react to each frame (the calibration's fall check, tests); the scenarios use LockstepHost's
    batched exchanges."""

    def __init__(self, world: World) -> None:
        self.host = LockstepHost(world)
        self.dec = P.Decoder()
        self.tel: list[Any] = []
        self._seen = 0

    def send(self, msg: Any) -> None:
        self.host.send(msg)

    def step_to(self, t_us: int) -> list[Any]:
        self.host.step_to(t_us)
        data = bytes(self.host.data[self._seen:])
        self._seen = len(self.host.data)
        new = [f.msg for f in self.dec.feed(data) if isinstance(f.msg, P.TelemetryMsg)]
        self.tel.extend(new)
        return new


@functools.lru_cache(maxsize=32)
def _track_plan(name: str, speed: float | None, rate: float | None, duration: float,
                n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points `balbot track`'s Pacer streams for this scenario, relative to the start of
    streaming (robot ms 0; trajectory time 0 at LEAD_S): the host period each goes out in
    (0: before mode track; then 1..n), its t_ms, and the trajectory there (x, y, theta, v,
    w; from the origin heading +x). The Pacer is shift invariant, so this is the same for
    every run; a run moves it to its start pose (common.pacing.from_pose)."""
    from balbot.common.pacing import Pacer

    traj = _trajectory(name, speed, rate, duration + 2.0)
    lead_ms = round(1000 * LEAD_S)
    pacer = Pacer(lambda tau: (tau, 0.0, 0.0, 0.0, 0.0), lead_ms, duration, POINT_RATE_HZ,
                  LOOKAHEAD_S)
    period, t_ms, taus = [], [], []

    def take(j: int, pts: list[Any]) -> None:
        for pt in pts:
            period.append(j)
            t_ms.append(pt[0])
            taus.append(pt[1])

    take(0, pacer.due(0))
    for j in range(1, n + 1):
        take(j, pacer.due(j * HOST_PERIOD_US // 1000))
    at = np.array([traj.at(tau) for tau in taus], dtype=float).reshape(-1, 5)
    return np.array(period, dtype=np.int64), np.array(t_ms, dtype=np.int64), at


def _by_period(n: int, parts: list[tuple[np.ndarray, list[bytes]]]) -> list[bytes]:
    """The bytes each host period 1..n sends (index = period), from frames tagged with
    their period; within a period the parts' order, then each part's own."""
    per = np.concatenate([p for p, _ in parts])
    frames = [f for _, fs in parts for f in fs]
    rank = np.concatenate([np.full(len(p), i) for i, (p, _) in enumerate(parts)])
    o = np.lexsort((np.arange(len(per)), rank, per))
    cut = np.searchsorted(per[o], np.arange(n + 2))
    sorted_frames = [frames[i] for i in o.tolist()]
    return [b"".join(sorted_frames[cut[j]:cut[j + 1]]) for j in range(n + 1)]


def drive_scenario(world: World, nominal: Robot, job: Job) -> dict[str, Any]:
    sc = job.scenario
    faults = [parse_fault(f, nominal) for f in sc.faults]
    ids = {p.name: i for i, p in enumerate(nominal.tunables())}
    host = LockstepHost(world)
    recs: list[np.ndarray] = []
    view = np.ctypeslib.as_array(world._rec_buf)
    ctrl = int(P.Controller[job.controller.upper()])  # smc, lqr, fbfn
    # the firmware runs once cIMU::begin() has calibrated (boot_us); parameters then, and
    # arming once the attitude estimate has settled (att_settle_s)
    boot = boot_us(nominal)
    host.step_to(boot + 10_000)
    for name, value in sorted(job.params.items()):
        host.send(P.ParamSetMsg(id=ids[name], value=float(value)))
    t = boot + 10_000 + int(1e6 * nominal["att_settle_s"]) + 50_000
    host.step_to(t)
    host.send(P.ModeMsg(mode=P.Mode.BALANCE, controller=ctrl))
    settle_end = t + SETTLE_US
    while t < settle_end:
        t += HOST_PERIOD_US
        host.step_to(t)
        host.send(P.HeartbeatMsg(host_time_ms=t // 1000))
    start_us = t
    for f in faults:            # fault times are from the start of the scenario
        world.fault(f.__class__(f.kind, f.t_us + start_us, f.a, f.b,
                                None if f.undo is None else
                                (f.undo[0] + start_us, f.undo[1], f.undo[2])))
    _drain_records(world, view, recs)
    recs.clear()
    end_us = start_us + int(round(sc.duration * 1e6))
    # Every message of the scenario is known from here (the points from the start pose, the
    # setpoints from the time): encoded at once, sent period by period as before.
    n = -(-(end_us - t) // HOST_PERIOD_US)
    if sc.kind == "track":
        last = host.last_telemetry()
        t0_ms = t // 1000 + round(1000 * LEAD_S)
        end_us = t0_ms * 1000 + int(round(sc.duration * 1e6))
        n = -(-(end_us - t) // HOST_PERIOD_US)
        per, t_ms, at = _track_plan(sc.trajectory, sc.speed, sc.rate, sc.duration, n)
        # common.pacing.from_pose, on all points at once (the same operations in the same order)
        x0, y0, th0 = float(last.x), float(last.y), float(last.theta)
        c, s = math.cos(th0), math.sin(th0)
        xr, yr = at[:, 0], at[:, 1]
        cols = {"t_ms": t // 1000 + t_ms, "x": x0 + c * xr - s * yr, "y": y0 + s * xr + c * yr,
                "theta": th0 + at[:, 2], "v": at[:, 3], "w": at[:, 4]}
        first = int(np.count_nonzero(per == 0))
        head = P.encode_many(P.TrajPointMsg, {k: v[:first] for k, v in cols.items()},
                             host.take_seq(first))
        host.send_bytes(b"".join(head))
        host.send(P.ModeMsg(mode=P.Mode.TRACK, controller=ctrl))
        periods = np.arange(1, n + 1)
        hb = periods[((t + periods * HOST_PERIOD_US) // 1000) % 100 == 0]
        # seq numbers in send order: each period's points, then its heartbeat
        order = np.lexsort((np.arange(len(per) - first + len(hb)),
                            np.r_[np.zeros(len(per) - first), np.ones(len(hb))],
                            np.r_[per[first:], hb]))
        seqs = np.empty(len(order), dtype=np.int64)
        seqs[order] = host.take_seq(len(order))
        pts = P.encode_many(P.TrajPointMsg, {k: v[first:] for k, v in cols.items()},
                            seqs[:len(per) - first])
        beats = P.encode_many(P.HeartbeatMsg,
                              {"host_time_ms": (t + hb * HOST_PERIOD_US) // 1000},
                              seqs[len(per) - first:])
        frames = _by_period(n, [(per[first:], pts), (hb, beats)])
        ref = (cols["t_ms"], cols["v"], cols["w"])       # what the robot was sent
    else:
        ref = None
        host.send(P.ModeMsg(mode=P.Mode.TELEOP, controller=ctrl))
        periods = np.arange(1, n + 1)
        tau = periods * HOST_PERIOD_US * 1e-6
        value = np.where(tau >= sc.step_at, sc.step, 0.0)
        zero = np.zeros(n)
        v, w = (value, zero) if sc.kind == "speed_step" else (zero, value)
        frames = _by_period(n, [(periods, P.encode_many(
            P.SetpointMsg, {"v": v, "w": w, "knee_height": zero}, host.take_seq(n)))])
    fell_at = None
    fall_rad = np.radians(FALL_DEG)
    first_exchange = len(host.marks)
    # period k: the frames of period k - 1 go out, the world runs to t + k periods
    blob = b"".join(frames)
    offsets = np.cumsum([0] + [len(f) for f in frames], dtype=np.uint32)
    times = t + HOST_PERIOD_US * np.arange(1, n + 1, dtype=np.uint64)
    k = 0
    while t < end_us:
        m = min(DRAIN_EVERY - k % DRAIN_EVERY, n - k)    # to the next truth check
        host.exchanges(times[k:k + m], blob, offsets[k:k + m + 1])
        t += m * HOST_PERIOD_US
        k += m
        if k % DRAIN_EVERY == 0:
            _drain_records(world, view, recs)
            if np.abs(recs[-1]["truth"][:, _PITCH]).max() > fall_rad if recs else False:
                fell_at = t
                break       # on the ground: nothing more to learn
    _drain_records(world, view, recs)
    rec = np.concatenate(recs) if recs else view[:0].copy()
    tel, got = host.telemetry()
    # The telemetry's verdict, per period as it arrived: a frame saying TILT or pitch past
    # FALL_DEG ends the run in the period it came (before a later truth check would have).
    # The world is deterministic, so what came after is cut off: the same row as stopping.
    down = np.flatnonzero((got >= first_exchange) & (
        ((tel["faults"] & int(P.Fault.TILT)) != 0) | (np.abs(tel["pitch"].astype(float))
                                                      > fall_rad)))
    if len(down) and (fell_at is None or host.times[got[down[0]]] < fell_at):
        e = int(got[down[0]])
        t = fell_at = host.times[e]
        tel, rec = tel[got <= e], rec[rec["t_us"] <= host.nows[e]]
    return run_row(nominal, job, tel, rec, start_us, t, fell_at, ref, RECORD_US)
