"""Issue 20's identification figures on the CI case (tests/hil/ident_case.py):
identify_s (wall time of `balbot identify` on the experiment's recording),
identify_max_rel_error (the largest |identified / hidden - 1| of com_height, body_mass,
body_iyy, viscous_friction), replay_rms_pitch_deg (replay with the identified robot)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from balbot.hil.build import build_emulator

from tests.hil import ident_case as case


def run() -> dict[str, float]:
    lib = build_emulator().path
    with tempfile.TemporaryDirectory() as td:
        rec, out = Path(td) / "run.mcap", Path(td) / "robot-id.toml"
        r = case.record(lib, rec)
        if r.returncode != 0:
            raise RuntimeError(r.stderr)
        t0 = time.perf_counter()
        ident = case.identify(rec, out)
        wall = time.perf_counter() - t0
        err = case.rel_errors(ident["values"])
        fitted = case.replay(rec, "--plant-file", str(out))
        nominal = case.replay(rec)
    return {"identify_s": round(wall, 1),
            "identify_max_rel_error": round(max(err[n] for n in (
                "com_height", "body_mass", "body_iyy", "viscous_friction")), 4),
            "identify_latency_error_ms": round(1e3 * err["actuation_latency"], 2),
            "replay_rms_pitch_deg": round(fitted["rms_pitch_deg"], 4),
            "replay_rms_v_cm_per_s": round(fitted["rms_v_cm_per_s"], 3),
            "replay_nominal_rms_pitch_deg": round(nominal["rms_pitch_deg"], 4)}
