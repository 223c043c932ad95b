"""The plant's true state as the simulator, the emulator's truth socket, the recordings and
Foxglove carry it: names in order, with units. The plant builds its ``truth`` output in this
order (hil/plant), the emulator's C record holds EMU_TRUTH_N of them (checked when the
emulator is built, hil/build.py)."""

from __future__ import annotations

__all__ = ["TRUTH", "TRUTH_UNITS"]

TRUTH_UNITS: dict[str, str] = {"x": "m", "y": "m", "yaw": "rad", "pitch": "rad",
                               "roll": "rad", "v": "m/s", "yaw_rate": "rad/s",
                               "pitch_rate": "rad/s"}
TRUTH: tuple[str, ...] = tuple(TRUTH_UNITS)
