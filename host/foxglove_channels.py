"""The one definition of the channels a balbot run is published and recorded on: live in
Foxglove (`balbot serve --foxglove`), in MCAP files (`--record FILE.mcap` on serve,
telemetry, track, teleop and sim), so a sim run and a robot run open side by side with the
same layout.

    pub = Publisher(foxglove.Context())          # channels created in that context
    foxglove.open_mcap("run.mcap", context=ctx)  # and/or foxglove.start_server(context=ctx)
    pub.publish(stamped, log_time_ns=...)        # one telemetry frame (see Stamper)

Topics (JSON-schema channels, field names carry their unit; SI as on the wire for the raw
frame, degrees for angles shown to people):

    /balbot/telemetry   every field of the telemetry message (codegen/protocol.toml), mode and
                        faults as names, the unwrapped sequence number, robot and wall time
    /balbot/attitude    pitch, roll and rates
    /balbot/wheels      wheel goals (rev/min), speed and its reference, control outputs
    /balbot/knees       knee angles
    /balbot/tracking    eq. 37 tracking errors and the reference
    /balbot/status      mode, faults (names), loop time, link counters, battery
    /tf                 foxglove.FrameTransform world -> base_link (odometry pose + tilt,
                        origin on the wheel axle)
    /balbot/body        foxglove.SceneUpdate: wheels and body in base_link (robot.toml sizes)
    /balbot/path, /balbot/reference_path
                        foxglove.PosesInFrame in frame world (robot trail, reference)
    /balbot/truth       (sim and emulator truth only) the plant's true state, and
                        world -> truth on /tf

Field layouts come from the protocol spec (names, units, enums); only the selection of
fields per typed channel and the display units are written here.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Iterable
from typing import Any

from balbot.common import protocol as P
from balbot.common.truth_layout import TRUTH_UNITS

__all__ = ["TOPICS", "JSON_TOPICS", "TRUTH_UNITS", "Stamper", "Publisher", "json_schema",
           "messages", "robot_time_us", "convert", "field_key"]

_TEL = next(m for m in P.SPEC.messages if m.name == "telemetry")
_FIELDS = {f.name: f for f in _TEL.fields}
_U32 = 1 << 32


# topic -> (schema title, description, [(source field, display unit)])
_TYPED: dict[str, tuple[str, str, list[tuple[str, str]]]] = {
    "/balbot/attitude": ("balbot.Attitude", "body attitude (IMU, eq. 1-9 states)",
                         [("pitch", "deg"), ("roll", "deg"), ("pitch_rate", "deg/s"),
                          ("yaw_rate", "deg/s")]),
    "/balbot/wheels": ("balbot.Wheels", "wheel goals and speed control (eq. 10-15, 28-33)",
                       [("wheel_goal_l", "rev/min"), ("wheel_goal_r", "rev/min"),
                        ("v", "m/s"), ("v_ref", "m/s"), ("w_ref", "deg/s"), ("c_theta", ""),
                        ("c_y", "")]),
    "/balbot/knees": ("balbot.Knees", "knee angle commands (knee levelling)",
                      [("knee_l", "deg"), ("knee_r", "deg")]),
    "/balbot/tracking": ("balbot.Tracking", "tracking errors (eq. 37) and the reference",
                         [("e1", "m"), ("e2", "m"), ("e3", "deg"), ("x_ref", "m"),
                          ("y_ref", "m"), ("theta_ref", "deg"), ("x", "m"), ("y", "m"),
                          ("theta", "deg")]),
    "/balbot/status": ("balbot.Status", "mode, faults and the robot's own counters",
                       [("loop_time_us", "us"), ("overruns", ""), ("rx_dropped", ""),
                        ("crc_errors", ""), ("tx_skipped", ""), ("battery_mv", "V"),
                        ("setpoint_age_ms", "ms")]),
}
JSON_TOPICS: tuple[str, ...] = ("/balbot/telemetry", *_TYPED, "/balbot/truth")
TOPICS: tuple[str, ...] = (*JSON_TOPICS, "/tf", "/balbot/body", "/balbot/path",
                           "/balbot/reference_path")

# (from unit, to unit) -> factor
_FACTORS = {("rad", "deg"): 180.0 / math.pi, ("rad/s", "deg/s"): 180.0 / math.pi,
            ("mV", "V"): 1e-3}


def convert(value: float, from_unit: str, to_unit: str) -> float:
    """``value`` in ``from_unit`` as ``to_unit``. A unit of the form "<scale> <unit>" (the
    Dynamixel velocity "0.229 rev/min") is that many <unit>."""
    if from_unit == to_unit or not to_unit:
        return value
    head, _, rest = from_unit.partition(" ")
    if rest == to_unit:
        return value * float(head)
    return value * _FACTORS[(from_unit, to_unit)]


#: Name endings that already say a unit (the wire names ``battery_mv``, ``loop_time_us``):
#: replaced by the display unit, never followed by it (``battery_V``, not ``battery_mv_V``).
_UNIT_TAILS = frozenset({"us", "ms", "s", "mv", "v", "m", "deg", "rad", "rpm"})


def field_key(name: str, unit: str) -> str:
    """The JSON key of a field shown in ``unit``: ``pitch_deg``, ``pitch_rate_deg_s``,
    ``wheel_goal_l_rpm``; a name that ends in a unit has it replaced: ``battery_mv`` in V
    is ``battery_V``, ``loop_time_us`` in us stays ``loop_time_us``."""
    if not unit:
        return name
    base, _, tail = name.rpartition("_")
    if base and tail.lower() in _UNIT_TAILS:
        name = base
    return f"{name}_{unit.replace('rev/min', 'rpm').replace('/', '_')}"


def robot_time_us(t_us: int, t_ms: int) -> int:
    """Robot time since boot in us from the two telemetry clocks: ``t_ms`` (wraps after 49.7
    days) gives the ms, ``t_us`` (wraps after 71.6 min) the us within it. Clocks that
    disagree (a source that fills only ``t_us``) give ``t_us``."""
    base = int(t_ms) * 1000
    within = (int(t_us) - base) % _U32       # 0..999 when both clocks agree
    return base + within if within < 1000 else int(t_us)


class Stamper:
    """Adds to each telemetry dict what a recording needs besides the wire fields:
    ``seq_unwrapped`` (the u8 sequence counted on), ``t`` (robot time since boot, s),
    ``unix_time`` (wall clock of reception, s since 1970: the link's monotonic receive time
    moved by one offset taken at start, so the stamps keep the receive order)."""

    def __init__(self) -> None:
        self._seq: int | None = None
        self._offset = time.time() - time.monotonic()
        self._ms_wraps = 0
        self._last_ms: int | None = None

    def stamp(self, tel: dict[str, Any]) -> dict[str, Any]:
        out = dict(tel)
        if "seq" in tel:
            s = int(tel["seq"])
            self._seq = s if self._seq is None else self._seq + ((s - self._seq) & 0xFF or 256)
            out["seq_unwrapped"] = self._seq
        if "t_ms" in tel and "t_us" in tel:
            t_ms = int(tel["t_ms"])
            if self._last_ms is not None and t_ms < self._last_ms - _U32 // 2:
                self._ms_wraps += 1
            self._last_ms = t_ms
            out["t"] = (robot_time_us(tel["t_us"], t_ms) + self._ms_wraps * _U32 * 1000) / 1e6
        host = tel.get("host_time")
        out["unix_time"] = (host + self._offset) if host is not None else time.time()
        return out


def _type(name: str) -> str:
    f = _FIELDS[name]
    return "number" if f.type.is_float else "integer"


def _enum_names(enum: str) -> list[str]:
    return [v.name for v in P.SPEC.enums[enum].values]


def json_schema(topic: str) -> dict[str, Any]:
    """The JSON schema of one JSON topic (Foxglove shows the descriptions and units)."""
    props: dict[str, Any] = {"t": {"type": "number", "description": "robot time since boot, s"}}
    if topic == "/balbot/telemetry":
        title, doc = "balbot.Telemetry", _TEL.doc
        for f in _TEL.fields:
            desc = ", ".join(x for x in (f.unit, f.doc) if x)
            if f.name == "mode":
                props["mode"] = {"type": "string", "enum": _enum_names("mode"),
                                 "description": "operating mode"}
            elif f.name == "faults":
                props["faults"] = {"type": "array", "items": {"type": "string"},
                                   "description": "active fault bits by name: "
                                   + ", ".join(_enum_names("fault"))}
                props["faults_bits"] = {"type": "integer", "description": "the fault mask"}
            else:
                props[f.name] = {"type": _type(f.name), "description": desc}
        props["seq"] = {"type": "integer", "description": "sequence number, unwrapped"}
        props["lost_before"] = {"type": "integer",
                                "description": "frames missing by sequence number before it"}
        props["unix_time"] = {"type": "number", "description": "wall clock of reception, s"}
    elif topic == "/balbot/truth":
        title, doc = "balbot.Truth", "the simulated plant's true state (not seen by the robot)"
        for name, unit in TRUTH_UNITS.items():
            shown = {"rad": "deg", "rad/s": "deg/s"}.get(unit, unit)
            props[field_key(name, shown)] = {"type": "number", "description": shown}
    else:
        title, doc, fields = _TYPED[topic]
        for name, unit in fields:
            props[field_key(name, unit)] = {"type": "number" if unit else _type(name),
                                            "description": unit or _FIELDS[name].doc}
        if topic == "/balbot/status":
            props["mode"] = {"type": "string", "enum": _enum_names("mode")}
            props["faults"] = {"type": "array", "items": {"type": "string"}}
            props["lost_before"] = {"type": "integer"}
    return {"title": title, "description": doc, "type": "object", "properties": props}


def messages(tel: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The JSON messages of one stamped telemetry frame, by topic. Fields the source does
    not have (a simulation has no link counters) are left out."""
    t = float(tel.get("t", 0.0))
    raw: dict[str, Any] = {"t": t}
    for f in _TEL.fields:
        if f.name not in tel:
            continue
        v = tel[f.name]
        if f.name == "mode":
            raw["mode"] = v if isinstance(v, str) else P.enum_name("mode", int(v))
        elif f.name == "faults":
            bits = int(v)
            raw["faults"], raw["faults_bits"] = P.fault_names(bits), bits
        else:
            raw[f.name] = float(v) if f.type.is_float else int(v)
    for key, name in (("seq", "seq_unwrapped"), ("lost_before", "lost_before"),
                      ("unix_time", "unix_time")):
        if name in tel:
            raw[key] = tel[name]
    out = {"/balbot/telemetry": raw}
    for topic, (_, _, fields) in _TYPED.items():
        msg: dict[str, Any] = {"t": t}
        for name, unit in fields:
            if name in tel:
                msg[field_key(name, unit)] = convert(float(tel[name]),
                                                     _FIELDS[name].unit, unit)
        if topic == "/balbot/status":
            for key in ("mode", "faults", "lost_before"):
                if key in raw:
                    msg[key] = raw[key]
        out[topic] = msg
    truth = tel.get("truth")
    if truth is not None:
        msg = {"t": t}
        for name, unit in TRUTH_UNITS.items():
            shown = {"rad": "deg", "rad/s": "deg/s"}.get(unit, unit)
            msg[field_key(name, shown)] = convert(float(truth[name]), unit, shown)
        out["/balbot/truth"] = msg
    return out


def _quaternion(yaw: float, pitch: float, roll: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation Rz(yaw) Ry(pitch) Rx(roll) (body z up, x forward)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


class Publisher:
    """Creates every channel in a foxglove Context and logs stamped frames on them.
    ``truth``: also the truth channel (simulation, emulator). The paths are sampled every
    ``path_every`` frames (the newest ``path_points`` kept) and published every
    ``path_publish_every`` frames and on :meth:`flush`."""

    def __init__(self, context: Any, *, truth: bool = False, path_every: int = 5,
                 path_points: int = 2000, path_publish_every: int = 25) -> None:
        import foxglove
        from balbot.codegen.robot import load
        from foxglove.channels import FrameTransformChannel, PosesInFrameChannel, SceneUpdateChannel

        self._json = {topic: foxglove.Channel(topic, schema=json_schema(topic), context=context)
                      for topic in JSON_TOPICS if truth or topic != "/balbot/truth"}
        self._tf = FrameTransformChannel("/tf", context=context)
        self._body = SceneUpdateChannel("/balbot/body", context=context)
        robot = load()
        self._size = (float(robot["wheel_radius"]), float(robot["half_track"]),
                      float(robot["com_height"]))
        self._path = PosesInFrameChannel("/balbot/path", context=context)
        self._ref = PosesInFrameChannel("/balbot/reference_path", context=context)
        self._trail: deque[tuple[float, float, float]] = deque(maxlen=path_points)
        self._ref_trail: deque[tuple[float, float, float]] = deque(maxlen=path_points)
        self._every, self._publish_every = path_every, path_publish_every
        self._n = 0
        self._last_ns = 0
        self.published = 0

    def publish(self, tel: dict[str, Any], log_time_ns: int) -> None:
        from foxglove.messages import FrameTransform, Quaternion, Timestamp, Vector3

        for topic, msg in messages(tel).items():
            ch = self._json.get(topic)
            if ch is not None:
                ch.log(msg, log_time=log_time_ns)
        stamp = Timestamp.from_epoch_secs(log_time_ns / 1e9)
        poses = [("base_link", tel.get("x"), tel.get("y"), tel.get("theta"), tel.get("pitch"),
                  tel.get("roll"))]
        truth = tel.get("truth")
        if truth is not None:
            poses.append(("truth", truth["x"], truth["y"], truth["yaw"], truth["pitch"],
                          truth["roll"]))
        for child, x, y, yaw, pitch, roll in poses:
            if x is None or y is None or yaw is None:
                continue
            qx, qy, qz, qw = _quaternion(float(yaw), float(pitch or 0.0), float(roll or 0.0))
            self._tf.log(FrameTransform(timestamp=stamp, parent_frame_id="world",
                                        child_frame_id=child,
                                        translation=Vector3(x=float(x), y=float(y),
                                                            z=self._size[0]),
                                        rotation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
                         log_time=log_time_ns)
        if self._n % self._every == 0:
            if "x" in tel:
                self._trail.append((float(tel["x"]), float(tel["y"]), float(tel["theta"])))
            if "x_ref" in tel:
                self._ref_trail.append((float(tel["x_ref"]), float(tel["y_ref"]),
                                        float(tel["theta_ref"])))
        self._n += 1
        self._last_ns = log_time_ns
        self.published += 1
        if self._n % self._publish_every == 0:
            self.flush()

    def flush(self) -> None:
        """Publish the paths as they are now (a recording ends with the whole path)."""
        from foxglove.messages import PosesInFrame, Timestamp

        stamp = Timestamp.from_epoch_secs(self._last_ns / 1e9)
        self._body.log(_body(stamp, *self._size), log_time=self._last_ns)
        for ch, trail in ((self._path, self._trail), (self._ref, self._ref_trail)):
            if trail:
                ch.log(PosesInFrame(timestamp=stamp, frame_id="world",
                                    poses=list(_poses(trail))), log_time=self._last_ns)


def _poses(trail: Iterable[tuple[float, float, float]]) -> Iterable[Any]:
    from foxglove.messages import Pose, Quaternion, Vector3

    for x, y, th in trail:
        qx, qy, qz, qw = _quaternion(th, 0.0, 0.0)
        yield Pose(position=Vector3(x=x, y=y, z=0.0),
                   orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def _body(stamp: Any, radius: float, half_track: float, com_height: float) -> Any:
    """Two wheels (cylinders on the axle, axis along y) and the body (a box up to twice the
    CoM height) in base_link, locked to that frame: the 3D panel shows the robot tilting."""
    from foxglove.messages import (
        Color,
        CubePrimitive,
        CylinderPrimitive,
        Pose,
        Quaternion,
        SceneEntity,
        SceneUpdate,
        Vector3,
    )

    s = math.sqrt(0.5)
    wheels = [CylinderPrimitive(pose=Pose(position=Vector3(x=0.0, y=side * half_track, z=0.0),
                                          orientation=Quaternion(x=s, y=0.0, z=0.0, w=s)),
                                size=Vector3(x=2 * radius, y=2 * radius, z=0.03),
                                bottom_scale=1.0, top_scale=1.0,
                                color=Color(r=0.2, g=0.2, b=0.2, a=1.0))
              for side in (1.0, -1.0)]
    body = CubePrimitive(pose=Pose(position=Vector3(x=0.0, y=0.0, z=com_height),
                                   orientation=Quaternion(w=1.0)),
                         size=Vector3(x=0.08, y=1.6 * half_track, z=2 * com_height),
                         color=Color(r=0.1, g=0.4, b=0.8, a=0.8))
    return SceneUpdate(entities=[SceneEntity(timestamp=stamp, frame_id="base_link", id="body",
                                             frame_locked=True, cubes=[body],
                                             cylinders=wheels)])
