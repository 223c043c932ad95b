"""The scenario spec of `balbot sweep` / `balbot tune` (TOML; docs/sweep.md describes it).

    spec = load_spec("examples/sweep.toml")          # validated; SpecError names the field
    jobs = spec.jobs()                                # every (robot, scenario) pair

Every plant parameter is drawn up front from the spec's seed, each from its own stream
(seeded by the seed and the parameter's name) and robot by robot, so a robot's parameters
do not depend on the engine, on the order runs finish, on the number of robots (robot i is
the same in a sweep of 10 and of 10,000) or on which other parameters are drawn.
"""

from __future__ import annotations

import math
import tomllib
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from balbot.codegen.robot import Robot, load
from balbot.hil.lockstep import SCENARIO_KINDS, Job, Scenario
from balbot.hil.world import FaultError, parse_fault

__all__ = ["SpecError", "Dist", "Spec", "load_spec", "parse_spec", "DISTS"]

DISTS = ("fixed", "uniform", "normal")
SHAPES = ("line", "circle", "figure8")
#: The paper's four simulations (section IV, Table 1: v_r = 0.25 m/s, w_r = 0.5 rad/s).
PAPER = {
    "yaw_step": {"kind": "yaw_step", "step": 0.5, "step_at": 1.0, "duration": 10.0},
    "speed_step": {"kind": "speed_step", "step": 0.25, "step_at": 1.0, "duration": 10.0},
    "line": {"kind": "track", "trajectory": "line", "speed": 0.25},
    "circle": {"kind": "track", "trajectory": "circle", "speed": 0.25, "radius": 0.5},
}
_SWEEP_KEYS = {"robots", "seed", "duration", "controller", "time_limit_s", "retries",
               "calibrate"}
_SCEN_KEYS = {"name", "kind", "paper", "trajectory", "radius", "speed", "rate", "duration",
              "step", "step_at", "faults"}
_DIST_KEYS = {"dist", "value", "low", "high", "rel", "mean", "sd", "doc"}


class SpecError(ValueError):
    """The spec is malformed; the message names the file and the field."""


@dataclass(frozen=True)
class Dist:
    """One parameter's distribution (values in robot.toml units)."""

    name: str
    kind: str
    value: float = 0.0            # fixed
    low: float = -math.inf        # uniform range / normal bounds
    high: float = math.inf
    mean: float = 0.0
    sd: float = 0.0

    def draw(self, rng: np.random.Generator) -> float:
        if self.kind == "fixed":
            return self.value
        if self.kind == "uniform":
            return float(rng.uniform(self.low, self.high))
        for _ in range(10_000):                 # normal truncated to [low, high]
            x = float(rng.normal(self.mean, self.sd))
            if self.low <= x <= self.high:
                return x
        raise SpecError(f"{self.name}: normal({self.mean}, {self.sd}) almost never falls in "
                        f"[{self.low}, {self.high}]")


@dataclass(frozen=True)
class Spec:
    path: Path
    robots: int
    seed: int
    controller: str
    scenarios: tuple[Scenario, ...]
    dists: tuple[Dist, ...]                      # drawn and used
    skipped: tuple[str, ...] = ()                # [plant.pending] names the plant lacks
    time_limit_s: float = 120.0
    retries: int = 2
    tune: dict[str, tuple[float, float]] = field(default_factory=dict)
    params: dict[str, float] = field(default_factory=dict)   # live params for every run
    calibrate: bool = False     # UMBmark each robot first (hil/sweep/calibration.py)

    def with_robots(self, n: int) -> Spec:
        if n < 1:
            raise SpecError("--robots must be at least 1")
        return replace(self, robots=n)

    def with_seed(self, seed: int) -> Spec:
        return replace(self, seed=seed)

    def draws(self) -> list[dict[str, float]]:
        """The plant parameters of every robot (see the module docstring)."""
        cols: dict[str, list[float]] = {}
        for d in self.dists:
            rng = np.random.default_rng([self.seed, zlib.crc32(d.name.encode())])
            cols[d.name] = [d.draw(rng) for _ in range(self.robots)]
        return [{n: cols[n][i] for n in cols} for i in range(self.robots)]

    def robot_seed(self, i: int) -> int:
        """The emulator's noise seed of robot i (the same in every scenario)."""
        return int(np.random.SeedSequence([self.seed, i, 0x5EED]).generate_state(1)[0])

    def jobs(self, params: dict[str, float] | None = None) -> list[Job]:
        live = {**self.params, **(params or {})}
        return [Job(sc, plant, self.robot_seed(i), self.controller, live, i)
                for i, plant in enumerate(self.draws()) for sc in self.scenarios]


def load_spec(path: str | Path, *, strict: bool = False, robot: Robot | None = None) -> Spec:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SpecError(f"{path}: no such spec file") from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: not valid TOML ({exc})") from None
    return parse_spec(data, path, strict=strict, robot=robot)


def _num(where: str, v: Any, *, integer: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and
                                                                  not isinstance(v, int)):
        raise SpecError(f"{where}: expected {'an integer' if integer else 'a number'}, "
                        f"got {v!r}")
    return v


def _unknown(where: str, table: dict[str, Any], allowed: set[str]) -> None:
    extra = sorted(set(table) - allowed)
    if extra:
        raise SpecError(f"{where}: unknown field(s) {extra}; allowed: {sorted(allowed)}")


def parse_spec(data: dict[str, Any], path: Path = Path("<spec>"), *, strict: bool = False,
               robot: Robot | None = None) -> Spec:
    robot = robot or load()
    _unknown(str(path), data, {"sweep", "scenario", "plant", "params", "tune"})
    sw = data.get("sweep", {})
    _unknown(f"{path}: [sweep]", sw, _SWEEP_KEYS)
    robots = int(_num(f"{path}: [sweep] robots", sw.get("robots", 10), integer=True))
    seed = int(_num(f"{path}: [sweep] seed", sw.get("seed", 0), integer=True))
    duration = float(_num(f"{path}: [sweep] duration", sw.get("duration", 30.0)))
    limit = float(_num(f"{path}: [sweep] time_limit_s", sw.get("time_limit_s", 120.0)))
    retries = int(_num(f"{path}: [sweep] retries", sw.get("retries", 2), integer=True))
    controller = sw.get("controller", "smc")
    if robots < 1 or seed < 0 or duration <= 0 or limit <= 0 or retries < 0:
        raise SpecError(f"{path}: [sweep] needs robots >= 1, seed >= 0, duration > 0, "
                        f"time_limit_s > 0 and retries >= 0")
    if controller not in ("smc", "lqr", "fbfn"):
        raise SpecError(f"{path}: [sweep] controller: expected smc, lqr or fbfn, got "
                        f"{controller!r}")
    calibrate = sw.get("calibrate", False)
    if not isinstance(calibrate, bool):
        raise SpecError(f"{path}: [sweep] calibrate: expected true or false, got {calibrate!r}")

    scen_tables = data.get("scenario", [])
    if not isinstance(scen_tables, list) or not scen_tables:
        raise SpecError(f"{path}: needs at least one [[scenario]]")
    scenarios = []
    for k, tab in enumerate(scen_tables):
        scenarios.append(_scenario(f"{path}: [[scenario]] #{k + 1}", tab, duration, path,
                                   robot))
    names = [s.name for s in scenarios]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SpecError(f"{path}: [[scenario]] names must be unique; repeated: {dup}")

    plant = dict(data.get("plant", {}))
    pending = plant.pop("pending", {})
    dists, skipped = [], []
    for name, tab in plant.items():
        if name not in robot:
            raise SpecError(f"{path}: [plant] {name}: the plant has no parameter {name!r} "
                            f"(a robot.toml name, as --plant-param takes it); move it to "
                            f"[plant.pending] until the plant has it")
        dists.append(_dist(f"{path}: [plant.{name}]", name, tab, robot))
    for name, tab in pending.items():
        if name in robot:
            dists.append(_dist(f"{path}: [plant.pending.{name}]", name, tab, robot))
        elif strict:
            raise SpecError(f"{path}: [plant.pending] {name}: the plant has no parameter "
                            f"{name!r} (run without --strict to skip it)")
        else:
            if not isinstance(tab, dict):
                raise SpecError(f"{path}: [plant.pending.{name}]: expected a table")
            skipped.append(name)

    tunable = {p.name: p for p in robot.tunables()}
    live = data.get("params", {})
    params = {}
    for name, v in live.items():
        if name not in tunable:
            raise SpecError(f"{path}: [params] {name}: not a live parameter of robot.toml")
        params[name] = float(_check_bounds(f"{path}: [params] {name}", tunable[name],
                                           _num(f"{path}: [params] {name}", v)))
    tune: dict[str, tuple[float, float]] = {}
    for name, rng in data.get("tune", {}).items():
        where = f"{path}: [tune] {name}"
        if name not in tunable:
            raise SpecError(f"{where}: not a live parameter of robot.toml")
        if not (isinstance(rng, list) and len(rng) == 2):
            raise SpecError(f"{where}: expected [low, high]")
        lo, hi = (float(_check_bounds(where, tunable[name], _num(where, x))) for x in rng)
        if not lo < hi:
            raise SpecError(f"{where}: low must be below high")
        tune[name] = (lo, hi)
    if calibrate:
        from balbot.common.umbmark import PARAM_NAMES

        both = sorted(set(PARAM_NAMES) & (set(params) | set(tune)))
        if both:
            raise SpecError(f"{path}: [params]/[tune] {both}: with [sweep] calibrate = true "
                            f"the calibration sets the odometry geometry; remove them")
    return Spec(path, robots, seed, controller, tuple(scenarios), tuple(dists),
                tuple(skipped), limit, retries, tune, params, calibrate)


def _check_bounds(where: str, p: Any, v: float) -> float:
    if (p.min is not None and v < p.min) or (p.max is not None and v > p.max):
        raise SpecError(f"{where}: {v} is outside robot.toml's bounds [{p.min}, {p.max}]")
    return v


def _dist(where: str, name: str, tab: Any, robot: Robot) -> Dist:
    nominal = robot[name]
    if isinstance(tab, (int, float)) and not isinstance(tab, bool):
        return Dist(name, "fixed", value=float(tab))
    if not isinstance(tab, dict):
        raise SpecError(f"{where}: expected a table like {{ dist = \"uniform\", rel = 0.1 }}")
    _unknown(where, tab, _DIST_KEYS)
    kind = tab.get("dist")
    if kind not in DISTS:
        raise SpecError(f"{where} dist: expected one of {', '.join(DISTS)}, got {kind!r}")
    g = {k: float(_num(f"{where} {k}", tab[k])) for k in tab if k not in ("dist", "doc")}
    if kind == "fixed":
        if "value" not in g:
            raise SpecError(f"{where}: dist fixed needs value")
        return Dist(name, kind, value=g["value"])
    if "rel" in g:                               # nominal x (1 +- rel)
        if "low" in g or "high" in g or g["rel"] < 0:
            raise SpecError(f"{where}: give rel >= 0 or low/high, not both")
        lo, hi = sorted((nominal * (1 - g["rel"]), nominal * (1 + g["rel"])))
    else:
        lo, hi = g.get("low", -math.inf), g.get("high", math.inf)
    if kind == "uniform":
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise SpecError(f"{where}: dist uniform needs low and high (or rel)")
        if not lo <= hi:
            raise SpecError(f"{where}: low {lo} is above high {hi}")
        return Dist(name, kind, low=lo, high=hi)
    if "sd" not in g or g["sd"] <= 0:
        raise SpecError(f"{where}: dist normal needs sd > 0")
    mean = g.get("mean", nominal)
    if not lo <= mean <= hi:
        raise SpecError(f"{where}: mean {mean} is outside [{lo}, {hi}]")
    return Dist(name, kind, low=lo, high=hi, mean=mean, sd=g["sd"])


def _scenario(where: str, tab: Any, duration: float, path: Path, robot: Robot) -> Scenario:
    if not isinstance(tab, dict):
        raise SpecError(f"{where}: expected a table")
    _unknown(where, tab, _SCEN_KEYS)
    merged = dict(tab)
    if "paper" in tab:
        if tab["paper"] not in PAPER:
            raise SpecError(f"{where} paper: expected one of {sorted(PAPER)}, "
                            f"got {tab['paper']!r}")
        merged = {**PAPER[tab["paper"]], **{k: v for k, v in tab.items() if k != "paper"}}
    name = merged.get("name")
    if not isinstance(name, str) or not name:
        raise SpecError(f"{where}: name (a string) is required")
    where = f"{where} ({name})"
    kind = merged.get("kind", "track")
    if kind not in SCENARIO_KINDS:
        raise SpecError(f"{where} kind: expected one of {', '.join(SCENARIO_KINDS)}, "
                        f"got {kind!r}")
    nums = {k: float(_num(f"{where} {k}", merged[k])) for k in
            ("radius", "speed", "rate", "duration", "step", "step_at") if k in merged}
    dur = nums.get("duration", duration)
    if dur <= 0:
        raise SpecError(f"{where} duration: must be positive")
    faults = merged.get("faults", [])
    if not isinstance(faults, list) or not all(isinstance(f, str) for f in faults):
        raise SpecError(f"{where} faults: expected a list of strings like \"push:force=20,at=5\"")
    for f in faults:
        try:
            parse_fault(f, robot)
        except FaultError as exc:
            raise SpecError(f"{where} faults: {exc}") from None
    if kind != "track":
        bad = sorted({"trajectory", "radius", "speed", "rate"} & set(merged))
        if bad:
            raise SpecError(f"{where}: {bad} apply to kind track only")
        if "step" not in nums:
            raise SpecError(f"{where}: kind {kind} needs step (the setpoint after step_at)")
        step_at = nums.get("step_at", 1.0)
        if not 0 <= step_at < dur:
            raise SpecError(f"{where} step_at: must be within [0, duration)")
        return Scenario(name, "", kind, dur, step=nums["step"], step_at=step_at,
                        faults=tuple(faults))
    if "step" in nums or "step_at" in nums:
        raise SpecError(f"{where}: step/step_at apply to the step kinds only")
    traj = merged.get("trajectory")
    if not isinstance(traj, str) or not traj:
        raise SpecError(f"{where} trajectory: expected one of {', '.join(SHAPES)} or a .csv file")
    speed, rate = nums.get("speed"), nums.get("rate")
    if traj in SHAPES:
        if speed is not None and speed <= 0:
            raise SpecError(f"{where} speed: must be positive")
        if "radius" in nums:
            if traj == "line":
                raise SpecError(f"{where} radius: a line has no radius")
            if nums["radius"] <= 0 or rate is not None:
                raise SpecError(f"{where} radius: must be positive (and not given with rate)")
            rate = (speed if speed is not None else robot["trajectory_speed"]) / nums["radius"]
        elif traj == "line" and rate is not None:
            raise SpecError(f"{where} rate: a line does not turn")
    else:
        f = Path(traj)
        if not f.is_absolute():
            f = path.parent / f
        if f.suffix.lower() != ".csv" or not f.is_file():
            raise SpecError(f"{where} trajectory: {traj!r} is neither one of "
                            f"{', '.join(SHAPES)} nor an existing .csv file")
        if {"radius", "rate"} & set(nums):
            raise SpecError(f"{where}: radius/rate apply to the built-in shapes only")
        traj = str(f.resolve())
    return Scenario(name, traj, "track", dur, speed=speed, rate=rate, faults=tuple(faults))
