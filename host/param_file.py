"""Host-side parameter files (`balbot param save|load|diff`, and what `gen --params` and
`tune` read and write): a flat TOML table of name = value, with optional metadata.

    [meta]                      # optional; informative, never applied
    spec_hash = "0x1234abcd"
    robot_digest = "..."
    firmware = "..."

    [params]
    k_alpha = 3.0
    controller = "lqr"          # enum parameters by name or by number

Names are codegen/robot.toml tunables; values are checked against the robot's bounds
before anything is sent.
"""

from __future__ import annotations

import math
import struct
import tomllib
from pathlib import Path
from typing import Any

from balbot.common import protocol as P
from balbot.host.errors import BalbotError, ParamError

__all__ = ["read", "write", "format_f32", "enum_of", "parse_value", "display_value",
           "MAX_FILE_BYTES"]

MAX_FILE_BYTES = 1 << 20   # a parameter file is a few kB; anything this big is not one


def enum_of(name: str) -> str | None:
    """The protocol enum a parameter takes its values from: a tunable named like an enum
    of codegen/protocol.toml (``controller``) holds that enum's numbers."""
    e = P.SPEC.enums.get(name)
    return name if e is not None and not getattr(e, "bits", False) else None


def parse_value(name: str, text: str | float | int) -> float:
    """A value as typed or as found in a file: a number, or an enum name for an enum
    parameter (``controller lqr``). nan/inf are refused here, not reported as bounds."""
    enum = enum_of(name)
    if isinstance(text, str):
        names = {v.name: v.value for v in P.SPEC.enums[enum].values} if enum else {}
        if text in names:
            return float(names[text])
        try:
            value = float(text)
        except ValueError:
            hint = f" (one of {', '.join(names)})" if names else ""
            raise ParamError(f"{name}: {text!r} is not a number{hint}") from None
    elif isinstance(text, bool):
        raise ParamError(f"{name}: {text!r} is not a number")
    else:
        value = float(text)
    if not math.isfinite(value):
        raise ParamError(f"{name} = {text}: not a finite number")
    return value


def display_value(name: str, value: float) -> str:
    """``3`` or, for an enum parameter, its name (``lqr``)."""
    enum = enum_of(name)
    if enum and math.isfinite(value) and value == int(value):
        return P.enum_name(enum, int(value))
    return f"{value:g}"


def format_f32(value: float) -> str:
    """The shortest decimal that reads back as the same float32 (the robot's type), so a
    saved 0.3 is written 0.3, not 0.30000001192092896."""
    f32 = struct.unpack("<f", struct.pack("<f", value))[0]
    for digits in range(1, 10):
        text = f"{f32:.{digits}g}"
        if struct.unpack("<f", struct.pack("<f", float(text)))[0] == f32:
            break
    if not any(c in text for c in ".en"):
        text += ".0"
    return text


def read(path: Path) -> tuple[dict[str, float], dict[str, Any]]:
    """(params, meta) of a parameter file; BalbotError with one line if it is not one."""
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise BalbotError(f"{path}: {size} bytes is too large for a parameter file")
        text = path.read_bytes().decode("utf-8")
        doc = tomllib.loads(text)
    except FileNotFoundError:
        raise BalbotError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise BalbotError(f"{path}: is a directory, not a parameter file") from None
    except OSError as exc:
        raise BalbotError(f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise BalbotError(f"{path}: not UTF-8 text (byte {exc.start}): not a parameter "
                          "file") from None
    except tomllib.TOMLDecodeError as exc:
        raise BalbotError(f"{path}: not valid TOML: {exc}") from None
    table = doc.get("params")
    if not isinstance(table, dict):
        raise BalbotError(f"{path}: no [params] table (write one with balbot param save)")
    params: dict[str, float] = {}
    for name, value in table.items():
        if isinstance(value, dict):
            raise BalbotError(f"{path}: [params] must be flat name = value; {name} is a table")
        try:
            params[name] = parse_value(name, value)
        except ParamError as exc:
            raise BalbotError(f"{path}: {exc}") from None
    meta = doc.get("meta", {})
    return params, meta if isinstance(meta, dict) else {}


def _toml_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def write(path: Path, params: dict[str, float], meta: dict[str, str | int]) -> None:
    """Write the file in one go (a temporary next to it, then renamed: a failed write
    never leaves half a file where an older one was)."""
    lines = ["# balbot parameters (balbot param save); load with balbot param load", "",
             "[meta]"]
    for k, v in meta.items():
        lines.append(f"{k} = {v if isinstance(v, int) else _toml_string(str(v))}")
    lines += ["", "[params]"]
    for name, value in params.items():
        enum = enum_of(name)
        comment = (f"  # {P.enum_name(enum, int(value))}"
                   if enum and value == int(value) else "")
        lines.append(f"{name} = {format_f32(value)}{comment}")
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
        tmp.replace(path)
    except OSError as exc:
        tmp.unlink(missing_ok=True) if tmp.parent.is_dir() else None
        raise BalbotError(f"cannot write {path}: {exc.strerror or exc}") from None
