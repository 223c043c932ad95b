"""Firmware generation: robot description + CasADi blocks + protocol -> C sources and the
Arduino sketch for the OpenCR.

    paths = generate_core(robot, "build/gen/core")   # portable core, flat: native builds
    sketch = render_sketch(robot, "build/firmware")  # -> build/firmware/balbot/ (arduino-cli)

Pipeline (one direction, nothing read back): validate the robot description against the
blocks (``params.firmware_config``) -> emit the blocks as float C (``c_backend``) -> emit the
protocol codec (``codegen.protocol``) -> render the Jinja2 templates from a plain manifest
-> copy the hand-written core and the OpenCR layer. Every file carries a banner naming its
source and content hash.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from importlib import metadata
from pathlib import Path
from typing import Any

import casadi as ca
import jinja2
from balbot.codegen import c_backend, params, xm430
from balbot.codegen import protocol as proto
from balbot.codegen.protocol import render as proto_render
from balbot.codegen.robot import Robot

from balbot.paths import FIRMWARE_DIR, PACKAGE_ROOT

__all__ = ["generate_core", "render_sketch", "build_blocks", "CORE_DIR", "OPENCR_DIR",
           "BLOCKS_BASENAME", "CONTROL_PATH_SOURCES", "FirmwareError"]

ROOT = PACKAGE_ROOT
CORE_DIR = FIRMWARE_DIR / "core"
OPENCR_DIR = FIRMWARE_DIR / "hal" / "opencr"
TEMPLATES = Path(__file__).resolve().parent / "templates" / "firmware"
BLOCKS_BASENAME = "balbot_blocks"
# Sources that run every control period (checked for double-precision helpers).
CONTROL_PATH_SOURCES = ("balbot.c", "balbot_blocks.c", "balbot_params.c")
_CORE_FILES = ("balbot.h", "balbot.c", "hal.h", "link.h", "link.c", "param_store.h",
               "param_store.c", "safety.h", "safety.c")
_OPENCR_FILES = ("hal_opencr.h", "hal_opencr.cpp", "dynamixel_sdk_guarded.h")


class FirmwareError(RuntimeError):
    """The firmware cannot be generated from this description / these blocks."""


def build_blocks(robot: Robot) -> dict[str, ca.Function]:
    from balbot.codegen.controllers import build_blocks as _build

    return _build(robot)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def _env() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES),
                              undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                              autoescape=False)


def _layouts(blocks: dict[str, ca.Function], robot: Robot) -> list[dict[str, Any]]:
    from balbot.codegen import controllers as c

    step = blocks["control_step"]
    spec = [("sensors", "BALBOT_SENSORS", "BALBOT_SENSOR", c.SENSORS),
            ("state", "BALBOT_STATE", "BALBOT_STATE", c.STATE),
            ("ref", "BALBOT_REF", "BALBOT_REF", c.REF),
            ("cmd", "BALBOT_CMD", "BALBOT_CMD", c.CMD),
            ("telemetry", "BALBOT_TELEMETRY", "BALBOT_TEL", c.TELEMETRY),
            ("goal", "BALBOT_GOAL", "BALBOT_GOAL", c.GOAL)]
    out = []
    for io, prefix, item, names in spec:
        n = (step.size1_in(step.index_in(io)) if io in step.name_in()
             else step.size1_out(step.index_out(io)))
        if n != len(names):
            raise FirmwareError(f"control_step {io!r} has {n} entries, its name list {len(names)}")
        out.append({"prefix": prefix, "item": item, "names": list(names)})
    n_par = step.size1_in(step.index_in("params"))
    if n_par != len(robot.tunables()):
        raise FirmwareError(f"control_step params has {n_par} entries, robot.tunables() "
                            f"{len(robot.tunables())}")
    return out


def _telemetry(model: proto.Protocol) -> dict[str, Any]:
    """What balbot_status.h / balbot_telemetry.h are rendered from: TELEMETRY (the status
    members, in order) and the telemetry message (which of them are sent, and the fields the
    link fills itself). A value sent under a TELEMETRY name must be an f32 on the wire."""
    from balbot.codegen import controllers as c

    msg = model.by_name.get("telemetry")
    if msg is None:
        raise FirmwareError(f"{model.source}: the protocol has no telemetry message")
    fields = {f.name: f for f in msg.fields}
    for name in c.TELEMETRY:
        f = fields.get(name)
        if f is not None and f.spec_type != "f32":
            raise FirmwareError(f"{model.source}:{f.line}: telemetry.{name} is {f.spec_type}, "
                                "but TELEMETRY values are f32 (rename one of them)")
    rows = []
    for name in c.TELEMETRY:
        f = fields.get(name)
        comment = ("not sent" if f is None else
                   " ".join(x for x in (f"[{f.unit}]" if f.unit else "", f.doc) if x) or "sent")
        rows.append({"name": name, "comment": comment.replace("*/", "* /")})
    return {"telemetry": rows, "sent": [f.name for f in msg.fields if f.name in c.TELEMETRY],
            "link_fields": [f.name for f in msg.fields if f.name not in c.TELEMETRY]}


def _version(digest: str) -> str:
    try:
        v = metadata.version("balbot")
    except metadata.PackageNotFoundError:
        v = "0"
    return f"{v}-{digest[:8]}"[:16]


def generate_core(robot: Robot, outdir: Path | str,
                  blocks: dict[str, ca.Function] | None = None,
                  spec: Path | str | None = None) -> list[Path]:
    """Write the portable core (hand-written + generated) into ``outdir``, flat; ``spec``:
    the protocol spec (default codegen/protocol.toml).

    Returns every file written; ``[p for p in paths if p.suffix == ".c"]`` is what a
    native build compiles (plus a HAL implementation)."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    blocks = blocks if blocks is not None else build_blocks(robot)
    if "control_step" not in blocks:
        raise FirmwareError("the blocks have no control_step (codegen/controllers.py)")
    cfg = params.firmware_config(robot, blocks)
    cfg["layouts"] = _layouts(blocks, robot)
    cfg["firmware_version"] = _version(cfg["robot_digest"])
    written: list[Path] = []
    written += c_backend.generate_c(list(blocks.values()), outdir, BLOCKS_BASENAME, "float",
                                    source="codegen/controllers.py")
    written += proto.generate_c(outdir, spec)
    written += xm430.generate_c(outdir)  # the servo control table (codegen/xm430.toml)
    model = proto.load(spec)
    tel_banner = (f"/* GENERATED by codegen/firmware.py from codegen/controllers.py TELEMETRY "
                  f"and {proto_render.source_name(model)} (spec hash {model.spec_hash_hex}). "
                  "Do not edit. */")
    manifest_hash = hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]
    banner = (f"/* GENERATED by codegen/firmware.py from codegen/robot.toml (robot digest "
              f"{cfg['robot_digest']}, manifest {manifest_hash}). Do not edit. */")
    env = _env()
    for tpl, name in (("balbot_config.h.j2", "balbot_config.h"),
                      ("balbot_params.c.j2", "balbot_params.c")):
        p = outdir / name
        p.write_text(env.get_template(tpl).render(banner=banner, **cfg))
        written.append(p)
    tel = _telemetry(model)
    for tpl, name in (("balbot_status.h.j2", "balbot_status.h"),
                      ("balbot_telemetry.h.j2", "balbot_telemetry.h")):
        p = outdir / name
        p.write_text(env.get_template(tpl).render(banner=tel_banner, **tel))
        written.append(p)
    for name in _CORE_FILES:
        written.append(_copy(CORE_DIR / name, outdir / name))
    (outdir / "manifest.json").write_text(json.dumps(
        {"robot_digest": cfg["robot_digest"], "manifest": manifest_hash,
         "files": {p.name: _sha(p) for p in written}}, indent=1, sort_keys=True) + "\n")
    return written


def _copy(src: Path, dst: Path) -> Path:
    """Copy a hand-written source, stamped with where it came from."""
    rel = src.relative_to(ROOT)
    text = src.read_text()
    stamp = f"/* COPIED by codegen/firmware.py from {rel} (sha256 {_sha(src)}): edit that. */\n"
    dst.write_text(stamp + text)
    return dst


def render_sketch(robot: Robot, outdir: Path | str,
                  blocks: dict[str, ca.Function] | None = None) -> Path:
    """Render the Arduino sketch folder ``outdir/balbot`` (balbot.ino + src/). Returns it."""
    sketch = Path(outdir) / "balbot"
    src = sketch / "src"
    if sketch.exists():
        shutil.rmtree(sketch)  # never leave a stale generated file behind
    generate_core(robot, src, blocks)
    for name in _OPENCR_FILES:
        _copy(OPENCR_DIR / name, src / name)
    banner = (f"// GENERATED by codegen/firmware.py from codegen/robot.toml (robot digest "
              f"{robot.digest()}). Do not edit.")
    ids = {"wheel_l": int(robot["wheel_id_left"]), "wheel_r": int(robot["wheel_id_right"]),
           "knee_l": int(robot["knee_id_left"]), "knee_r": int(robot["knee_id_right"])}
    (sketch / "balbot.ino").write_text(_env().get_template("balbot.ino.j2").render(
        banner=banner, ids=ids, dxl_baud=int(robot["dxl_baud"]),
        control_rate_hz=int(robot["control_rate_hz"])))
    return sketch
