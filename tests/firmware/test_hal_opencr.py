"""The OpenCR layer compiled natively (g++, -Werror, ASan/UBSan) against the stand-in headers
in tests/firmware/opencr_api/ (kept equal to the real core's by test_opencr_core.py):
- its IMU freshness logic with scripted millis()/cIMU::update() (test_hal_opencr_imu.cpp);
- its bus, IMU and USB use against a behavioural model of the core, IMU library and
  DynamixelSDK (opencr_model.cpp; test_hal_opencr_bus.cpp): IDs and left/right mapping,
  signs, the power-up timing, EEPROM read-before-write, velocity gains, all-or-nothing USB.
A mutation test shows swapped left/right goals or a flipped sign in hal_opencr.cpp fail."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from balbot.codegen import firmware
from balbot.codegen import robot as robot_description
from balbot.codegen.firmware import OPENCR_DIR

from tests.firmware.build import HERE, WARNINGS, compile_c, generate, require_tool
from tests.firmware.target import OPENCR_API
from tests.firmware.test_core import SANITIZE

C = HERE / "c"


def test_a_stalled_or_frozen_imu_is_reported_not_ready(tmp_path: Path) -> None:
    cxx = require_tool("g++")
    gen = tmp_path / "gen"
    generate(gen)
    exe = tmp_path / "test_hal_opencr_imu"
    compile_c([cxx, "-std=gnu++11", "-g", "-O1", *WARNINGS, *SANITIZE, "-fno-exceptions",
               "-fno-rtti", f"-I{OPENCR_API}", f"-I{OPENCR_DIR}", f"-I{gen}",
               str(OPENCR_DIR / "hal_opencr.cpp"), str(C / "test_hal_opencr_imu.cpp"),
               "-o", str(exe)])
    r = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def run_bus_test(tmp_path: Path, hal_source: Path) -> subprocess.CompletedProcess[str]:
    cxx = require_tool("g++")
    gen = tmp_path / "gen"
    # velocity gains unlike the servo's defaults (100, 1920), so a write is visible
    robot = robot_description.load(overrides={"velocity_p_gain": 150, "velocity_i_gain": 900})
    firmware.generate_core(robot, gen)
    exe = tmp_path / "test_hal_opencr_bus"
    compile_c([cxx, "-std=gnu++11", "-g", "-O1", *WARNINGS, *SANITIZE, "-fno-exceptions",
               "-fno-rtti", f"-I{OPENCR_API}", f"-I{OPENCR_DIR}", f"-I{gen}", f"-I{C}",
               str(hal_source), str(C / "opencr_model.cpp"), str(C / "test_hal_opencr_bus.cpp"),
               "-o", str(exe)])
    return subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)


def test_the_opencr_layer_drives_the_right_servo_with_the_right_item(tmp_path: Path) -> None:
    r = run_bus_test(tmp_path, OPENCR_DIR / "hal_opencr.cpp")
    assert r.returncode == 0, r.stdout + r.stderr


MUTANTS = {
    "left/right wheel goals swapped": (
        "write_pair(ADDR_GOAL_VELOCITY, IDS[HAL_WHEEL_L], wheel_goal_velocity[0],\n"
        "                            IDS[HAL_WHEEL_R], wheel_goal_velocity[1]);",
        "write_pair(ADDR_GOAL_VELOCITY, IDS[HAL_WHEEL_L], wheel_goal_velocity[1],\n"
        "                            IDS[HAL_WHEEL_R], wheel_goal_velocity[0]);"),
    "right wheel mounting sign flipped": (
        "IDS[HAL_WHEEL_R], wheel_goal_velocity[1]);",
        "IDS[HAL_WHEEL_R], -wheel_goal_velocity[1]);"),
    "knees swapped": (
        "IDS[HAL_KNEE_L], knee_goal_position[0],",
        "IDS[HAL_KNEE_L], knee_goal_position[1],"),
    "EEPROM written without reading": (
        "have == want)\n    return true;", "have == want && false)\n    return true;"),
    "torque left on before the EEPROM items": (
        "packet->write1ByteTxRx(port, IDS[i], ADDR_TORQUE_ENABLE, 0, &err);", "(void)err;"),
    "bus used before setBaudRate": (
        "bus_ok = port->openPort() && port->setBaudRate(BALBOT_DXL_BAUD);",
        "bus_ok = true;"),
    "micros() wrap not extended": (
        "if (now < last) high += (uint64_t)1 << 32;", "if (now < last) high += 0u;"),
    "pitch and roll swapped": (
        "out->rpy_deg[i] = imu.rpy[i];", "out->rpy_deg[i] = imu.rpy[i == 2 ? 2 : 1 - i];"),
}


@pytest.mark.parametrize("name", sorted(MUTANTS))
def test_a_broken_opencr_layer_fails_the_bus_test(name: str, tmp_path: Path) -> None:
    old, new = MUTANTS[name]
    src = (OPENCR_DIR / "hal_opencr.cpp").read_text()
    assert old in src, name
    mutant = tmp_path / "hal_opencr.cpp"
    mutant.write_text(src.replace(old, new))
    r = run_bus_test(tmp_path, mutant)
    assert r.returncode != 0, f"{name}: the bus test did not notice\n{r.stderr}"
