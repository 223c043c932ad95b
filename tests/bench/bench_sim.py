"""Simulation speed, and the SMC of the paper against the LQR baseline on the same scenarios.

Writes build/controller_comparison.md (a side-by-side table) next to the JSON figures."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from balbot.hil.sim import SimConfig, simulate

NOMINAL = [("circle", {}), ("line", {}), ("figure8", {})]
# Plant mismatch the nominal controllers never see, from mild to hard.
MISMATCH = [
    ("mass x1.3, CoM x1.2", {"body_mass": 2.6 * 1.3, "com_height": 0.2414 * 1.2}),
    ("mass x1.6, CoM x1.5", {"body_mass": 2.6 * 1.6, "com_height": 0.2414 * 1.5}),
    ("IMU pitch bias 0.5 deg", {"imu_pitch_bias_deg": 0.5}),
    ("IMU pitch bias 2 deg", {"imu_pitch_bias_deg": 2.0}),
    ("latency 20 ms", {"actuation_latency": 0.02}),
    ("latency 40 ms", {"actuation_latency": 0.04}),
    ("servo speed lag x4", {"speed_estimate_lag": 0.016}),
    # the IMU is the IMU library on a raw accelerometer now: its height matters, not a lag
    ("IMU board 0.2 m above the axle", {"imu_mount_z": 0.2}),
    # the motor model's stall torque is V eta N k / R_m: twice the winding resistance halves it
    ("stall torque x0.5", {"motor_resistance": 10.4}),
    ("XM430 default velocity gains", {"velocity_p_gain": 100, "velocity_i_gain": 1920}),
    ("battery 10.8 V", {"battery_voltage": 10.8}),
    ("friction x5", {"viscous_friction": 0.05, "coulomb_friction": 0.1}),
]


FBFN_REPORT = Path("build/controller_comparison_fbfn.md")


def _one(job: tuple[str, str, str, dict]) -> tuple[str, str, str, dict]:
    ctrl, traj, label, plant = job
    m = simulate(SimConfig(trajectory=traj, duration=30.0, controller=ctrl,
                           plant_overrides=plant)).metrics
    return ctrl, traj, label, m


def run() -> dict[str, float | int]:
    jobs = [(c, traj, "nominal", {}) for c in ("smc", "lqr") for traj, _ in NOMINAL]
    jobs += [(c, "circle", label, plant) for c in ("smc", "lqr") for label, plant in MISMATCH]
    with ProcessPoolExecutor(2) as ex:
        results = list(ex.map(_one, jobs))
    out: dict[str, float | int] = {}
    rows = ["| scenario | trajectory | SMC pos. error [mm] | LQR pos. error [mm] | "
            "SMC max pitch [deg] | LQR max pitch [deg] |", "|---|---|---|---|---|---|"]
    table: dict[tuple[str, str], dict[str, dict]] = {}
    for ctrl, traj, label, m in results:
        table.setdefault((label, traj), {})[ctrl] = m
    survived = {"smc": 0, "lqr": 0}
    for (label, traj), by in table.items():
        cells = []
        for c in ("smc", "lqr"):
            m = by[c]
            ok = not m["fell"] and m["final_position_error_m"] < 0.03
            if label != "nominal":
                survived[c] += ok
            cells.append("fell" if m["fell"] else f"{1000 * m['final_position_error_m']:.2f}")
        rows.append(f"| {label} | {traj} | {cells[0]} | {cells[1]} | "
                    f"{by['smc']['max_pitch_deg']:.1f} | {by['lqr']['max_pitch_deg']:.1f} |")
        if label == "nominal":
            for c in ("smc", "lqr"):
                out[f"{c}_{traj}_position_error_m"] = round(by[c]["final_position_error_m"], 6)
                out[f"{c}_{traj}_heading_error_deg"] = round(by[c]["final_heading_error_deg"], 4)
    out["smc_mismatch_survived"] = survived["smc"]
    out["lqr_mismatch_survived"] = survived["lqr"]
    out["mismatch_scenarios"] = len(MISMATCH)
    smc_circle = table[("nominal", "circle")]["smc"]
    out["sim_realtime_factor"] = round(smc_circle["realtime_factor"], 2)
    report = Path("build/controller_comparison.md")
    report.parent.mkdir(parents=True, exist_ok=True)
    report.write_text(
        "# SMC (paper) vs LQR baseline, both on the nominal model\n\n"
        "RMS position error over the last 10 s of 30 s; a scenario counts as survived when "
        "the robot stays up with < 30 mm error. Mismatch scenarios run the circle.\n\n"
        + "\n".join(rows) + "\n\n"
        f"Survived mismatch: SMC {survived['smc']}/{len(MISMATCH)}, "
        f"LQR {survived['lqr']}/{len(MISMATCH)}\n"
        # bench_fbfn (run before this module): fixed SMC, SMC + FBFN and LQR side by side
        + (("\n" + FBFN_REPORT.read_text()) if FBFN_REPORT.exists() else ""))
    print(report.read_text())
    return out
