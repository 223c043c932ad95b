"""Target checks (`make target-check`, marker `target`): the sketch cross-compiles with the
OpenCR flags and -Werror, the control path uses no double precision, the OpenCR layer
compiles against the OpenCR API declarations, and the generated blocks run bare-metal on a
Cortex-M7 (QEMU mps2-an500) with the same results as CasADi.

Locally these skip when arm-none-eabi-gcc / qemu-system-arm are missing; with CI=true they
fail instead."""

from __future__ import annotations

import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from balbot.codegen import robot as robot_description
from balbot.codegen.firmware import CONTROL_PATH_SOURCES, build_blocks

from tests.codegen.equivalence import Reference, check
from tests.codegen.sampling import ROUNDED_OUTPUTS, sample_inputs
from tests.firmware import pil
from tests.firmware.build import ARM_CXX, ARM_FLAGS, WARNINGS, compile_c, generate, require_tool
from tests.firmware.target import OPENCR_API, SketchBuild, build_sketch, double_helpers, size

pytestmark = pytest.mark.target


@pytest.fixture(scope="module")
def arm_toolchain() -> None:
    require_tool("arm-none-eabi-gcc")
    require_tool("arm-none-eabi-g++")


@pytest.fixture(scope="module")
def qemu() -> None:
    require_tool(pil.QEMU)


@pytest.fixture(scope="module")
def sketch_build(arm_toolchain: None, tmp_path_factory: pytest.TempPathFactory) -> SketchBuild:
    return build_sketch(tmp_path_factory.mktemp("sketch"), link=True)


def test_every_sketch_source_cross_compiles_with_the_opencr_flags(
        sketch_build: SketchBuild) -> None:
    names = set(sketch_build.objects)
    assert {"balbot.c", "link.c", "balbot_blocks.c", "balbot_params.c", "balbot_proto.c",
            "hal_opencr.cpp", "balbot.ino"} <= names
    assert sketch_build.elf is not None and sketch_build.elf.stat().st_size > 0


def test_the_sketch_also_builds_with_the_opencr_cores_own_standards(
        arm_toolchain: None, tmp_path: Path) -> None:
    b = build_sketch(tmp_path, c_std="gnu99", cxx_std="gnu++98")
    assert "hal_opencr.cpp" in b.objects and "balbot.c" in b.objects


def test_no_double_precision_helper_on_the_control_path(sketch_build: SketchBuild) -> None:
    for name in CONTROL_PATH_SOURCES:
        assert double_helpers(sketch_build.objects[name]) == [], name
    # nor anywhere else in the core
    for name in ("link.c", "balbot_proto.c"):
        assert double_helpers(sketch_build.objects[name]) == [], name


def test_the_double_helper_scan_finds_double_math(arm_toolchain: None, tmp_path: Path) -> None:
    c = tmp_path / "d.c"
    c.write_text("#include <math.h>\nfloat f(float x) { return (float)sin(x) * 0.5f; }\n"
                 "double g(double a, double b) { return a * b; }\n")
    o = tmp_path / "d.o"
    compile_c(["arm-none-eabi-gcc", *ARM_FLAGS, "-c", str(c), "-o", str(o)])
    found = set(double_helpers(o))
    assert {"sin", "__aeabi_dmul"} <= found


def test_the_core_also_compiles_as_cxx11_for_the_target(arm_toolchain: None,
                                                        tmp_path: Path) -> None:
    gen = tmp_path / "gen"
    for src in generate(gen):
        compile_c([ARM_CXX, "-x", "c++", "-std=gnu++11", *ARM_FLAGS, *WARNINGS,
                   "-Wno-missing-field-initializers", f"-I{gen}", "-c", str(src), "-o",
                   str(tmp_path / (src.name + ".o"))])


def test_the_min_max_guard_around_dynamixelsdk_is_what_makes_it_compile(
        sketch_build: SketchBuild, tmp_path: Path) -> None:
    src = sketch_build.sketch / "src" / "hal_opencr.cpp"
    unguarded = tmp_path / "hal_unguarded.cpp"
    unguarded.write_text(src.read_text().replace('#include "dynamixel_sdk_guarded.h"',
                                                 "#include <DynamixelSDK.h>"))
    assert unguarded.read_text() != src.read_text()
    r = subprocess.run([ARM_CXX, "-std=gnu++11", *ARM_FLAGS, f"-I{OPENCR_API}",
                        f"-I{src.parent}", "-c", str(unguarded), "-o", str(tmp_path / "u.o")],
                       capture_output=True, text=True)
    assert r.returncode != 0 and ("min" in r.stderr or "max" in r.stderr)


# The OpenCR board as its Arduino core 1.5.3 declares it (boards.txt): a sketch may take
# OpenCR.upload.flash.maximum_size=786432 (768 KiB) of flash and
# OpenCR.upload.ram.maximum_size=256788 bytes of RAM (not the STM32F746's 1 MB / 320 KB).
OPENCR_FLASH_BYTES = 786_432
OPENCR_RAM_BYTES = 256_788
# What balbot's own code may take of that (the OpenCR core, USB stack and DynamixelSDK need
# the rest): measured 24,720 B flash and 1,688 B RAM (Dec 2026); 37,428 B and 1,920 B after
# issue 18's FBFN block and issue 22's servo set-up, reboot and bus defences (merged; the
# share of each not measured apart); a budget of about 1.3x and 2.1x. Growing past it is a
# decision: raise the budget here with the new measurement.
BALBOT_FLASH_BUDGET = 48 * 1024
BALBOT_RAM_BUDGET = 4 * 1024


def test_the_sketch_fits_the_opencr_and_its_budget(sketch_build: SketchBuild) -> None:
    assert sketch_build.elf is not None
    flash, ram = size(sketch_build.elf)
    assert 0 < flash <= OPENCR_FLASH_BYTES and 0 < ram <= OPENCR_RAM_BYTES
    assert flash <= BALBOT_FLASH_BUDGET, f"flash {flash} B > budget {BALBOT_FLASH_BUDGET} B"
    assert ram <= BALBOT_RAM_BUDGET, f"RAM {ram} B > budget {BALBOT_RAM_BUDGET} B"


# ---- processor in the loop -----------------------------------------------------------

N_PIL = 25


@pytest.fixture(scope="module")
def pil_run(arm_toolchain: None, qemu: None, tmp_path_factory: pytest.TempPathFactory
            ) -> tuple[dict[str, ca.Function], dict[str, list[list[np.ndarray]]], pil.PilResult]:
    robot = robot_description.load()
    blocks = build_blocks(robot)
    rng = np.random.default_rng(11)
    cases = {}
    for name, f in blocks.items():
        ins = sample_inputs(f, robot, N_PIL, rng)
        cases[name] = [[x[k] for x in ins] for k in range(N_PIL)]
    elf = pil.build_blocks_image(list(blocks.values()), cases, tmp_path_factory.mktemp("pil"))
    return blocks, cases, pil.run(elf)


def test_systick_counts_40_instructions_per_tick_under_icount(pil_run) -> None:
    _, _, res = pil_run
    assert res.instructions_per_tick == pytest.approx(pil.INSTRUCTIONS_PER_TICK, rel=1e-3)


def test_generated_blocks_on_the_cortex_m7_match_casadi(pil_run) -> None:
    blocks, cases, res = pil_run
    robot = robot_description.load()
    for name, f in blocks.items():
        rows = res.outputs[name]
        assert len(rows) == N_PIL, name
        ins = [np.stack([c[i] for c in cases[name]]) for i in range(f.n_in())]
        ref, sens = Reference(f)(ins)
        scale = [np.max(np.abs(r), axis=0) for r in Reference(f)(
            sample_inputs(f, robot, 200, np.random.default_rng(8)))[0]]
        got = [np.stack([row[j] for row in rows]) for j in range(f.n_out())]
        bad = check(f, got, ref, sens, {o for b, o in ROUNDED_OUTPUTS if b == name}, scale)
        assert not bad, "\n".join(bad[:10])


def test_the_whole_core_runs_control_steps_on_the_cortex_m7(arm_toolchain: None, qemu: None,
                                                           tmp_path: Path) -> None:
    gen = tmp_path / "gen"
    srcs = generate(gen)
    res = pil.run(pil.build_core_image(srcs, gen, tmp_path / "core"))
    assert len(res.ticks["core_step"]) == 400
    assert "W on" in res.stdout
