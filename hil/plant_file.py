"""``--plant-file robot-id.toml``: a simulated robot written down, what `balbot identify`
measures on a real one. Its ``[plant]`` table holds ``--plant-param`` names and values (the
same validation: unknown names, bounds); ``[uncertainty]`` (1-sigma, same units) and
``[identify]`` (how it was found) are for the reader and are not applied.

    overrides = read_plant_file(path, nominal)          # {name: value}, validated
    write_plant_file(path, values, sigma, note)
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path

from balbot.codegen.robot import Robot, RobotDescriptionError

__all__ = ["read_plant_file", "write_plant_file", "merged_overrides"]

#: Tables a plant file may have besides [plant] (informative only).
_INFO_TABLES = frozenset({"uncertainty", "identify"})


def read_plant_file(path: str | Path, nominal: Robot, *, emulator: bool = False
                    ) -> dict[str, float]:
    """The ``[plant]`` table of ``path`` as --plant-param overrides, validated as those are
    (hil.plant.validate_overrides); RobotDescriptionError names the file and the fix."""
    from balbot.hil.plant import validate_overrides

    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise RobotDescriptionError(f"--plant-file {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotDescriptionError(f"--plant-file {path}: cannot read it ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise RobotDescriptionError(f"--plant-file {path}: not valid TOML ({exc})") from None
    extra = sorted(set(data) - {"plant"} - _INFO_TABLES)
    if extra:
        raise RobotDescriptionError(f"--plant-file {path}: unknown table(s) {extra}; a plant "
                                    f"file has [plant] (--plant-param names and values)")
    table = data.get("plant")
    if not isinstance(table, dict) or not table:
        raise RobotDescriptionError(f"--plant-file {path}: needs a [plant] table of "
                                    f"--plant-param names and values")
    out: dict[str, float] = {}
    for name, value in table.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise RobotDescriptionError(f"--plant-file {path}: [plant] {name} = {value!r}: "
                                        f"expected a number")
        out[name] = float(value)
    try:
        validate_overrides(nominal, out, emulator=emulator)
    except RobotDescriptionError as exc:
        raise RobotDescriptionError(f"--plant-file {path}: {exc}") from None
    return out


def merged_overrides(plant_file: str | Path | None, plant_params: Mapping[str, float],
                     nominal: Robot, *, emulator: bool = False) -> dict[str, float]:
    """The plant file's values with ``--plant-param`` on top (the command line wins)."""
    out = read_plant_file(plant_file, nominal, emulator=emulator) if plant_file else {}
    out.update(plant_params)
    return out


def write_plant_file(path: str | Path, values: Mapping[str, float],
                     sigma: Mapping[str, float] | None = None, note: str = "",
                     info: Mapping[str, str | float] | None = None) -> None:
    """Write ``values`` as a plant file (``sigma``: 1-sigma uncertainties, informative)."""
    lines = [f"# {ln}" for ln in note.splitlines()] if note else []
    lines += ["[plant]"] + [f"{n} = {_num(v)}" for n, v in values.items()]
    if sigma:
        lines += ["", "[uncertainty]  # 1-sigma, same units (not applied)"]
        lines += [f"{n} = {_num(v)}" for n, v in sigma.items()]
    if info:
        lines += ["", "[identify]"]
        lines += [f"{k} = {_num(v) if isinstance(v, (int, float)) else _str(v)}"
                  for k, v in info.items()]
    Path(path).write_text("\n".join(lines) + "\n")


def _num(v: float) -> str:
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"plant file: {v} is not a finite number")
    return repr(v)


def _str(s: str) -> str:
    return '"' + str(s).replace("\\", "\\\\").replace('"', '\\"') + '"'
