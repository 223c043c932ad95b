"""Host C unit tests of the firmware core (tests/firmware/c/test_core.c) against a fake HAL,
compiled natively with -Wall -Wextra -Werror and AddressSanitizer + UBSan."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from tests.codegen.cnative import cc
from tests.firmware.build import HERE, WARNINGS, compile_c, generate

C_TESTS = re.findall(r"^\s*T\((\w+)\),", (HERE / "c" / "test_core.c").read_text(), re.M)
SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer"]


@pytest.fixture(scope="module")
def test_binary(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("core")
    sources = generate(out / "gen")
    exe = out / "test_core"
    compile_c([cc(), "-std=gnu11", "-g", "-O1", *WARNINGS, *SANITIZE, "-I", str(out / "gen"),
               "-I", str(HERE / "c"), *map(str, sources), str(HERE / "c" / "fake_hal.c"),
               str(HERE / "c" / "test_core.c"), "-o", str(exe), "-lm"])
    return exe


def test_the_c_test_list_is_what_the_binary_runs(test_binary: Path) -> None:
    listed = subprocess.run([str(test_binary), "--list"], capture_output=True, text=True,
                            check=True).stdout.split()
    assert listed == C_TESTS and len(C_TESTS) >= 15


@pytest.mark.parametrize("name", C_TESTS)
def test_core(name: str, test_binary: Path) -> None:
    r = subprocess.run([str(test_binary), name], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
