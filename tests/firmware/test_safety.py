"""C unit tests of firmware/core/safety.c alone (tests/firmware/c/test_safety.c), compiled
natively with -Wall -Wextra -Werror and AddressSanitizer + UBSan, and with the OpenCR
core's compiler and flags."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from tests.codegen.cnative import cc
from tests.firmware.build import (
    ARM_CC,
    ARM_FLAGS,
    HERE,
    WARNINGS,
    compile_c,
    generate,
    require_tool,
)

C_TESTS = re.findall(r"^\s*T\((\w+)\),", (HERE / "c" / "test_safety.c").read_text(), re.M)
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer"]


@pytest.fixture(scope="module")
def gen(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("safety") / "gen"
    generate(out)
    return out


@pytest.fixture(scope="module")
def test_binary(gen: Path) -> Path:
    exe = gen.parent / "test_safety"
    compile_c([cc(), "-std=gnu11", "-g", "-O1", *WARNINGS, *SANITIZE, "-I", str(gen),
               str(gen / "safety.c"), str(HERE / "c" / "test_safety.c"), "-o", str(exe), "-lm"])
    return exe


def test_the_c_test_list_is_what_the_binary_runs(test_binary: Path) -> None:
    listed = subprocess.run([str(test_binary), "--list"], capture_output=True, text=True,
                            check=True).stdout.split()
    assert listed == C_TESTS and len(C_TESTS) >= 10


@pytest.mark.parametrize("name", C_TESTS)
def test_safety(name: str, test_binary: Path) -> None:
    r = subprocess.run([str(test_binary), name], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_safety_c_builds_with_the_opencr_flags(gen: Path) -> None:
    tool = require_tool(ARM_CC)
    compile_c([tool, "-std=gnu11", *ARM_FLAGS, *WARNINGS, "-I", str(gen), "-c",
               str(gen / "safety.c"), "-o", str(gen.parent / "safety.o")])
