"""`balbot bringup`: a guided check of a newly built robot on a stand (wheels off the floor),
finding what was put together otherwise than robot.toml says, and fixing what can be fixed.

    report = bringup(robot_link, hands, dxl_port="/dev/ttyUSB0", yes=True, log=print)
    report.ok, report.found, report.changed, report.unfixable

Steps (each says what it does and what the person must do; ``hands`` does it):
1. the bus (with a Dynamixel port): every servo's ID, model, firmware, baud, Operating Mode;
   a missing or foreign servo is named, a wrong baud or mode fixed with consent
   (host/dxl.py, the `balbot dxl` code);
2. each wheel turned slowly forward by hand: which odometry wheel moved and which way
   (``classify_wheel``): a reversed wheel flips its live ``wheel_dir_*``, swapped IDs are
   swapped back on the bus (consent);
3. the knees held at their nominal angle: the present position against the zero
   (``knee_offset``) -> ``knee_zero_ofs_*``;
4. the IMU: upright, tilted forward (and to the left) with the IMU library's own filter
   read in the board's axes -> one of the 24 orientations (``orientation_from_tilts``) ->
   ``imu_orientation``;
5. the battery: the board's reading against the servos' Present Input Voltage.
The live parameters changed are committed (`param commit`). Detection is pure functions
of the readings (below), so tests give them hand-made numbers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from balbot.codegen.orientation import NAMES, index_of

__all__ = ["bringup", "Report", "Hands", "classify_wheel", "knee_offset",
           "orientation_from_tilts", "gravity_from_rpy", "WheelResult", "MOVED_M",
           "KNEE_TOL_TICKS", "BATTERY_TOL_V", "XM430_W350", "TILT_MIN"]

#: a wheel turned by hand counts as moved past this much travel (m at the tyre): a quarter
#: turn asked for is 0.16 m on a 0.1 m wheel; the other wheel's encoder noise is ticks
MOVED_M = 0.01
#: a knee zero within this many ticks is left alone (0.35 deg: the hand's and the jig's own
#: accuracy; XM430 position resolution 0.088 deg/tick, e-manual)
KNEE_TOL_TICKS = 4
#: the board's battery reading against the servos' Present Input Voltage (0.1 V LSB):
#: beyond this something sits between them (a connector, a wrong divider)
BATTERY_TOL_V = 0.5
#: a tilt counts from 10 deg (the change of the unit up vector, sin 10 deg): sensor noise and
#: a robot not tilted at all stay far below, so they cannot pass for an orientation
TILT_MIN = math.sin(math.radians(10))
XM430_W350 = 1020  # e-manual Model Number (address 0)
# the Operating Mode each role needs (e-manual, address 11): 1 velocity, 3 position
_ROLE_KEYS = (("wheel_id_left", "left wheel", 1), ("wheel_id_right", "right wheel", 1),
              ("knee_id_left", "left knee", 3), ("knee_id_right", "right knee", 3))


class Hands(Protocol):
    """What the person does (or the emulator's truth socket does for them). Each call
    returns once it is done; ``say`` is shown first."""

    def stand(self) -> None: ...
    def turn_wheel(self, side: str) -> None: ...
    def hold_knees(self) -> None: ...
    def tilt(self, how: str) -> bool: ...   # "upright", "forward", "left"; False: cannot
    def floor(self) -> None: ...


@dataclass
class Report:
    found: list[str] = field(default_factory=list)
    changed: list[str] = field(default_factory=list)
    unfixable: list[str] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)   # live parameters set
    committed: bool = False

    @property
    def ok(self) -> bool:
        return not self.unfixable


# --- detection (pure) ------------------------------------------------------------------
@dataclass(frozen=True)
class WheelResult:
    verdict: str        # "ok", "reversed", "swapped", "still", "both"
    d_left: float
    d_right: float


def wheel_travel(p0: Sequence[float], p1: Sequence[float], half_track: float
                 ) -> tuple[float, float]:
    """Each wheel's travel (m, forward +) between two odometry poses (x, y, theta) of a
    body held still on a stand: the odometry's (eq. 16-21) ds = (dL + dR)/2 along the
    heading and dtheta = (dR - dL)/(2b), solved for dL, dR."""
    th = 0.5 * (p0[2] + p1[2])
    ds = (p1[0] - p0[0]) * math.cos(th) + (p1[1] - p0[1]) * math.sin(th)
    dth = math.atan2(math.sin(p1[2] - p0[2]), math.cos(p1[2] - p0[2]))
    return ds - half_track * dth, ds + half_track * dth


def classify_wheel(side: str, d_left: float, d_right: float,
                   moved_m: float = MOVED_M) -> WheelResult:
    """The ``side`` wheel was turned forward by hand: what the odometry saw. Its own wheel
    forward: ok; backward: mounted the other way (wheel_dir); the other wheel moved: the
    two IDs swapped (the firmware reads the other servo); none: its encoder is not read."""
    own, other = (d_left, d_right) if side == "left" else (d_right, d_left)
    moved_own, moved_other = abs(own) > moved_m, abs(other) > moved_m
    if moved_own and moved_other:
        verdict = "both"
    elif moved_own:
        verdict = "ok" if own > 0 else "reversed"
    elif moved_other:
        verdict = "swapped"
    else:
        verdict = "still"
    return WheelResult(verdict, d_left, d_right)


def knee_offset(knee_rad: float, knee_nominal: float, tick_rad: float, live_ofs: float
                ) -> int:
    """The knee held at its nominal angle reads knee_rad (telemetry, through the live
    offset): the servo's zero minus knee_zero_ticks, in ticks."""
    return int(round((knee_rad - knee_nominal) / tick_rad + live_ofs))


def gravity_from_rpy(roll: float, pitch: float) -> tuple[float, float, float]:
    """The accelerometer's direction at rest (up, unit) in the frame whose roll / pitch
    these are: (-sin p, sin r cos p, cos r cos p) (controllers.py attitude)."""
    return (-math.sin(pitch), math.sin(roll) * math.cos(pitch),
            math.cos(roll) * math.cos(pitch))


def _axis(v: Sequence[float], what: str, least: float = 1e-6) -> tuple[int, int]:
    """The signed board axis nearest v; refused when v is shorter than ``least`` or not
    within 35 deg of one."""
    n = math.sqrt(sum(c * c for c in v))
    if n < least:
        raise ValueError(f"{what}: the reading barely changed (tilt it by about 30 deg and "
                         "hold it there)" if least > 1e-6 else f"{what}: no reading (zero "
                         "vector)")
    j = max(range(3), key=lambda i: abs(v[i]))
    if abs(v[j]) / n < math.cos(math.radians(35)):
        raise ValueError(f"{what}: the reading {tuple(round(c / n, 2) for c in v)} is not "
                         "along one of the board's axes (tilted too little or on a slant?)")
    return j, 1 if v[j] > 0 else -1


def orientation_from_tilts(up: Sequence[float], forward: Sequence[float],
                           left: Sequence[float] | None = None) -> int:
    """The board's orientation from gravity in its own axes (unit 'up' vectors): the body
    upright, tilted forward (nose down: the body's x axis dips, so up gains -x), and
    optionally tilted to the left (the left side dips: up gains -y). Body z is ``up``, body
    x the change of the forward tilt reversed, y = z x x; the left tilt, when given, must
    agree. Returns the ORIENTATIONS index (v_body = R v_board)."""
    zj, zs = _axis(up, "upright")
    d = [forward[i] - up[i] * sum(forward[k] * up[k] for k in range(3)) for i in range(3)]
    xj, xs = _axis([-c for c in d], "tilted forward", TILT_MIN)
    if xj == zj:
        raise ValueError("tilted forward: the reading moved along the up axis only")
    z = [0, 0, 0]
    z[zj] = zs
    x = [0, 0, 0]
    x[xj] = xs
    y = [z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]]
    if left is not None:
        dl = [left[i] - up[i] * sum(left[k] * up[k] for k in range(3)) for i in range(3)]
        yj, ys = _axis([-c for c in dl], "tilted left", TILT_MIN)
        if y[yj] != ys:
            raise ValueError("tilted left: the board's reading disagrees with the forward "
                             "tilt (tilted right, or backward before?)")
    return index_of([x, y, z])


# --- the procedure ---------------------------------------------------------------------
class _Steps:
    def __init__(self, log: Callable[[str], None], total: int) -> None:
        self.log, self.total, self.n = log, total, 0

    def __call__(self, title: str, does: str, you: str) -> None:
        self.n += 1
        self.log(f"[{self.n}/{self.total}] {title}: {does}")
        if you:
            self.log(f"      you: {you}")


def _tel(robot: Any, timeout: float) -> dict[str, Any]:
    from balbot.host.track import drain_telemetry
    return drain_telemetry(robot, timeout)[-1]


def _wait(robot: Any, seconds: float, timeout: float) -> dict[str, Any]:
    """Telemetry after ``seconds`` of robot time (the robot's clock, t_ms)."""
    first = tel = _tel(robot, timeout)
    while (tel["t_ms"] - first["t_ms"]) % (1 << 32) < 1000 * seconds:
        tel = _tel(robot, timeout)
    return tel


def _pose(tel: dict[str, Any]) -> tuple[float, float, float]:
    return tel["x"], tel["y"], tel["theta"]


def bringup(robot: Any, hands: Hands, *, nominal: Any, dxl_port: str | None = None,
            yes: bool = False, ask: Callable[[str], bool] | None = None,
            log: Callable[[str], None] = print, timeout: float = 2.0) -> Report:
    """Run the steps on a connected robot (host.link.Robot, mode idle on return);
    ``nominal`` is robot.toml (codegen.robot.Robot). ``ask`` asks for consent before
    a servo's EEPROM is written (``yes``: granted)."""
    rep = Report()
    step = _Steps(log, 5)

    def consent(question: str) -> bool:
        if yes:
            log(f"      {question} yes (--yes)")
            return True
        return bool(ask and ask(question))

    def set_param(name: str, value: float, why: str) -> None:
        old = robot.param_get(name, timeout=timeout).value
        if old == value:
            return
        robot.param_set(name, value, timeout=timeout)
        rep.params[name] = value
        rep.changed.append(f"{name} {old:g} -> {value:g} ({why})")
        log(f"      set {name} = {value:g} (was {old:g})")

    robot.set_mode("idle", timeout=timeout)
    ids = {key: int(nominal[key]) for key, _, _ in _ROLE_KEYS}

    # 1. the bus ---------------------------------------------------------------------
    step("the servo bus", "scanning every baud for servos: ID, model, firmware, baud, "
         "Operating Mode", "nothing (servos powered, torque off)")
    servos: dict[int, Any] = {}
    if dxl_port is None:
        log("      skipped: no --dxl-port (the Dynamixel bus through a U2D2 or the OpenCR "
            "bridge); wrong IDs and bauds then show as missing servos below")
    else:
        servos = _bus(dxl_port, nominal, ids, rep, consent, log)

    # 2. the wheels ------------------------------------------------------------------
    step("the wheels", "each wheel turned forward by hand; the odometry says which wheel "
         "the firmware saw move, and which way",
         "put the robot on a stand, wheels off the floor")
    hands.stand()
    b = robot.param_get("odo_half_track", timeout=timeout).value
    for attempt in range(2):
        verdicts = {}
        for side in ("left", "right"):
            p0 = _pose(_wait(robot, 0.5, timeout))
            log(f"      you: turn the {side} wheel slowly forward by about a quarter turn")
            hands.turn_wheel(side)
            p1 = _pose(_wait(robot, 1.5, timeout))
            res = classify_wheel(side, *wheel_travel(p0, p1, b))
            verdicts[side] = res
            log(f"      {side} wheel turned: odometry left {1000 * res.d_left:+.0f} mm, right "
                f"{1000 * res.d_right:+.0f} mm -> {res.verdict}")
        if {v.verdict for v in verdicts.values()} == {"swapped"} and attempt == 0:
            rep.found.append(f"wheel IDs swapped: the left wheel's servo answers as ID "
                             f"{ids['wheel_id_right']}, the right's as {ids['wheel_id_left']}")
            if dxl_port is None:
                rep.unfixable.append("wheel IDs swapped (give --dxl-port to swap them back)")
                break
            if not consent(f"swap the wheel servos' IDs {ids['wheel_id_left']} <-> "
                           f"{ids['wheel_id_right']} on the bus?"):
                rep.unfixable.append("wheel IDs swapped (not fixed: no consent)")
                break
            _swap_ids(dxl_port, nominal, ids["wheel_id_left"], ids["wheel_id_right"])
            rep.changed.append(f"servo IDs {ids['wheel_id_left']} <-> "
                               f"{ids['wheel_id_right']} swapped (dxl set-id)")
            log("      swapped; turning the wheels again")
            continue
        for side, res in verdicts.items():
            name = f"wheel_dir_{side}"
            if res.verdict == "reversed":
                rep.found.append(f"{side} wheel mounted the other way round")
                cur = robot.param_get(name, timeout=timeout).value
                set_param(name, -cur, f"{side} wheel reversed")
            elif res.verdict in ("still", "both"):
                rep.unfixable.append(
                    f"{side} wheel: the firmware saw "
                    + ("no wheel move (its servo not read: wiring, ID, baud?)"
                       if res.verdict == "still" else "both wheels move"))
        break

    # 3. the knees -------------------------------------------------------------------
    step("the knees", "each knee's present position at its nominal angle against the "
         "zero (knee_zero_ticks)",
         f"hold both knees at the nominal angle ({math.degrees(nominal['knee_nominal']):.0f}"
         " deg between thigh and shin)")
    hands.hold_knees()
    tel = _wait(robot, 0.5, timeout)
    tick = 2 * math.pi / nominal["position_ticks_per_rev"]
    for side in ("left", "right"):
        name = f"knee_zero_ofs_{side}"
        live = robot.param_get(name, timeout=timeout).value
        ofs = knee_offset(tel[f"knee_{side[0]}"], nominal["knee_nominal"], tick, live)
        log(f"      {side} knee: zero {ofs:+d} ticks from knee_zero_ticks "
            f"({int(nominal['knee_zero_ticks'])})")
        if abs(ofs - live) > KNEE_TOL_TICKS:
            rep.found.append(f"{side} knee zero {ofs:+d} ticks off")
            set_param(name, float(ofs), f"{side} knee's zero")

    # 4. the IMU ---------------------------------------------------------------------
    step("the IMU", "gravity in the board's own axes upright, tilted forward and to the "
         "left: the board's orientation among the 24",
         "hold the robot upright, then tilted forward (nose down) by ~30 deg, then to its "
         "left by ~30 deg, as asked")
    src = robot.param_get("attitude_source", timeout=timeout).value
    orient = robot.param_get("imu_orientation", timeout=timeout).value
    try:
        # the IMU library's own filter, in the board's axes: both back afterwards
        robot.param_set("attitude_source", 0, timeout=timeout)
        robot.param_set("imu_orientation", 0, timeout=timeout)
        readings: dict[str, tuple[float, float, float] | None] = {}
        for how in ("upright", "forward", "left"):
            log(f"      you: {'hold it upright' if how == 'upright' else 'tilt it ' + how}")
            if not hands.tilt(how):
                log(f"      ({how}: not possible here; the orientation follows from the "
                    "other two)")
                readings[how] = None
                continue
            tel = _wait(robot, 1.0, timeout)
            readings[how] = gravity_from_rpy(tel["roll"], tel["pitch"])
        hands.tilt("upright")
        up, fwd = readings["upright"], readings["forward"]
        assert up is not None and fwd is not None
        k = orientation_from_tilts(up, fwd, readings["left"])
    except ValueError as exc:
        rep.unfixable.append(f"IMU orientation not found: {exc}")
        k = int(orient)
    finally:
        robot.param_set("imu_orientation", orient, timeout=timeout)
        robot.param_set("attitude_source", src, timeout=timeout)
    log(f"      board axes along body x, y, z: {NAMES[k]} (orientation {k})")
    if k != int(orient):
        rep.found.append(f"OpenCR board mounted turned: body x, y, z = board {NAMES[k]}")
        set_param("imu_orientation", float(k), "board orientation")

    # 5. the battery -----------------------------------------------------------------
    step("the battery", "the board's reading against the servos' Present Input Voltage", "")
    board_v = _wait(robot, 0.2, timeout)["battery_mv"] / 1000.0
    volts = [s.voltage_v for s in servos.values()]
    if volts:
        servo_v = sum(volts) / len(volts)
        log(f"      board {board_v:.2f} V, servos {servo_v:.1f} V")
        if abs(board_v - servo_v) > BATTERY_TOL_V:
            rep.found.append(f"battery: board reads {board_v:.2f} V, servos {servo_v:.1f} V")
    else:
        log(f"      board {board_v:.2f} V (no servo voltages without --dxl-port)")

    if rep.params:
        robot.param_commit(timeout=max(timeout, 2.0))
        rep.committed = True
        log("      live parameters committed to the robot's EEPROM (param commit)")
    hands.floor()
    return rep


def _bus(port: str, nominal: Any, ids: dict[str, int], rep: Report,
         consent: Callable[[str], bool], log: Callable[[str], None]) -> dict[int, Any]:
    from balbot.host import dxl

    target = int(nominal["dxl_baud"])
    bauds = [target] + [b_ for b_ in dxl.COMMON_BAUDS if b_ != target]
    servos: dict[int, Any] = {}
    with dxl.DxlPort(port, target) as bus:
        found = dxl.scan(bus, bauds)
        by_id: dict[int, list[Any]] = {}
        for f in found:
            by_id.setdefault(f.id, []).append(f)
        roles = {ids[key]: (what, mode) for key, what, mode in _ROLE_KEYS}
        for f in found:
            bus.set_baud(f.baud)
            info = dxl.info(bus, f.id)
            role = roles.get(f.id, ("not this robot's", -1))[0]
            log(f"      ID {f.id} ({role}): {info.model_name}, firmware {info.firmware}, "
                f"{f.baud} bit/s, {info.mode_name} mode")
            if f.id not in roles:
                rep.unfixable.append(f"foreign servo: ID {f.id} ({info.model_name}) is none "
                                     "of robot.toml's IDs")
                continue
            what, mode = roles[f.id]
            if info.model != XM430_W350:
                rep.unfixable.append(f"{what} (ID {f.id}) is a {info.model_name}, not the "
                                     "XM430-W350 the firmware and the model assume")
            if len(by_id[f.id]) > 1:
                rep.unfixable.append(f"ID {f.id} answers at "
                                     f"{', '.join(str(g.baud) for g in by_id[f.id])} bit/s: "
                                     "two servos share it")
                continue
            if info.operating_mode != mode:
                rep.found.append(f"{what} (ID {f.id}) in {info.mode_name} mode")
                if consent(f"set ID {f.id}'s Operating Mode to {dxl.MODES[mode]}?"):
                    bus.write(f.id, dxl.ADDR_TORQUE_ENABLE, 1, 0)
                    bus.write(f.id, dxl.ADDR_OPERATING_MODE, 1, mode)
                    rep.changed.append(f"ID {f.id} operating mode -> {dxl.MODES[mode]}")
                else:
                    rep.unfixable.append(f"{what} (ID {f.id}) in {info.mode_name} mode")
            if f.baud != target:
                rep.found.append(f"{what} (ID {f.id}) at {f.baud} bit/s, the bus runs at "
                                 f"{target}")
                if consent(f"set ID {f.id} to {target} bit/s?"):
                    dxl.set_baud(bus, f.id, target)
                    rep.changed.append(f"ID {f.id} baud {f.baud} -> {target} (dxl set-baud)")
                else:
                    rep.unfixable.append(f"{what} (ID {f.id}) at {f.baud} bit/s")
            servos[f.id] = info
        for key, what, _ in _ROLE_KEYS:
            if ids[key] not in by_id:
                rep.unfixable.append(f"{what} (ID {ids[key]}) missing: no servo answers at "
                                     "any baud")
    return servos


def _swap_ids(port: str, nominal: Any, a: int, b: int) -> None:
    """IDs a <-> b through a free one (two servos may never share an ID: dxl.set_id
    refuses a taken one)."""
    from balbot.host import dxl

    with dxl.DxlPort(port, int(nominal["dxl_baud"])) as bus:
        taken = set(bus.broadcast_ping())
        spare = next(i for i in range(252, 0, -1) if i not in taken)
        dxl.set_id(bus, a, spare)
        dxl.set_id(bus, b, a)
        dxl.set_id(bus, spare, b)
