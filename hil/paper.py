"""The paper's four simulations (section IV: yaw-rate SMC step, speed SMC step, motion
generator on the line and on the circle) on the C firmware + plant, SMC, SMC + FBFN and LQR
side by side: four figures and a table of their metrics (`balbot paper`, `make paper`).

Each run is the sweep's job for the scenario (hil/batch.py run_one, the same engine as
`balbot sweep examples/paper.toml`), run once with its time series; the rows are the
sweep's rows (run_one is a function of the job: `balbot sweep --replay` checks that).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["run_paper", "TABLE_KEYS", "CONTROLLERS"]

CONTROLLERS = ("smc", "fbfn", "lqr")
TABLE_KEYS = ("fell", "max_pitch_deg", "rise_time_s", "overshoot_pct", "settling_time_s",
              "steady_state_error", "step_max_pitch_deg", "final_speed_error",
              "final_yaw_rate_error", "final_position_error_m", "final_heading_error_deg")
_COLOUR = {"smc": "C0", "fbfn": "C2", "lqr": "C3"}


def _runs(spec: Any) -> list[tuple[Any, str, dict[str, Any]]]:
    """(scenario, controller, row with series) of robot 0 for each scenario and controller."""
    from balbot.hil.batch import run_one

    out = []
    for ctrl in CONTROLLERS:
        s = replace(spec, controllers=(ctrl,)).with_robots(1)
        jobs = s.jobs()
        if s.calibrate:             # the robot's calibrated geometry, as the sweep runs it
            from balbot.hil.sweep import calibration
            from balbot.hil.sweep.engines import InProcess

            jobs = calibration.apply(jobs, calibration.calibrations(
                jobs, InProcess(), s.time_limit_s, s.retries))
        for job in jobs:
            out.append((job.scenario, ctrl, run_one(replace(job, series=True))))
    return out


def _step_fig(sc: Any, runs: dict[str, dict[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    speed = sc.kind == "speed_step"
    q, ref, unit = ("v", "tel_v_ref", "m/s") if speed else ("yaw_rate", "tel_w_ref", "rad/s")
    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    first = next(iter(runs.values()))["series"]
    ax[0].plot(first["t"], first["setpoint"], "k--", lw=1, label="setpoint")
    for ctrl, row in runs.items():
        s, c = row["series"], _COLOUR[ctrl]
        ax[0].plot(s["tel_t"], s[ref], color=c, lw=0.8, ls=":",
                   label=f"{ctrl}: reference (rate-limited)")
        ax[0].plot(s["t"], s[q], color=c, lw=1.4,
                   label=f"{ctrl}: rise {row['rise_time_s']:.3g} s, overshoot "
                         f"{row['overshoot_pct']:.3g} %, settling {row['settling_time_s']:.3g} s")
        ax[1].plot(s["t"], np.degrees(s["pitch"]), color=c, label=ctrl)
        ax[2].plot(s["t"], s["u_left"], color=c, label=f"{ctrl} left")
        ax[2].plot(s["t"], s["u_right"], color=c, ls="--", label=f"{ctrl} right")
    ax[0].set_ylabel(f"{'speed' if speed else 'yaw rate'} (true) [{unit}]")
    ax[0].set_title(sc.name), ax[0].legend(fontsize=7, loc="lower right")
    ax[1].set_ylabel("pitch (true) [deg]"), ax[1].set_title("pitch"), ax[1].legend(fontsize=7)
    ax[2].set_ylabel("wheel goal [0.229 rev/min]"), ax[2].set_title("wheel commands")
    ax[2].legend(fontsize=7)
    for a in ax:
        a.set_xlabel("t [s]"), a.grid(True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _track_fig(sc: Any, runs: dict[str, dict[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    first = next(iter(runs.values()))["series"]
    ax[0].plot(first["tel_x_ref"], first["tel_y_ref"], "k--", lw=1, label="reference")
    for ctrl, row in runs.items():
        s, c = row["series"], _COLOUR[ctrl]
        ax[0].plot(s["x"], s["y"], color=c, lw=1.2,
                   label=f"{ctrl} (true): {1000 * row['final_position_error_m']:.2f} mm")
        # the true position against the reference the robot had at that instant
        tt = np.asarray(s["tel_t"])
        err = np.hypot(np.interp(tt, s["t"], s["x"]) - np.asarray(s["tel_x_ref"]),
                       np.interp(tt, s["t"], s["y"]) - np.asarray(s["tel_y_ref"]))
        ax[1].plot(tt, 1000 * err, color=c, label=ctrl)
        ax[2].plot(s["t"], np.degrees(s["pitch"]), color=c, label=ctrl)
    ax[0].set_aspect("equal", adjustable="datalim"), ax[0].set_title(sc.name)
    ax[0].set_xlabel("x [m]"), ax[0].set_ylabel("y [m]"), ax[0].legend(fontsize=7)
    ax[1].set_xlabel("t [s]"), ax[1].set_ylabel("|position error| (true) [mm]")
    ax[1].set_yscale("log"), ax[1].legend(fontsize=7)
    ax[2].set_xlabel("t [s]"), ax[2].set_ylabel("pitch (true) [deg]"), ax[2].legend(fontsize=7)
    for a in ax:
        a.grid(True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _cell(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def run_paper(spec: Any, out: Path) -> dict[str, Any]:
    """Writes out/fig{1..4}_*.png, out/metrics.md and out/metrics.json; returns the table."""
    out.mkdir(parents=True, exist_ok=True)
    runs = _runs(spec)
    table: list[dict[str, Any]] = []
    figures = []
    for k, sc in enumerate(spec.scenarios):
        by = {ctrl: row for s, ctrl, row in runs if s.name == sc.name}
        slug = "".join(c if c.isalnum() else "_" for c in sc.name.lower()).strip("_")
        path = out / f"fig{k + 1}_{slug}.png"
        figures.append((_step_fig if sc.kind != "track" else _track_fig)(sc, by, path).name)
        for ctrl, row in by.items():
            table.append({"scenario": sc.name, "controller": ctrl,
                          **{key: row[key] for key in TABLE_KEYS}})
    head = "| scenario | controller | " + " | ".join(TABLE_KEYS) + " |"
    lines = [head, "|" + "---|" * (len(TABLE_KEYS) + 2)]
    lines += ["| " + " | ".join(_cell(r[k]) for k in ("scenario", "controller", *TABLE_KEYS))
              + " |" for r in table]
    (out / "metrics.md").write_text(
        f"# The paper's four simulations ({spec.path}), SMC, SMC + FBFN and LQR\n\n"
        "C firmware + plant (the sweep's engine), robot 0 of the spec. Units: s, %, "
        "m/s or rad/s (steady_state_error: of the stepped quantity), m, deg. `-`: does not "
        "apply (no step, no pose reference).\n\n" + "\n".join(lines) + "\n\n"
        + "\n".join(f"![{f}]({f})" for f in figures) + "\n")
    doc = {"spec": str(spec.path), "figures": figures,
           "rows": [{k: (None if isinstance(v, float) and math.isnan(v) else v)
                     for k, v in r.items()} for r in table]}
    (out / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc
