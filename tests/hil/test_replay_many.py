"""Replayer.run_many (hil/replay.py): plants replayed side by side in one mapped call per
control period give each what it gives alone, whatever its neighbours and their latencies
(whole periods of delay and plant steps within one, mixed in one batch)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from balbot.codegen.robot import load
from balbot.hil.replay import COLUMNS, Recording, Replayer


def _recording(n: int = 240) -> Recording:
    """A synthetic run at 200 Hz: a speed step, then a yaw-rate step, knees raised."""
    t = np.arange(n) / 200.0
    cols = {c: np.zeros(n) for c in COLUMNS}
    cols["v_ref"][40:] = np.minimum(0.1, 0.5 * (t[40:] - t[40]))
    cols["w_ref"][150:] = 0.3
    knee = np.where(t > 0.6, 0.01, 0.0)
    return Recording(Path("synthetic"), t, cols, np.ones(n, bool), knee)


def test_side_by_side_is_alone() -> None:
    rp = Replayer(_recording(), nominal=load())
    plants = [{"actuation_latency": 0.012, "body_mass": 3.0},     # 2 periods + 2 steps
              {"actuation_latency": 0.003},                        # within the period
              {"actuation_latency": 0.005, "com_height": 0.27}]    # exactly one period
    alone = [rp.run(v) for v in plants]
    for order in ((0, 1, 2), (2, 0, 1)):
        many = rp.run_many([plants[i] for i in order])
        for i, out in zip(order, many, strict=True):
            assert set(out) == set(alone[i])
            for c, v in out.items():
                assert np.array_equal(v, alone[i][c], equal_nan=True), (i, c)
    # the latencies differ in what they do (not one plant three times)
    assert not np.array_equal(alone[0]["truth_pitch"], alone[1]["truth_pitch"])
