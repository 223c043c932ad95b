"""The emulated OpenCR's C world (firmware + plant + bus + IMU + PRNG) through ctypes.

    world = World.create(robot, seed=1)          # builds build/emu/lib/libbalbot_emu.so
    world.run_until(2_000_000)                   # 2 s of robot time, as fast as it goes
    world.host_rx(frame); out = world.host_tx()  # the USB link, byte for byte
    world.fault(parse_fault("push:force=30,at=1.5", robot))
    world.records()                              # truth every record_every_us

One world per process: the firmware core is a single instance (static state). Everything in
it runs on the simulated clock, so a run is a function of the seed, the faults and the host
bytes (with the robot times they arrived at) only.
"""

from __future__ import annotations

import ctypes as C
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from balbot.codegen.emu_faults import FaultKind
from balbot.codegen.emu_faults import load as load_fault_kinds
from balbot.codegen.protocol import load as load_protocol
from balbot.codegen.robot import Robot
from balbot.common.truth_layout import TRUTH

__all__ = ["World", "Fault", "FaultError", "parse_fault", "fault_values", "PLACE_PITCH_MAX_DEG",
           "FAULT_KINDS", "record_dict", "BuildError", "BUILD_ERRORS", "parse_build_error",
           "EmuConfig", "EmuRecord", "EmuStats", "TRUTH_FIELDS"]

# codegen/protocol.toml [limits]: the OpenCR's CDC TX buffer drains once per 1 ms USB frame
USB_BYTES_PER_MS = load_protocol().usb_tx_buffer
TRUTH_FIELDS = TRUTH


class EmuConfig(C.Structure):
    _fields_ = [
        ("seed", C.c_uint64), ("plant_dt_us", C.c_uint32), ("poll_us", C.c_uint32),
        ("actuation_latency_us", C.c_uint32), ("dxl_baud", C.c_uint32),
        ("bus_timeout_us", C.c_uint32), ("dxl_id", C.c_uint8 * 4), ("return_delay", C.c_uint8),
        ("velocity_limit", C.c_int32), ("battery_v", C.c_double),
        ("usb_bytes_per_ms", C.c_uint32), ("record_every_us", C.c_uint32),
        ("pitch_index", C.c_int32), ("pitch_rate_index", C.c_int32),
        ("ground_pitch_rad", C.c_double),
        ("plant_p", C.POINTER(C.c_double)), ("plant_np", C.c_int32),
        ("hold_until_driven", C.c_int32),
    ]


class EmuRecord(C.Structure):
    _fields_ = [
        ("t_us", C.c_uint64), ("truth", C.c_double * len(TRUTH)), ("u", C.c_double * 4),
        ("d", C.c_double * 6), ("present_velocity", C.c_int32 * 4),
        ("present_position", C.c_int32 * 4), ("torque_enable", C.c_uint8 * 4),
        ("hw_error", C.c_uint8 * 4), ("imu", C.c_double * 5), ("battery_v", C.c_double),
    ]


class EmuStats(C.Structure):
    _fields_ = [(n, C.c_uint64) for n in (
        "polls", "plant_steps", "bus_reads", "bus_writes", "bus_timeouts", "host_rx_bytes",
        "host_rx_dropped", "host_rx_overflow", "host_rx_garbled", "host_tx_bytes",
        "host_tx_overflow", "last_goal_write_us", "last_goal_apply_us", "last_rx_us",
        "records_dropped", "rx_to_actuation_us", "rx_to_actuation_count",
        "usb_writes_refused", "nv_page_transfers", "board_resets", "bus_watchdog_trips",
        "hang_us", "torque_reads", "bus_packets_lost", "bus_status_corrupt",
        "servo_reboots")]


def _index(names: list[str], name: str) -> int:
    return names.index(name) if name in names else -1


def record_dict(r: EmuRecord) -> dict[str, Any]:
    """A record as JSON-able data (SI units and rad for the truth; servo units otherwise)."""
    out: dict[str, Any] = {"t": r.t_us * 1e-6, "t_us": int(r.t_us)}
    out.update({k: float(v) for k, v in zip(TRUTH_FIELDS, r.truth, strict=True)})
    out["u"] = list(r.u)
    out["d"] = list(r.d)
    out["present_velocity"] = list(r.present_velocity)
    out["present_position"] = list(r.present_position)
    out["torque_enable"] = list(r.torque_enable)
    out["hw_error"] = list(r.hw_error)
    out["imu"] = list(r.imu)
    out["battery_v"] = float(r.battery_v)
    return out


# --- faults ------------------------------------------------------------------------------
class FaultError(ValueError):
    """A --fault specification that cannot be parsed."""


#: codegen/emu_faults.toml: every fault kind (C enum value, keys, how a and b are made).
KINDS = load_fault_kinds()
# kind -> (C enum value, allowed keys with defaults). Times `at` (and `until`) in robot s.
FAULT_KINDS: dict[str, tuple[int, dict[str, float | str]]] = {
    name: (k.code, k.defaults) for name, k in KINDS.items()}


@dataclass(frozen=True)
class Fault:
    """One fault, as the C world takes it: (time, kind, a, b); ``until`` adds the undo."""

    kind: str
    t_us: int
    a: float
    b: float
    undo: tuple[int, float, float] | None = None   # (t_us, a, b) restoring the nominal

    def __str__(self) -> str:
        return f"{self.kind}@{self.t_us * 1e-6:g}s(a={self.a:g}, b={self.b:g})"


def _role_of(robot: Robot, dxl_id: float) -> int:
    ids = [int(robot[n]) for n in ("wheel_id_left", "wheel_id_right", "knee_id_left",
                                   "knee_id_right")]
    if int(dxl_id) not in ids:
        raise FaultError(f"servo id {int(dxl_id)} is not on this robot (ids: {ids})")
    return ids.index(int(dxl_id))


def parse_fault(spec: str, robot: Robot) -> Fault:
    """``kind[:key=value,...]``, e.g. ``push:force=30,at=2``, ``servo-missing:id=2,at=3``,
    ``step:side=left``, ``host-silence:at=4,until=6``. Kinds: see FAULT_KINDS. Units:
    force N, duration s, battery V, imu-bias value deg (roll, pitch: the board tilts) or
    deg/s (gyro_*: the zero-rate offset jumps), on the raw sensor,
    imu-noise scale x the nominal sigma, p a probability per byte."""
    kind, vals = fault_values(spec)
    return _fault(kind, vals, robot)


def fault_values(spec: str) -> tuple[str, dict[str, float | str]]:
    """The kind and key=value pairs of a fault spec (defaults filled in), numbers checked
    finite: what can be checked without the robot (`emulate-ctl fault` before it asks)."""
    kind, _, rest = spec.strip().partition(":")
    if kind not in FAULT_KINDS:
        raise FaultError(f"unknown fault {kind!r}; known: {', '.join(FAULT_KINDS)}")
    _code, defaults = FAULT_KINDS[kind]
    vals: dict[str, float | str] = dict(defaults)
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, sep, value = item.partition("=")
        if not sep or key not in defaults:
            raise FaultError(f"{kind}: expected one of {sorted(defaults)} as key=value, "
                             f"got {item!r}")
        if isinstance(defaults[key], str):
            vals[key] = value
        else:
            try:
                vals[key] = float(value)
            except ValueError:
                raise FaultError(f"{kind}: {key}={value!r} is not a number") from None
            if not math.isfinite(float(vals[key])):   # a nan force makes the state nan
                raise FaultError(f"{kind}: {key}={value} is not a finite number")
    return kind, vals


def _value(k: FaultKind, v: float | str, vals: dict[str, float | str], robot: Robot) -> float:
    """One of a, b as the table says: a number, "key", "role:key" or "choice:key"."""
    if not isinstance(v, str):
        return float(v)
    how, _, key = v.rpartition(":")
    if how == "role":
        return float(_role_of(robot, float(vals[key])))
    if how == "choice":
        names, got = k.choices[key], str(vals[key])
        if got not in names:
            allowed = " or ".join(names) if len(names) == 2 else f"one of {list(names)}"
            raise FaultError(f"{k.name}: {key} must be {allowed}, got {got!r}")
        return float(names.index(got))
    return float(vals[key])


def _fault(kind: str, vals: dict[str, float | str], robot: Robot) -> Fault:
    t = int(round(float(vals["at"]) * 1e6))
    if t < 0:
        raise FaultError(f"{kind}: at must be >= 0")
    until = float(vals.get("until", -1.0))
    undo_t = int(round(until * 1e6)) if until >= 0 else None
    if undo_t is not None and undo_t <= t:
        raise FaultError(f"{kind}: until must be after at")
    k = KINDS[kind]
    for key, (lo, hi) in k.ranges.items():
        if not lo <= float(vals[key]) <= hi:
            raise FaultError(f"{kind}: {key} must be in [{lo:g}, {hi:g}]")
    a, b = _value(k, k.a, vals, robot), _value(k, k.b, vals, robot)
    undo: tuple[int, float, float] | None = None
    if k.undo is not None and undo_t is not None:
        undo = (undo_t, _value(k, k.undo[0], vals, robot), _value(k, k.undo[1], vals, robot))
    return Fault(kind, t, a, b, undo)


# --- build errors (a robot put together otherwise than robot.toml says) -----------------
class BuildError(FaultError):
    """A --build-error specification that cannot be parsed."""


# kind -> allowed keys with defaults; applied once, before the run (World.build_error)
BUILD_ERRORS: dict[str, dict[str, float | str]] = {
    "wheel-ids-swapped": {},
    "wheel-reversed": {"side": "left"},
    "board-rotated": {"yaw": 0.0, "roll": 0.0},
    "knee-offset": {"side": "left", "ticks": 100.0},
    "servo-baud": {"id": 1.0, "baud": 57600.0},
    "servo-model": {"id": 1.0, "model": 1060.0},
}
# XM430 e-manual, Baud Rate (8): the index of each bit rate
BAUD_INDEX = {9600: 0, 57600: 1, 115200: 2, 1_000_000: 3, 2_000_000: 4, 3_000_000: 5,
              4_000_000: 6, 4_500_000: 7}
# emu.h emu_build_kind_t
_B_REVERSED, _B_OFFSET, _B_ORIENT = 1, 2, 3
_CT_MODEL, _CT_ID, _CT_BAUD = 0, 7, 8


def parse_build_error(spec: str, robot: Robot) -> tuple[str, dict[str, float | str]]:
    """``kind[:key=value,...]``: ``wheel-ids-swapped``, ``wheel-reversed:side=left|right``,
    ``board-rotated:yaw=90|180|270`` / ``board-rotated:roll=180``,
    ``knee-offset:side=left|right,ticks=N``, ``servo-baud:id=N,baud=B``,
    ``servo-model:id=N,model=M``; checked (values, sides, ids) without the library."""
    kind, _, rest = spec.strip().partition(":")
    if kind not in BUILD_ERRORS:
        raise BuildError(f"unknown build error {kind!r}; known: {', '.join(BUILD_ERRORS)}")
    defaults = BUILD_ERRORS[kind]
    vals: dict[str, float | str] = dict(defaults)
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, sep, value = item.partition("=")
        if not sep or key not in defaults:
            raise BuildError(f"{kind}: expected one of {sorted(defaults) or 'no keys'} as "
                             f"key=value, got {item!r}")
        if isinstance(defaults[key], str):
            if value not in ("left", "right"):
                raise BuildError(f"{kind}: {key} must be left or right, got {value!r}")
            vals[key] = value
            continue
        try:
            vals[key] = float(value)
        except ValueError:
            raise BuildError(f"{kind}: {key}={value!r} is not a number") from None
        if not math.isfinite(float(vals[key])) or float(vals[key]) != int(float(vals[key])):
            raise BuildError(f"{kind}: {key}={value} is not a whole number")
    if kind == "board-rotated":
        from balbot.codegen.orientation import rotation
        try:
            vals["index"] = float(rotation(int(vals["yaw"]), int(vals["roll"])))
        except KeyError:
            raise BuildError("board-rotated: yaw and roll are multiples of 90 in 0..270") \
                from None
    if kind in ("servo-baud", "servo-model"):
        try:
            _role_of(robot, float(vals["id"]))
        except FaultError as exc:
            raise BuildError(f"{kind}: {exc}") from None
    if kind == "servo-baud" and int(vals["baud"]) not in BAUD_INDEX:
        raise BuildError(f"servo-baud: baud must be one of {sorted(BAUD_INDEX)}")
    if kind == "servo-model" and not 0 <= int(vals["model"]) <= 0xFFFF:
        raise BuildError("servo-model: model is a u16 (e-manual Model Number, address 0)")
    if kind == "knee-offset" and abs(float(vals["ticks"])) > 2048:
        raise BuildError("knee-offset: ticks within +-2048 (half a turn)")
    return kind, vals


#: `place` puts the body down at most lying flat on the floor (pitch +-90 deg).
PLACE_PITCH_MAX_DEG = 90.0


# --- the world ---------------------------------------------------------------------------
class World:
    """The C world. Use :meth:`create` (build + load + init)."""

    def __init__(self, lib_path: Path | str | C.CDLL, robot: Robot, *, seed: int = 0,
                 plant_robot: Robot | None = None,
                 x0: np.ndarray | None = None, poll_us: int = 50, bus_timeout_us: int = 1000,
                 record_every_us: int = 1000, battery_v: float | None = None,
                 usb_bytes_per_ms: int = USB_BYTES_PER_MS,
                 nv_file: Path | str | None = None,
                 ground_pitch_rad: float | None = None) -> None:
        self.robot = robot
        self.plant_robot = pr = plant_robot or robot
        # a library loaded already (hil/batch.py: a private copy reset to its load state)
        self.lib = lib = lib_path if isinstance(lib_path, C.CDLL) else C.CDLL(str(lib_path))
        from balbot.hil.plant import RUNTIME
        # the plant robot's run-time parameters go in the order the library was generated for
        try:
            names = C.string_at(C.addressof(C.c_char.in_dll(lib, "emu_plant_param_names")))
        except ValueError:
            names = b"(none)"
        if names.decode().split(",") != list(RUNTIME):
            raise RuntimeError(f"{lib_path}: generated for other run-time plant parameters "
                               "than hil.plant.RUNTIME; rebuild it (hil/build.py)")
        lib.emu_nx.restype = C.c_int
        lib.emu_init.argtypes = [C.POINTER(EmuConfig), C.POINTER(C.c_double)]
        lib.emu_init.restype = C.c_int
        lib.emu_run_until.argtypes = [C.c_uint64]
        lib.emu_run_until.restype = C.c_uint64
        lib.emu_time_us.restype = C.c_uint64
        lib.emu_host_rx.argtypes = [C.c_char_p, C.c_size_t]
        lib.emu_host_rx.restype = C.c_size_t
        lib.emu_host_tx.argtypes = [C.c_char_p, C.c_size_t]
        lib.emu_host_tx.restype = C.c_size_t
        lib.emu_fault.argtypes = [C.c_uint64, C.c_int, C.c_double, C.c_double]
        lib.emu_fault.restype = C.c_int
        lib.emu_records.argtypes = [C.POINTER(EmuRecord), C.c_size_t]
        lib.emu_records.restype = C.c_size_t
        lib.emu_snapshot.argtypes = [C.POINTER(EmuRecord)]
        lib.emu_stats.argtypes = [C.POINTER(EmuStats)]
        for fn in ("emu_servo_peek", "emu_servo_poke"):
            getattr(lib, fn).argtypes = [C.c_int, C.c_uint16, C.c_uint16, C.c_char_p]
            getattr(lib, fn).restype = C.c_bool
        lib.emu_set_state.argtypes = [C.POINTER(C.c_double)]
        lib.emu_servo_present.argtypes = [C.c_int]
        lib.emu_servo_present.restype = C.c_bool
        lib.emu_build_error.argtypes = [C.c_int, C.c_double, C.c_double]
        lib.emu_build_error.restype = C.c_int
        lib.emu_hold.argtypes = [C.c_int, C.c_double, C.c_uint64]
        lib.emu_hold.restype = C.c_int
        lib.emu_plant_param_set.argtypes = [C.c_int, C.c_double]
        lib.emu_plant_param_set.restype = C.c_int
        lib.emu_plant_param_get.argtypes = [C.c_int]
        lib.emu_plant_param_get.restype = C.c_double
        self.on_stand = False

        from balbot.hil.build import GROUND_PITCH_RAD
        from balbot.hil.plant import STATE, initial_state, plant_params
        self.nx = int(lib.emu_nx())
        self.plant_p = (C.c_double * len(RUNTIME))(*plant_params(pr))
        # On a ramp (ground_slope_deg; the plant's pitch is against the ground's normal) the
        # robot starts upright against the true vertical, held still until it arms (emu.h
        # hold_until_driven), as one holds the real robot there until it balances.
        self.slope = math.radians(pr["ground_slope_deg"])
        x = np.asarray(initial_state(pr, pitch=self.slope) if x0 is None else x0, dtype=float)
        if x.shape != (self.nx,):
            raise ValueError(f"x0 has shape {x.shape}, the plant has nx={self.nx}")
        plant_dt = 1_000_000 / pr["plant_rate_hz"]
        if plant_dt != int(plant_dt) or record_every_us % int(plant_dt):
            raise ValueError("plant_rate_hz must divide 1 MHz and record_every_us the plant dt")
        ids = [int(robot[n]) for n in ("wheel_id_left", "wheel_id_right", "knee_id_left",
                                       "knee_id_right")]
        self.config = EmuConfig(
            seed=seed, plant_dt_us=int(plant_dt), poll_us=poll_us,
            actuation_latency_us=int(round(pr["actuation_latency"] * 1e6)),
            dxl_baud=int(robot["dxl_baud"]), bus_timeout_us=bus_timeout_us,
            dxl_id=(C.c_uint8 * 4)(*ids), return_delay=int(robot["return_delay_time"]),
            velocity_limit=int(robot["velocity_limit_units"]),
            battery_v=pr["battery_voltage"] if battery_v is None else battery_v,
            usb_bytes_per_ms=usb_bytes_per_ms, record_every_us=record_every_us,
            pitch_index=_index(STATE, "pitch"), pitch_rate_index=_index(STATE, "dpitch"),
            # where the body comes to rest when it tips (the floor; less: leaning on a box)
            ground_pitch_rad=GROUND_PITCH_RAD if ground_pitch_rad is None else ground_pitch_rad,
            plant_p=self.plant_p, plant_np=len(self.plant_p),
            hold_until_driven=int(self.slope != 0.0))
        self._x0 = (C.c_double * self.nx)(*x)
        self._rx_buf = C.create_string_buffer(1 << 16)
        self._rec_buf = (EmuRecord * 4096)()
        rc = lib.emu_init(C.byref(self.config), self._x0)
        if rc != 0:
            raise RuntimeError(f"emu_init failed ({rc})")
        # the board's EEPROM (hal_nv_*): kept in nv_file across emulator runs
        lib.emu_nv_file.argtypes = [C.c_char_p]
        lib.emu_nv_file.restype = C.c_int
        if lib.emu_nv_file(os.fsencode(str(nv_file)) if nv_file else None) != 0:
            raise ValueError(f"cannot use {nv_file} as the EEPROM file (unreadable or path "
                             "too long)")
        self.booted = False

    def boot(self) -> None:
        """Power on the board (balbot_init); load servo tables before this."""
        if not self.booted:
            self.lib.emu_boot()
            self.booted = True

    @classmethod
    def create(cls, robot: Robot | None = None, *, lib: Path | str | None = None,
               private: bool = False, **kw: Any) -> World:
        """Build (if needed) and load. ``private``: load a copy of the library, so this
        world has its own firmware instance beside others in the same process."""
        from balbot.codegen.robot import load
        from balbot.hil.build import build_emulator

        robot = robot or load()
        path = Path(lib or build_emulator(robot, plant_robot=kw.get("plant_robot")).path)
        if private:
            import shutil
            import tempfile
            fd, tmp = tempfile.mkstemp(prefix="balbot_emu_", suffix=".so")
            os.close(fd)
            shutil.copyfile(path, tmp)
            world = cls(tmp, robot, **kw)
            os.unlink(tmp)          # dlopen keeps the mapping; nothing left behind
            return world
        return cls(path, robot, **kw)

    # time ---------------------------------------------------------------------------------
    @property
    def t_us(self) -> int:
        return int(self.lib.emu_time_us())

    def run_until(self, t_us: int) -> int:
        self.boot()
        return int(self.lib.emu_run_until(int(t_us)))

    def place(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0, pitch: float = 0.0) -> None:
        """Pick the robot up and put it down at rest (upright unless ``pitch``, against the
        true vertical, within +-PLACE_PITCH_MAX_DEG: lying on the floor at most)."""
        if not all(math.isfinite(v) for v in (x, y, yaw, pitch)):
            raise ValueError("place: x, y, yaw and pitch must be finite numbers")
        if abs(pitch) > math.radians(PLACE_PITCH_MAX_DEG):
            raise ValueError(f"place: pitch {math.degrees(pitch):g} deg is beyond "
                             f"+-{PLACE_PITCH_MAX_DEG:g} deg (lying on the floor)")
        from balbot.hil.plant import initial_state
        xs = (C.c_double * self.nx)(*initial_state(self.plant_robot, x=x, y=y, yaw=yaw,
                                                    pitch=pitch + self.slope))
        self.lib.emu_set_state(xs)

    # built wrong, and the bring-up stand ---------------------------------------------------
    def build_error(self, spec: str) -> None:
        """Build this robot wrong (``parse_build_error``), as it was put together: the servo
        tables' IDs, baud and model written (after the bus bridge loaded its tables), the
        mounting in the C world."""
        kind, v = parse_build_error(spec, self.robot)
        side = 0 if v.get("side") == "left" else 1
        if kind == "wheel-ids-swapped":
            a, b = self.servo_peek(0, _CT_ID, 1), self.servo_peek(1, _CT_ID, 1)
            self.servo_poke(0, _CT_ID, b)
            self.servo_poke(1, _CT_ID, a)
        elif kind == "wheel-reversed":
            self._build(_B_REVERSED, side, 0.0)
        elif kind == "knee-offset":
            self._build(_B_OFFSET, 2 + side, float(v["ticks"]))
            # assembled so: the servo holding its zero holds the knee `ticks` off nominal
            # from power-on (not swinging there during cIMU's calibration)
            from balbot.codegen.units import Units
            from balbot.hil.plant import STATE
            x = self._state()
            zero = self.plant_robot["knee_zero_ticks"]
            x[STATE.index(f"knee_{v['side'][0]}")] = Units(self.plant_robot).knee_angle(
                zero - float(v["ticks"]))
            self.lib.emu_set_state((C.c_double * self.nx)(*x))
        elif kind == "board-rotated":
            self._build(_B_ORIENT, float(v["index"]), 0.0)
        elif kind == "servo-baud":
            self.servo_poke(_role_of(self.robot, float(v["id"])), _CT_BAUD,
                            bytes([BAUD_INDEX[int(v["baud"])]]))
        elif kind == "servo-model":
            self.servo_poke(_role_of(self.robot, float(v["id"])), _CT_MODEL,
                            int(v["model"]).to_bytes(2, "little"))

    def _build(self, kind: int, a: float, b: float) -> None:
        if self.lib.emu_build_error(kind, a, b) != 0:
            raise BuildError(f"the emulator library refused build error {kind} ({a}, {b})")

    def tilt(self, pitch: float) -> None:
        """On the stand: the tester tilts the held body to ``pitch`` (rad, forward +; the
        IMU carried along, as `place` does) and holds it there."""
        if not self.on_stand:
            raise ValueError("tilt: the robot is not on the stand (place --stand)")
        self.stand(True, pitch=pitch)

    def stand(self, on: bool = True, pitch: float = 0.0) -> None:
        """On a bring-up stand: the body held where it is, upright (or at ``pitch``) and
        still (pose and its rates), the wheels off the floor (no friction: they spin
        freely). Off: back on the floor, at rest where it was."""
        from balbot.hil.plant import RUNTIME, STATE
        held = ("x", "y", "yaw", "pitch", "dx", "dy", "dyaw", "dpitch")
        self.lib.emu_hold_release()
        mu = [RUNTIME.index(n) for n in ("ground_mu", "ground_patch_mu")]
        if on:
            snap = self.snapshot()
            self.place(snap.truth[0], snap.truth[1], snap.truth[2], pitch)
            x = self._state()
            for n in held:
                self.lib.emu_hold(STATE.index(n), float(x[STATE.index(n)]), 2 ** 64 - 1)
            # off the floor: a friction coefficient near 0 (not 0: the brush divides by it)
            for i in mu:
                self.lib.emu_plant_param_set(i, 1e-6)
        else:
            for i in mu:
                self.lib.emu_plant_param_set(i, self.plant_p[i])
        self.on_stand = on

    def hand(self, what: str, side: str, seconds: float, rate: float = 0.0) -> None:
        """The tester's hand on the stand: ``wheel`` turned at ``rate`` rad/s (forward +)
        relative to the held body, or ``knee`` held at its nominal angle, for ``seconds``."""
        from balbot.hil.plant import STATE
        if side not in ("left", "right"):
            raise ValueError(f"hand: side must be left or right, got {side!r}")
        if not (math.isfinite(seconds) and 0 < seconds <= 60 and math.isfinite(rate)):
            raise ValueError("hand: seconds in (0, 60], rate finite")
        until = self.t_us + int(round(seconds * 1e6))
        s = side[0]
        if what == "wheel":
            self.lib.emu_hold(STATE.index(f"dphi_{s}"), float(rate), until)
        elif what == "knee":
            self.lib.emu_hold(STATE.index(f"knee_{s}"), float(self.plant_robot["knee_nominal"]),
                              until)
            self.lib.emu_hold(STATE.index(f"dknee_{s}"), 0.0, until)
        else:
            raise ValueError(f"hand: what is wheel or knee, got {what!r}")

    def _state(self) -> np.ndarray:
        self.lib.emu_state.argtypes = [C.POINTER(C.c_double)]
        buf = (C.c_double * self.nx)()
        self.lib.emu_state(buf)
        return np.array(buf[:], float)

    # host link ----------------------------------------------------------------------------
    def host_rx(self, data: bytes) -> int:
        return int(self.lib.emu_host_rx(data, len(data))) if data else 0

    def host_tx(self) -> bytes:
        n = self.lib.emu_host_tx(self._rx_buf, len(self._rx_buf))
        return self._rx_buf.raw[:n]

    # faults -------------------------------------------------------------------------------
    def fault(self, f: Fault, *, now: bool = False) -> None:
        """Schedule a fault (``now``: at the current robot time instead of ``f.t_us``)."""
        code = FAULT_KINDS[f.kind][0]
        t = self.t_us if now else f.t_us
        if self.lib.emu_fault(t, code, f.a, f.b) != 0:
            raise FaultError(f"cannot schedule {f}: too many pending faults")
        if f.undo is not None:
            ut, ua, ub = f.undo
            self.lib.emu_fault(t + (ut - f.t_us), code, ua, ub)

    def faults(self, faults: Iterable[Fault]) -> None:
        for f in faults:
            self.fault(f)

    # observation --------------------------------------------------------------------------
    def records(self) -> list[EmuRecord]:
        out: list[EmuRecord] = []
        while True:
            n = self.lib.emu_records(self._rec_buf, len(self._rec_buf))
            out.extend(EmuRecord.from_buffer_copy(self._rec_buf[i]) for i in range(n))
            if n < len(self._rec_buf):
                return out

    def snapshot(self) -> EmuRecord:
        r = EmuRecord()
        self.lib.emu_snapshot(C.byref(r))
        return r

    def stats(self) -> dict[str, int]:
        s = EmuStats()
        self.lib.emu_stats(C.byref(s))
        return {n: int(getattr(s, n)) for n, _ in EmuStats._fields_}

    # servo-bus bridge ---------------------------------------------------------------------
    def servo_present(self, role: int) -> bool:
        return bool(self.lib.emu_servo_present(role))

    def servo_peek(self, role: int, addr: int, length: int) -> bytes:
        buf = C.create_string_buffer(length)
        if not self.lib.emu_servo_peek(role, addr, length, buf):
            raise IndexError(f"servo role {role}: bad range {addr}+{length}")
        return buf.raw

    def servo_poke(self, role: int, addr: int, data: bytes) -> None:
        if not self.lib.emu_servo_poke(role, addr, len(data), data):
            raise IndexError(f"servo role {role}: bad range {addr}+{len(data)}")
