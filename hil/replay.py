"""A recorded run (`balbot experiment`) replayed in the simulator: the same references and
commands into the same closed loop (the controllers' ``control_step`` at the control rate
against the CasADi plant of hil/plant, the one `balbot sim` runs), for `balbot replay` to
compare and `balbot identify` to fit.

    rec = read_recording("run.mcap")              # telemetry on the control-period grid
    rp = Replayer(rec, base={"com_height": 0.27}) # the plant once, parameters at run time
    out = rp.run({"body_mass": 3.0})              # {column: array on rec's grid}

What is fed in: in teleop the firmware's speed / yaw-rate references follow the setpoints
through its rate limits (controllers.py motion_command), so the recorded references
``v_ref``/``w_ref`` of each period, given as setpoints, reproduce them exactly in the
simulation (each within a period's rate limit of the one before); the knee height comes from
the setpoints the experiment sent (a period after the frame they answered). The robot's live
parameters (the recording's parameter table) replace the defaults. The run starts from the
robot balancing still (``PREROLL_S`` of simulation with no command before the first frame,
so the speed integrator has settled on the IMU's bias), its odometry put at the recorded
start pose.
"""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from balbot.codegen import controllers as ctl
from balbot.codegen.robot import Robot, load
from balbot.hil.plant import (
    ND,
    NX,
    RUNTIME,
    TRUTH,
    build_plant,
    imu,
    initial_state,
    plant_inputs,
    plant_params,
    validate_overrides,
)

__all__ = ["Recording", "read_recording", "Replayer", "COLUMNS", "PREROLL_S"]

#: Telemetry columns kept from a recording (and produced by a replay).
COLUMNS = ("pitch", "pitch_rate", "roll", "v", "yaw_rate", "x", "y", "theta", "v_ref",
           "w_ref", "wheel_goal_l", "wheel_goal_r", "knee_l", "knee_r")
PREROLL_S = 2.0


def compiled(f: ca.Function) -> ca.Function:
    """``f`` generated to C and compiled (cached under build_dir()/replay by the code's
    hash): a replay is hundreds of thousands of plant steps, ~10x faster than CasADi's
    virtual machine. Without a C compiler, ``f`` expanded (slower, the same numbers)."""
    import hashlib
    import os
    import shutil
    import subprocess
    import tempfile

    from balbot.paths import build_dir

    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not cc:
        return f.expand()
    with tempfile.TemporaryDirectory() as td:
        src = Path(td) / f"{f.name()}.c"
        cg = ca.CodeGenerator(src.name, {"with_header": False})
        cg.add(f)
        cg.generate(td + os.sep)
        text = src.read_text()
    flags = ["-O2", "-shared", "-fPIC"]
    key = hashlib.sha256((cc + " ".join(flags) + text).encode()).hexdigest()[:16]
    out = build_dir() / "replay"
    so = out / f"{f.name()}_{key}.so"
    if not so.exists():
        out.mkdir(parents=True, exist_ok=True)
        c = out / f"{f.name()}_{key}.c"
        c.write_text(text)
        tmp = so.with_suffix(f".{os.getpid()}.tmp")
        r = subprocess.run([cc, *flags, "-o", str(tmp), str(c), "-lm"],
                           capture_output=True, text=True)
        if r.returncode != 0:
            return f.expand()
        tmp.replace(so)                 # atomic: a concurrent replay sees all or nothing
    return ca.external(f.name(), str(so))


class RecordingError(ValueError):
    """The file is not a recording replay/identify can use; the message says why."""


@dataclass
class Recording:
    path: Path
    t: np.ndarray                       # robot s from the start, control-period grid
    columns: dict[str, np.ndarray]      # COLUMNS on the grid (held over missing periods)
    seen: np.ndarray                    # bool: a frame of this period was recorded
    knee_cmd: np.ndarray                # commanded knee height (m) at each period
    params: dict[str, float] = field(default_factory=dict)   # live parameter values
    meta: dict[str, dict[str, str]] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)


def read_recording(path: str | Path, robot: Robot | None = None) -> Recording:
    """A `balbot experiment` MCAP on the control-period grid (RecordingError if not)."""
    from mcap.reader import make_reader

    robot = robot or load()
    path = Path(path)
    frames: list[dict[str, Any]] = []
    meta: dict[str, dict[str, str]] = {}
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            for m in reader.iter_metadata():
                meta[m.name] = dict(m.metadata)
        with path.open("rb") as f:
            for _s, ch, msg in make_reader(f).iter_messages(topics=["/balbot/telemetry"]):
                if ch.topic == "/balbot/telemetry":
                    frames.append(json.loads(msg.data))
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except Exception as exc:  # noqa: BLE001 - the mcap package raises its own types
        raise RecordingError(f"{path}: not a readable MCAP recording ({exc})") from None
    exp = meta.get("experiment")
    if exp is None:
        raise RecordingError(f"{path}: no experiment metadata: record it with `balbot "
                             f"experiment --record`")
    t0_us, seconds = int(exp["t0_us"]), float(exp["seconds"])
    period_us = int(round(1e6 / robot["control_rate_hz"]))
    n = int(math.floor(seconds * 1e6 / period_us)) + 1
    cols = {c: np.full(n, np.nan) for c in COLUMNS}
    seen = np.zeros(n, bool)
    for fr in frames:
        if fr.get("mode") != "teleop":
            continue
        k = ((int(fr["t_us"]) - t0_us) % (1 << 32)) / period_us
        ki = int(round(k))
        if abs(k - ki) > 0.05 or not 0 <= ki < n:
            continue
        seen[ki] = True
        for c in COLUMNS:
            cols[c][ki] = float(fr[c])
    if seen.sum() < 0.5 * n or n < 200:
        raise RecordingError(f"{path}: {int(seen.sum())} of {n} control periods recorded; "
                             f"needs telemetry at the control rate (as `balbot experiment` "
                             f"sets it) and at least 1 s")
    for c in COLUMNS:                       # hold over a missing period
        col = cols[c]
        last = col[np.argmax(seen)]
        for i in range(n):
            if np.isnan(col[i]):
                col[i] = last
            last = col[i]
    knee = np.zeros(n)
    for t_us, _v, _w, h in json.loads(exp.get("setpoints", "[]")):
        k = int(round(((int(t_us) - t0_us) % (1 << 32)) / period_us)) + 1
        if 0 <= k < n:
            knee[k:] = h
    params: dict[str, float] = {}
    for name, text in meta.get("parameters", {}).items():
        try:
            params[name] = float(text.split()[0])
        except (ValueError, IndexError):
            continue
    return Recording(path, np.arange(n) * period_us * 1e-6, cols, seen, knee, params, meta)


class Replayer:
    """The closed loop of ``rec`` in simulation; plant parameters at run time (the plant
    is built once, a latency's period function once per latency)."""

    def __init__(self, rec: Recording, *, nominal: Robot | None = None,
                 base: dict[str, float] | None = None, seed: int = 0) -> None:
        self.rec = rec
        self.nominal = nominal or load()
        self.base = dict(base or {})
        validate_overrides(self.nominal, self.base)
        self.seed = seed
        plant_robot = self.nominal.with_overrides(self.base)
        # common subexpressions shared, as hil/build.py does for the emulator's plant
        self.plant = {k: ca.Function(f.name(), f.sx_in(), f.call(f.sx_in()), f.name_in(),
                                     f.name_out(), {"cse": True})
                      for k, f in build_plant(plant_robot, runtime=True).items()}
        self.step = ctl.build_blocks(self.nominal)["control_step"]
        params = ctl.default_params(self.nominal)
        names = [p.name for p in self.nominal.tunables()]
        for name, value in rec.params.items():
            if name in names and name != "telemetry_rate_hz":
                params[names.index(name)] = value
        self.params = params
        self.T = 1.0 / self.nominal["control_rate_hz"]
        self.dtp = 1.0 / plant_robot["plant_rate_hz"]
        self.sub = int(round(self.T / self.dtp))
        self._periods: dict[int, ca.Function] = {}

    def robot(self, values: dict[str, float]) -> Robot:
        return self.nominal.with_overrides({**self.base, **values})

    def _period(self, latency_steps: int) -> ca.Function:
        """One control period of the closed loop in one compiled call (a call costs as much
        as a few plant steps, so one, not five): the sensors read at the period's start,
        ``control_step``, then the plant steps of hil/sim.py with the goals the latency
        gives (the older ``u_applied`` until ``latency`` plant steps have passed, then the
        new one: this period's goal, or with whole periods of delay ``u_next`` from the
        caller's queue), the IMU library sampling in between (``flags``/``dts``)."""
        if latency_steps in self._periods:
            return self._periods[latency_steps]
        delay_periods, latency = divmod(latency_steps, self.sub)
        pl = self.plant
        sub = self.sub
        sym = ca.MX.sym
        x, cs, imu_prev, acc_prev = (sym("x", NX), sym("cimu", imu.NCIMU), sym("imu_prev", 5),
                                     sym("acc_prev", 3))
        state, ticks_prev, first = sym("state", len(ctl.STATE)), sym("ticks_prev", 2), sym("first")
        u_applied, u_next, cmd, ds = sym("u_applied", 4), sym("u_next", 4), sym("cmd", 5), \
            sym("d", ND)
        flags, dts, noise = sym("flags", sub), sym("dts", sub), sym("noise", imu.NRAW_NOISE, sub)
        p, params = sym("p", len(RUNTIME)), sym("params", len(self.params))
        _l, wvel, wticks, kticks = pl["sensors"](x, u_applied, ds, ca.DM.zeros(5), p)
        dticks = ca.if_else(first, ca.DM.zeros(2), wticks - ticks_prev)
        battery_v = pl["supply"](x, u_applied, ds, p)
        sens = ca.vertcat(imu_prev, wvel, dticks, kticks, battery_v, acc_prev)
        goal, state_n, tel = self.step(sens, state, ca.DM.zeros(6), cmd, params)
        tr = pl["truth"](x, ds, p)
        u_old, u_new = u_applied, (goal if delay_periods == 0 else u_next)
        xp, cp, io, ao = x, cs, imu_prev, acc_prev
        for i in range(sub):
            xp = pl["plant_step"](xp, u_old if i < latency else u_new, ds, p)
            a, g = pl["imu_raw"](xp, u_old if i + 1 < latency else u_new, ds, noise[:, i], p)
            c_n, rpy, gd, words = pl["cimu_step"](cp, a, g, dts[i], p)
            cp = ca.if_else(flags[i], c_n, cp)
            io = ca.if_else(flags[i], ca.vertcat(rpy[0:2], gd), io)
            ao = ca.if_else(flags[i], words[0:3], ao)
        f = ca.Function(f"replay_period_{latency_steps}",
                        [x, cs, imu_prev, acc_prev, state, ticks_prev, first, u_applied, u_next,
                         cmd, ds, flags, dts, noise, p, params],
                        [xp, cp, io, ao, state_n, wticks, goal, tel, tr])
        self._periods[latency_steps] = compiled(f)
        return self._periods[latency_steps]

    def run(self, values: dict[str, float] | None = None, *, until: int | None = None
            ) -> dict[str, np.ndarray]:
        """The replay with these plant values (on top of ``base``): COLUMNS (and the truth
        as ``truth_<name>``) on the recording's grid; a fallen run ends early (shorter)."""
        values = dict(values or {})
        robot = self.robot(values)
        p = ca.DM(plant_params(robot))
        params = ca.DM(self.params)
        dtp, sub, T = self.dtp, self.sub, self.T
        latency_steps = int(round(robot["actuation_latency"] / dtp))
        if latency_steps < 0:
            raise ValueError("actuation_latency must not be negative")
        delay_periods = latency_steps // sub
        period = self._period(latency_steps)
        imu_raw, cimu_step = self.plant["imu_raw"], self.plant["cimu_step"]
        rec = self.rec
        n_rec = len(rec) if until is None else min(until, len(rec))
        n_pre = int(round(PREROLL_S / T))
        d = plant_inputs(robot)
        x = initial_state(robot)
        rng = np.random.default_rng(self.seed)
        walk_rng = np.random.default_rng([self.seed, 0x77616C6B])
        walk = np.zeros(imu.NWALK)
        state = np.zeros(len(ctl.STATE))
        kz = self.nominal["knee_zero_ticks"]
        u_rest = np.array([0.0, 0.0, kz, kz])
        # goals on their way: the one applied after this period is queue[0] (whole periods
        # of delay; none: this period's own goal, inside the compiled period)
        queue = deque([u_rest] * delay_periods)
        u_applied = u_rest
        ticks_prev = np.zeros(2)
        cimu = np.array(imu.cimu_settled_state(robot, pitch=0.0))
        dt_us = int(round(dtp * 1e6))
        imu_us = int(round(1e6 / imu.update_hz(self.nominal)))
        last_imu_us = 0
        a, g = imu_raw(x, u_applied, d, np.concatenate([rng.standard_normal(imu.NWHITE), walk]),
                       p)
        c_n, rpy, gd, words = cimu_step(cimu, a, g, 0.0, p)
        cimu = np.array(c_n).ravel()
        imu_out = np.concatenate([np.array(rpy).ravel()[:2], np.array(gd).ravel()])
        acc_out = np.array(words).ravel()[0:3]
        t_imu_us = imu_us
        tel_idx = [ctl.TELEMETRY.index(c) for c in COLUMNS if c in ctl.TELEMETRY]
        tel_names = [c for c in COLUMNS if c in ctl.TELEMETRY]
        out = {c: np.full(n_rec, np.nan) for c in COLUMNS}
        for name in TRUTH:
            out[f"truth_{name}"] = np.full(n_rec, np.nan)
        pitch_i = TRUTH.index("pitch")
        n_done = 0
        for k in range(n_pre + n_rec):
            j = k - n_pre                       # the recording's period (< 0: pre-roll)
            if j < 0:
                cmd = [0.0, 0.0, 0.0, 0.0, 1.0 if k == 0 else 0.0]
            else:
                cmd = [0.0, rec.columns["v_ref"][j], rec.columns["w_ref"][j],
                       rec.knee_cmd[j], 0.0]
            if j == 0:                          # the odometry at the recorded start pose
                for c in ("x", "y", "theta"):
                    state[ctl.STATE.index(c)] = rec.columns[c][0]
            t0_us = k * sub * dt_us
            flag, dts = np.zeros(sub), np.zeros(sub)
            for i in range(sub):
                t_us = t0_us + (i + 1) * dt_us
                if t_us >= t_imu_us:
                    flag[i], dts[i] = 1.0, (t_us - last_imu_us) * 1e-6
                    last_imu_us, t_imu_us = t_us, t_imu_us + imu_us
            nz = np.empty((imu.NRAW_NOISE, sub))
            nz[:imu.NWHITE] = rng.standard_normal((imu.NWHITE, sub))
            for i in range(sub):
                if flag[i]:
                    walk += np.sqrt(dts[i]) * walk_rng.standard_normal(imu.NWALK)
                nz[imu.NWHITE:, i] = walk
            u_next = queue[0] if delay_periods else u_rest
            res = period(x, cimu, imu_out, acc_out, state, ticks_prev, float(k == 0),
                         u_applied, u_next, cmd, d, flag, dts, nz, p, params)
            x, cimu, imu_out, acc_out, state, ticks_prev, goal, tel, tr = (
                np.array(v).ravel() for v in res)
            if delay_periods:
                queue.append(goal)
                u_applied = queue.popleft()
            else:
                u_applied = goal
            if j >= 0:
                for c, i in zip(tel_names, tel_idx, strict=True):
                    out[c][j] = tel[i]
                out["wheel_goal_l"][j], out["wheel_goal_r"][j] = goal[0], goal[1]
                for i, name in enumerate(TRUTH):
                    out[f"truth_{name}"][j] = tr[i]
                n_done = j + 1
                if abs(tr[pitch_i]) > math.radians(80):
                    break
        return {c: v[:n_done] for c, v in out.items()}


#: What `balbot replay` compares: column, unit shown, factor from the telemetry's unit.
COMPARED = (("pitch", "deg", 180 / math.pi), ("v", "cm/s", 100.0),
            ("yaw_rate", "deg/s", 180 / math.pi), ("pitch_rate", "deg/s", 180 / math.pi))
COMPARE_FROM_S = 0.5        # the replay's own start transient left out


def compare(rec: Recording, out: dict[str, np.ndarray]) -> dict[str, float]:
    """RMS differences replay - recording (robot's telemetry on both sides), after
    COMPARE_FROM_S: ``rms_<column>_<unit>`` and ``rms_path_m`` (the odometry's x-y)."""
    n = len(out["pitch"])
    k = np.arange(n)
    keep = (k * (rec.t[1] - rec.t[0]) >= COMPARE_FROM_S) & rec.seen[:n]
    m: dict[str, float] = {}
    for c, unit, f in COMPARED:
        d = (out[c] - rec.columns[c][:n])[keep] * f
        m[f"rms_{c}_{unit.replace('/', '_per_')}"] = float(np.sqrt(np.mean(d ** 2)))
    dp = np.hypot(out["x"] - rec.columns["x"][:n], out["y"] - rec.columns["y"][:n])[keep]
    m["rms_path_m"] = float(np.sqrt(np.mean(dp ** 2)))
    m["replayed_s"] = float(n * (rec.t[1] - rec.t[0]))
    m["fell"] = bool(n < len(rec))
    return m


def plot_comparison(rec: Recording, outs: dict[str, dict[str, np.ndarray]], path: str | Path,
                    title: str = "") -> Path:
    """Robot against each replay (``outs``: label -> replay): pitch, speed, yaw rate, path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, ax = plt.subplots(2, 2, figsize=(12, 8))
    panels = (("pitch", "pitch [deg]", 180 / math.pi), ("v", "speed [m/s]", 1.0),
              ("yaw_rate", "yaw rate [deg/s]", 180 / math.pi))
    for a, (c, label, f) in zip(ax.flat[:3], panels, strict=True):
        a.plot(rec.t, rec.columns[c] * f, "k", lw=1.2, label="robot")
        for i, (name, out) in enumerate(outs.items()):
            n = len(out[c])
            a.plot(rec.t[:n], out[c] * f, f"C{i}", lw=0.9, label=name)
        a.set_xlabel("t [s]"), a.set_ylabel(label), a.grid(True), a.legend(loc="best")
    a = ax[1, 1]
    a.plot(rec.columns["x"], rec.columns["y"], "k", lw=1.2, label="robot (odometry)")
    for i, (name, out) in enumerate(outs.items()):
        a.plot(out["x"], out["y"], f"C{i}", lw=0.9, label=name)
    a.set_xlabel("x [m]"), a.set_ylabel("y [m]"), a.set_title("path"), a.axis("equal")
    a.grid(True), a.legend(loc="best")
    fig.suptitle(title or f"{rec.path.name}: robot against simulation")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_both(rec: Recording, outs: dict[str, dict[str, np.ndarray]], path: str | Path,
               metadata: dict[str, dict[str, str]] | None = None) -> int:
    """An MCAP with the robot's telemetry (``/robot/telemetry``) and each replay's
    (``/<label>/telemetry``), COLUMNS on the control-period grid, log time = robot time;
    returns messages written."""
    from mcap.writer import Writer

    schema = json.dumps({"type": "object", "properties": {
        "t": {"type": "number", "description": "s from the experiment's start"},
        **{c: {"type": "number"} for c in COLUMNS}}}).encode()
    count = 0
    with Path(path).open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="balbot replay")
        sid = w.register_schema("balbot.ReplayTelemetry", "jsonschema", schema)
        series = {"robot": {c: rec.columns[c] for c in COLUMNS}, **outs}
        chans = {name: w.register_channel(f"/{name}/telemetry", "json", sid)
                 for name in series}
        for name, vals in (metadata or {}).items():
            w.add_metadata(name, dict(vals))
        for k in range(len(rec)):
            ns = int(round(rec.t[k] * 1e9))
            for name, cols in series.items():
                if k >= len(cols["pitch"]):
                    continue
                msg = {"t": float(rec.t[k]), **{c: float(cols[c][k]) for c in COLUMNS}}
                w.add_message(chans[name], log_time=ns, publish_time=ns,
                              data=json.dumps(msg).encode())
                count += 1
        w.finish()
    return count
