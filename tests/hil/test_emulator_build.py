"""The emulator runs the firmware itself: the rendered sketch's sources compiled natively
against the emulation HAL (as PX4/ArduPilot SITL), under ASan + UBSan too, and fuzzed."""

from __future__ import annotations

import hashlib
import json
import random
import struct
import subprocess
from pathlib import Path

import pytest
from balbot.codegen.firmware import render_sketch
from balbot.codegen.robot import load
from balbot.common import protocol as P
from balbot.hil.build import EmuBuild, build_emulator

from tests.firmware.build import require_tool
from tests.hil.harness import BOOT_S, BOOT_US

pytestmark = pytest.mark.hil


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_the_emulator_compiles_exactly_the_sketchs_sources_but_the_board_layer(
        emu_build: EmuBuild, tmp_path: Path) -> None:
    sketch = render_sketch(load(), tmp_path)           # what `balbot gen` / `make flash` use
    src = sketch / "src"
    board = {p.name for p in src.iterdir() if "opencr" in p.name}
    assert board, "the sketch has an OpenCR layer the emulator replaces"
    portable = {f"src/{p.name}": _sha(p) for p in src.iterdir()
                if p.suffix in (".c", ".h") and p.name not in board}
    assert portable == emu_build.firmware_inputs
    assert {k for k in portable if k.endswith(".c")} >= {"src/balbot.c", "src/link.c"}
    # and every one of them is an input of the library that was built
    built = {_sha(Path(p)) for p in emu_build.inputs}
    assert set(portable.values()) <= built


def test_the_emulator_library_holds_the_compiled_firmware(emu_build: EmuBuild) -> None:
    out = subprocess.run(["nm", "-D", "--defined-only", str(emu_build.path)],
                         capture_output=True, text=True, check=True).stdout
    for sym in ("balbot_poll", "balbot_init", "balbot_link_poll", "balbot_balance_smc",
                "balbot_parser_feed", "balbot_plant_step", "hal_motors_read", "emu_run_until"):
        assert f" {sym}\n" in out, sym


def _script(path: Path) -> None:
    """Host bytes at robot times: handshake, balance, teleop setpoints, garbage, bad CRCs."""
    rng = random.Random(5)
    recs: list[tuple[int, bytes]] = []
    seq = 0

    def add(t_s: float, data: bytes) -> None:  # from the firmware's start (after begin())
        recs.append((int((BOOT_S + t_s) * 1e6), data))

    def msg(m: object) -> bytes:
        nonlocal seq
        seq = (seq + 1) & 0xFF
        return P.encode(m, seq)

    add(0.05, b"\x00" + msg(P.HelloMsg(protocol_version=P.PROTOCOL_VERSION,
                                       spec_hash=P.SPEC_HASH)))
    add(0.1, msg(P.ModeMsg(mode=P.Mode.BALANCE, controller=0)))
    add(0.5, msg(P.ModeMsg(mode=P.Mode.TELEOP, controller=0)))
    add(0.51, msg(P.ParamListMsg(start=0)))
    for k in range(150):
        t = 0.52 + 0.02 * k
        add(t, msg(P.SetpointMsg(v=0.15, w=0.3, knee_height=0.0)))
        if k % 5 == 0:
            add(t + 0.001, bytes(rng.randrange(256) for _ in range(rng.randrange(1, 400))))
            add(t + 0.002, P.cobs_encode(bytes(rng.randrange(256) for _ in range(300))) + b"\0")
    with open(path, "wb") as f:
        for t, data in recs:
            f.write(struct.pack("<QI", t, len(data)) + data)


@pytest.mark.timeout(600)  # a sanitized build of the whole firmware + plant
def test_the_firmware_runs_clean_under_address_and_undefined_behaviour_sanitizers(
        tmp_path: Path) -> None:
    b = build_emulator(kind="selftest", sanitize=True)
    script, tx = tmp_path / "script.bin", tmp_path / "tx.bin"
    _script(script)
    push = f"1,{BOOT_US + 3_000_000},5,0.1"       # EMU_F_PUSH 3 s in: 5 N for 0.1 s
    r = subprocess.run([str(b.path), str(script), str(tx), str(BOOT_S + 4.0), "3", push],
                       capture_output=True, text=True, timeout=300,
                       env={"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=1",
                            "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1"})
    assert r.returncode == 0, r.stderr[-3000:]
    assert "runtime error" not in r.stderr and "Sanitizer" not in r.stderr, r.stderr[-3000:]
    out = json.loads(r.stdout)
    assert out["t_us"] >= BOOT_US + 4_000_000 and out["max_abs_pitch"] < 0.2
    dec = P.Decoder()
    frames = list(dec.feed(tx.read_bytes()))
    tel = [f.msg for f in frames if f.msg.NAME == "telemetry"]
    assert len(tel) >= 190 and dec.stats.crc_errors == 0
    assert tel[-1].mode == P.Mode.TELEOP and tel[-1].crc_errors + tel[-1].rx_dropped > 0


@pytest.mark.timeout(600)  # builds the fuzz target, then fuzz(timeout_s=300)
def test_a_short_bounded_fuzz_run_of_the_frame_parser_finds_no_crash(tmp_path: Path) -> None:
    from balbot.hil.build import clang_major, fuzzer_runtime
    from balbot.hil.fuzz import fuzz

    clang = require_tool("clang")
    if fuzzer_runtime(clang) is None:  # a skip locally, a failure in CI (tests/conftest.py)
        pytest.skip(f"clang has no libFuzzer runtime: apt-get install "
                    f"libclang-rt-{clang_major(clang)}-dev (see .ci/run)")
    res = fuzz(runs=3000, out=tmp_path, timeout_s=300)
    assert res.exit_code == 0 and res.crashes == 0, res.tail
    assert res.executions >= 3000


@pytest.mark.parametrize(("code", "crash_file", "crashes", "rc"),
                         [(0, False, 0, 0), (1, False, 1, 1), (1, True, 1, 1)])
def test_fuzz_counts_a_failing_fuzzer_even_without_a_crash_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, code: int, crash_file: bool,
        crashes: int, rc: int) -> None:
    """libFuzzer exits non-zero without a crash-* artefact on an out-of-memory, a leak, a
    timeout (oom-/leak-/timeout- files) or when it cannot start at all: that is a failed
    fuzz run, not a clean one. A stand-in fuzzer (a shell script) exits with ``code``."""
    import balbot.hil.build as build
    from balbot.hil.fuzz import main

    out = tmp_path / "out"
    fake = tmp_path / "fuzz_link"
    touch = f'touch "{out}/crash-0001"\n' if crash_file else ""
    fake.write_text(f"#!/bin/sh\necho 'Done 7 runs in 0 second(s)'\n{touch}exit {code}\n")
    fake.chmod(0o755)
    monkeypatch.setattr(build, "build_emulator", lambda **_k: EmuBuild(fake, "fuzz", False))
    assert main(["--runs", "7", "--out", str(out)]) == rc
    summary = json.loads((out / "fuzz.json").read_text())
    assert (summary["crashes"], summary["exit_code"], summary["executions"]) == (crashes, code, 7)
