"""Issue 23: a new telemetry value is added in two places only, codegen/controllers.py
(TELEMETRY and the control_step output that computes it) and codegen/protocol.toml (the
telemetry field); the status struct, the copy out of control_step and the link's message
fill are generated. Here `tilt_deg` (pitch in degrees) is added that way, through the
generator API (TELEMETRY extended, control_step wrapped, a spec copy with the field), and
the generated core must compile -Werror and put the value on the wire."""

from __future__ import annotations

import math
import re
import subprocess
from pathlib import Path
from typing import Any

import casadi as ca
import pytest
from balbot.codegen import controllers, firmware
from balbot.codegen import protocol as proto
from balbot.codegen.protocol import emit_py
from balbot.codegen.robot import load as load_robot
from balbot.common import protocol as P

from tests.codegen.cnative import cc
from tests.firmware.build import HERE, WARNINGS, compile_c

NEW = "tilt_deg"
ROBOT = load_robot()


def _with_tilt_deg(step: ca.Function) -> ca.Function:
    """control_step with one more telemetry output: pitch (rad) in degrees."""
    xs = step.sx_in()
    outs = step.call(xs)
    tel = outs[step.index_out("telemetry")]
    outs[step.index_out("telemetry")] = ca.vertcat(
        tel, tel[controllers.TELEMETRY.index("pitch")] * (180.0 / math.pi))
    return ca.Function("control_step", xs, outs, step.name_in(), step.name_out())


def _spec_with_tilt_deg(tmp: Path) -> Path:
    text = proto.SPEC_PATH.read_text()
    last = '  { name = "setpoint_age_ms", type = "u16", unit = "ms" },\n'
    assert text.count(last) == 1
    path = tmp / "protocol.toml"
    path.write_text(text.replace(
        last, last + f'  {{ name = "{NEW}", type = "f32", unit = "deg" }},\n'))
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path]:
    tmp = tmp_path_factory.mktemp("tel_extra")
    blocks = dict(firmware.build_blocks(ROBOT))
    blocks["control_step"] = _with_tilt_deg(blocks["control_step"])
    spec = _spec_with_tilt_deg(tmp)
    mp = pytest.MonkeyPatch()
    mp.setattr(controllers, "TELEMETRY", [*controllers.TELEMETRY, NEW])
    try:
        paths = firmware.generate_core(ROBOT, tmp / "gen", blocks=blocks, spec=spec)
    finally:
        mp.undo()
    exe = tmp / "telemetry_extra"
    compile_c([cc(), "-std=gnu11", "-O1", *WARNINGS, "-I", str(tmp / "gen"),
               "-I", str(HERE / "c"), *(str(p) for p in paths if p.suffix == ".c"),
               str(HERE / "c" / "fake_hal.c"), str(HERE / "c" / "telemetry_extra.c"),
               "-o", str(exe), "-lm"])
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True,
                         timeout=120).stdout
    return out, spec


def _module(path: Path, name: str) -> Any:
    """Import a rendered message module from its file (registered: dataclasses need it)."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_only_telemetry_and_the_spec_name_the_new_value(run: tuple[str, Path]) -> None:
    """The hand-written sources say nothing about it: it reached the C by generation."""
    for name in firmware._CORE_FILES:
        # as a whole name (safety.h mentions the parameter rearm_tilt_deg)
        assert not re.search(rf"\b{NEW}\b", (firmware.CORE_DIR / name).read_text())
    assert NEW not in controllers.TELEMETRY          # the monkeypatch was undone


def test_the_new_value_reaches_status_and_wire(run: tuple[str, Path]) -> None:
    out, spec = run
    lines = dict(line.split(" ", 1) for line in out.splitlines())
    tilt, pitch = map(float, lines["status"].split())
    # the fake IMU and accelerometer both read 3 deg at rest: the estimate settles there
    assert tilt == pytest.approx(3.0, abs=0.05)
    assert tilt == pytest.approx(math.degrees(pitch), rel=1e-5)
    # the host's codec generated from the same spec copy decodes it from the robot's bytes
    model = proto.parse(spec)
    gen = _module(emit_py.generate(model, run[1].parent / "py")[0], "tests_tel_extra_proto")
    tel_id = model.by_name["telemetry"].id
    frames = [P.cobs_decode(c) for c in bytes.fromhex(lines["tx"]).split(b"\0") if c]
    tel = [gen.TelemetryMsg.unpack(f[2:-2]) for f in frames if f[0] == tel_id]
    assert len(tel) >= 20                                   # 1 s at telemetry_rate_hz
    for f in frames:                      # framed with the extended spec's CRC_EXTRA
        extra = model.by_id[f[0]].crc_extra
        assert int.from_bytes(f[-2:], "little") == P.frame_crc(f[0], f[1], f[2:-2], extra)
        assert f[0] != tel_id or len(f) == 2 + gen.TelemetryMsg.LENGTH + 2
    last = tel[-1]
    assert getattr(last, NEW) == pytest.approx(3.0, abs=0.05)
    assert getattr(last, NEW) == pytest.approx(math.degrees(last.pitch), rel=1e-5)
    assert getattr(last, NEW) == pytest.approx(tilt, rel=1e-6)
