"""SMC + FBFN (codegen/fbfn.py) against the fixed SMC and the LQR (issue 18), in `balbot sim`:

- fbfn_payload_rms_ratio: RMS true position error after a 1.5 kg payload 0.15 m above the
  axle is added at t = 10 s on the circle (25 s run), FBFN / SMC;
- fbfn_ramp_speed_error_ratio: mean |true speed - v_r| over 10-30 s on the line up a 5 deg
  ramp (started at rest on it), FBFN / SMC;
- fbfn_chattering_ratio: wheel goals' energy >= 10 Hz on the nominal circle (20 s), FBFN / SMC;
- fbfn_weight_norm_max: the largest |weight| over a 600 s nominal circle;
- control_step_instructions_fbfn: control_step on the Cortex-M7 (PIL, as bench_firmware)
  with `controller` 2 in every sample.

Writes build/controller_comparison_fbfn.md (bench_sim puts it into
build/controller_comparison.md): the three controllers on these scenarios (plus low ground
friction, a patch of floor with less, and a CoM moved by the knees) and on the paper's four
simulations."""

from __future__ import annotations

import shutil
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from balbot.common.truth_layout import TRUTH
from balbot.hil.sim import SimConfig, simulate

from tests.sim.test_fbfn_scenarios import PAYLOAD, hf_energy

CTRLS = ("smc", "fbfn", "lqr")
# label -> SimConfig keywords
SCENARIOS: dict[str, dict] = {
    "payload 1.5 kg @ 0.15 m at 10 s, circle": dict(trajectory="circle", duration=25.0,
                                                   faults=(PAYLOAD,)),
    "ramp 5 deg, line": dict(trajectory="line", duration=30.0,
                             plant_overrides={"ground_slope_deg": 5.0}),
    "circle, ground mu 0.3": dict(trajectory="circle", duration=30.0,
                                  plant_overrides={"ground_mu": 0.3}),
    "circle, patch mu 0.1 on x 0..0.3 m": dict(
        trajectory="circle", duration=30.0,
        plant_overrides={"ground_patch_mu": 0.1, "ground_patch_x": 0.0,
                         "ground_patch_length": 0.3}),
    "knees +3 cm at 10 s (CoM up), circle": dict(trajectory="circle", duration=25.0,
                                                 faults=("knees:height=0.03,at=10",)),
    "nominal circle": dict(trajectory="circle", duration=20.0),
    # the paper's four simulations (section IV)
    "paper: yaw-rate step 0 -> 0.5 rad/s": dict(trajectory="yaw-step", duration=6.0, step=0.5),
    "paper: speed step 0 -> 0.25 m/s": dict(trajectory="speed-step", duration=6.0, step=0.25),
    "paper: line": dict(trajectory="line", duration=30.0),
    "paper: circle": dict(trajectory="circle", duration=30.0),
}


def _one(job: tuple[str, str]) -> tuple[str, str, dict]:
    label, ctrl = job
    r = simulate(SimConfig(controller=ctrl, **SCENARIOS[label]))
    t = r.t
    e = np.hypot(r.truth[:, 0] - r.ref[:, 0], r.truth[:, 1] - r.ref[:, 1])
    v = r.truth[:, TRUTH.index("v")]
    out = {"fell": bool(r.metrics["fell"]), "max_pitch_deg": r.metrics["max_pitch_deg"],
           "chatter": hf_energy(r.goal, t), "w_max": float(r.column("fbfn_w").max())}
    if np.isfinite(e).all():
        after = t >= 10.0
        out["rms_after_10s_m"] = float(np.sqrt(np.mean(e[after] ** 2))) if after.any() else \
            float("nan")
        out["final_position_error_m"] = r.metrics["final_position_error_m"]
    if "ramp" in label:
        w = (t >= 10.0) & (t < 30.0)
        out["speed_error_10_30s"] = float(np.mean(np.abs(v[w] - 0.25)))
    for k in ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error"):
        if k in r.metrics:
            out[k] = r.metrics[k]
    return label, ctrl, out


def _weights_long() -> float:
    r = simulate(SimConfig(controller="fbfn", trajectory="circle", duration=600.0))
    return float(r.column("fbfn_w").max())


def _instructions() -> int | None:
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm"):
        if shutil.which(tool) is None:
            return None
    from balbot.codegen import robot as robot_description
    from balbot.codegen.firmware import build_blocks

    from tests.codegen.sampling import sample_inputs
    from tests.firmware import pil

    robot = robot_description.load()
    step = build_blocks(robot)["control_step"]
    ins = sample_inputs(step, robot, 50, np.random.default_rng(2026))
    ctrl = [p.name for p in robot.tunables()].index("controller")
    ins[step.index_in("params")][:, ctrl] = 2.0
    cases = {"control_step": [[x[k] for x in ins] for k in range(50)]}
    with tempfile.TemporaryDirectory(prefix="balbot-bench-") as tmp:
        res = pil.run(pil.build_blocks_image([step], cases, Path(tmp) / "pil", "soft"))
        return round(res.instructions("control_step")[0])


def _cell(m: dict, key: str, scale: float = 1.0, fmt: str = "{:.2f}") -> str:
    v = m.get(key)
    if v is None or not np.isfinite(v):
        return "-"
    return fmt.format(v * scale)


def run() -> dict[str, float | int]:
    jobs = [(label, c) for label in SCENARIOS for c in CTRLS]
    with ProcessPoolExecutor(2) as ex:
        long_w = ex.submit(_weights_long)
        results = list(ex.map(_one, jobs))
        w_max = long_w.result()
    res = {(label, c): m for label, c, m in results}
    pay, ramp, nom = list(SCENARIOS)[:2] + ["nominal circle"]
    out: dict[str, float | int] = {
        "fbfn_payload_rms_ratio": round(res[(pay, "fbfn")]["rms_after_10s_m"]
                                        / res[(pay, "smc")]["rms_after_10s_m"], 3),
        "fbfn_ramp_speed_error_ratio": round(res[(ramp, "fbfn")]["speed_error_10_30s"]
                                             / res[(ramp, "smc")]["speed_error_10_30s"], 3),
        "fbfn_chattering_ratio": round(res[(nom, "fbfn")]["chatter"]
                                       / res[(nom, "smc")]["chatter"], 3),
        "fbfn_weight_norm_max": round(w_max, 4),
    }
    n = _instructions()
    if n is not None:
        out["control_step_instructions_fbfn"] = n
    rows = ["| scenario | " + " | ".join(
        f"{c.upper()} {h}" for h in ("RMS err. after 10 s [mm]", "max pitch [deg]",
                                     "chatter >=10 Hz") for c in CTRLS) + " |",
        "|---|" + "---|" * 9]
    for label in SCENARIOS:
        ms = [res[(label, c)] for c in CTRLS]
        cells = [("fell" if m["fell"] else _cell(m, "rms_after_10s_m", 1000)) for m in ms]
        cells += [_cell(m, "max_pitch_deg", fmt="{:.1f}") for m in ms]
        cells += [_cell(m, "chatter", fmt="{:.3f}") for m in ms]
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    steps = ["| paper step | " + " | ".join(f"{c.upper()} rise / settle [s], overshoot [%]"
                                             for c in CTRLS) + " |", "|---|---|---|---|"]
    for label in SCENARIOS:
        if "step" in label:
            steps.append(f"| {label} | " + " | ".join(
                f"{_cell(res[(label, c)], 'rise_time_s')} / "
                f"{_cell(res[(label, c)], 'settling_time_s')}, "
                f"{_cell(res[(label, c)], 'overshoot_pct', fmt='{:.1f}')}" for c in CTRLS)
                + " |")
    report = Path("build/controller_comparison_fbfn.md")
    report.parent.mkdir(parents=True, exist_ok=True)
    report.write_text(
        "# Fixed SMC, SMC + FBFN, LQR (`balbot sim`, nominal controllers)\n\n"
        "RMS true position error from t = 10 s to the end (the step runs have no reference: "
        "-); chatter: mean-square of the wheel goals' content >= 10 Hz after 5 s "
        "(goal units^2). Ramp: mean |speed error| 10-30 s "
        + " / ".join(f"{c.upper()} {1000 * res[(ramp, c)]['speed_error_10_30s']:.2f}"
                     for c in CTRLS) + " mm/s.\n\n"
        + "\n".join(rows) + "\n\n" + "\n".join(steps) + "\n\n"
        + "".join(f"- {k}: {v}\n" for k, v in out.items()))
    print(report.read_text())
    return out
