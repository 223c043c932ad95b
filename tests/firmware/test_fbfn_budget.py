"""Issue 18's instruction budget: the FBFN compensation may add at most 1,000 instructions to
control_step on the Cortex-M7. The fbfn block alone (its whole graph: memberships, estimate,
twelve weight updates) runs bare-metal under QEMU (-icount, as tests/bench measures
control_step) below that; composing it into control_step adds a few selects on top."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from balbot.codegen import robot as robot_description
from balbot.codegen.firmware import build_blocks

from tests.codegen.sampling import sample_inputs
from tests.firmware import pil
from tests.firmware.build import require_tool

pytestmark = pytest.mark.target


def test_the_fbfn_block_costs_under_a_thousand_instructions(tmp_path: Path) -> None:
    require_tool("arm-none-eabi-gcc")
    require_tool(pil.QEMU)
    robot = robot_description.load()
    f = build_blocks(robot)["fbfn"]
    ins = sample_inputs(f, robot, 30, np.random.default_rng(18))
    cases = {"fbfn": [[x[k] for x in ins] for k in range(30)]}
    res = pil.run(pil.build_blocks_image([f], cases, tmp_path / "pil", "soft"))
    mean, worst = res.instructions("fbfn")
    print(f"fbfn block: mean {mean:.0f}, worst {worst:.0f} instructions")
    assert worst < 1000, (mean, worst)
