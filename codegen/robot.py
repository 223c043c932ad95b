"""Load the robot description (``codegen/robot.toml``), the one source of every parameter.

    robot = load()                      # nominal description
    robot = load(overrides={"body_mass": 3.38})
    robot["wheel_radius"]               # -> 0.1
    robot.tunables()                    # live-tunable gains with bounds, in a fixed order
"""

from __future__ import annotations

import hashlib
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["Param", "Robot", "load", "parse_overrides", "DESCRIPTION_PATH", "RobotDescriptionError"]

DESCRIPTION_PATH = Path(__file__).with_name("robot.toml")


class RobotDescriptionError(ValueError):
    """The robot description or an override is malformed."""


@dataclass(frozen=True)
class Param:
    name: str
    value: float
    section: str
    unit: str = ""
    doc: str = ""
    min: float | None = None
    max: float | None = None

    @property
    def tunable(self) -> bool:
        """Gains (``[gains.*]``), safety limits and how the robot was built (``[build]``)
        are live-tunable on the robot."""
        return self.section.startswith("gains.") or self.section in ("safety", "build") or (
            self.name == "telemetry_rate_hz"
        )


@dataclass(frozen=True)
class Robot:
    params: dict[str, Param]
    overrides: dict[str, float] = field(default_factory=dict)

    def __getitem__(self, name: str) -> float:
        try:
            return self.params[name].value
        except KeyError:
            raise RobotDescriptionError(
                f"unknown robot parameter {name!r}; known: {', '.join(sorted(self.params))}"
            ) from None

    def __contains__(self, name: object) -> bool:
        return name in self.params

    def section(self, prefix: str) -> list[Param]:
        """Parameters of one section (``"gains.balance"``), in file order."""
        return [p for p in self.params.values() if p.section == prefix]

    def tunables(self) -> list[Param]:
        """Live-tunable parameters in file order: their index is the firmware's param id."""
        return [p for p in self.params.values() if p.tunable]

    def with_overrides(self, overrides: Mapping[str, float]) -> Robot:
        params = dict(self.params)
        for name, value in overrides.items():
            if name not in params:
                raise RobotDescriptionError(
                    f"unknown robot parameter {name!r} in override; known: "
                    f"{', '.join(sorted(params))}"
                )
            p = params[name]
            params[name] = Param(p.name, float(value), p.section, p.unit, p.doc, p.min, p.max)
        return Robot(params, {**self.overrides, **{k: float(v) for k, v in overrides.items()}})

    def digest(self) -> str:
        """Short content hash (names and values), for generated-file banners."""
        h = hashlib.sha256()
        for p in self.params.values():
            h.update(f"{p.name}={p.value!r};".encode())
        return h.hexdigest()[:16]


def _walk(table: Mapping[str, Any], section: str) -> Iterable[Param]:
    for key, item in table.items():
        if isinstance(item, dict) and "value" not in item:
            yield from _walk(item, f"{section}.{key}" if section else key)
            continue
        if isinstance(item, dict):
            unknown = set(item) - {"value", "min", "max", "unit", "doc"}
            if unknown:
                raise RobotDescriptionError(f"[{section}] {key}: unknown fields {sorted(unknown)}")
            value, lo, hi = item["value"], item.get("min"), item.get("max")
            unit, doc = item.get("unit", ""), item.get("doc", "")
        else:
            value, lo, hi, unit, doc = item, None, None, "", ""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise RobotDescriptionError(
                f"[{section}] {key}: expected a number, got {value!r}"
            )
        if lo is not None and hi is not None and not (lo <= value <= hi):
            raise RobotDescriptionError(
                f"[{section}] {key}: value {value} outside its bounds [{lo}, {hi}]"
            )
        yield Param(key, float(value), section, unit, doc,
                    None if lo is None else float(lo), None if hi is None else float(hi))


def load(path: Path | str | None = None, overrides: Mapping[str, float] | None = None) -> Robot:
    """Read and validate the robot description, then apply ``overrides`` (name -> value)."""
    path = Path(path) if path else DESCRIPTION_PATH
    with open(path, "rb") as f:
        data = tomllib.load(f)
    params: dict[str, Param] = {}
    for p in _walk(data, ""):
        if p.name in params:
            raise RobotDescriptionError(
                f"{path}: parameter {p.name!r} appears in [{params[p.name].section}] and "
                f"[{p.section}]; names must be unique"
            )
        params[p.name] = p
    robot = Robot(params)
    return robot.with_overrides(overrides) if overrides else robot


def parse_overrides(items: Iterable[str]) -> dict[str, float]:
    """``["body_mass=3.38", ...]`` -> ``{"body_mass": 3.38}`` with clear errors."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise RobotDescriptionError(f"expected NAME=VALUE, got {item!r}")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise RobotDescriptionError(f"{name.strip()}: {value!r} is not a number") from None
    return out
