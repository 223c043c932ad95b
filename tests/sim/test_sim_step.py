"""`balbot sim --trajectory yaw-step / speed-step`: the paper's first two simulations, their
step-response figures against the yaw SMC's designed closed loop (eq. 23-27), by hand."""

from __future__ import annotations

import json
import math
import tomllib

import pytest
from balbot.cli.main import main

from balbot.paths import PACKAGE_ROOT


def _robot() -> dict[str, float]:
    """robot.toml's values, read directly (not through the code under test)."""
    data = tomllib.loads((PACKAGE_ROOT / "codegen" / "robot.toml").read_text())
    out: dict[str, float] = {}

    def walk(d: dict) -> None:
        for k, v in d.items():
            if isinstance(v, dict) and "value" in v:
                out[k] = v["value"]
            elif isinstance(v, dict):
                walk(v)
            elif isinstance(v, (int, float)):
                out.setdefault(k, v)
    walk(data)
    return out


def test_yaw_step_follows_the_yaw_smcs_designed_closed_loop(tmp_path, capsys) -> None:
    js, png = tmp_path / "m.json", tmp_path / "yaw.png"
    # the designed loop's figures: without the IMU's white noise, which adds a tail that
    # depends on the seed (seeds 0-3: settled after 0.50, 0.37, 0.40, 0.36 s; noiseless 0.37)
    assert main(["sim", "--trajectory", "yaw-step", "--json", str(js), "--plot", str(png),
                 "--plant-param", "imu_gyro_noise_dps=0",
                 "--plant-param", "imu_acc_noise_ug=0"]) == 0
    m = json.loads(js.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))
    assert png.stat().st_size > 10_000
    r = _robot()
    step, T = 0.5, 1.0 / r["control_rate_hz"]            # the paper's 0.5 rad/s at 1 s
    # Designed loop: the firmware rate-limits w_ref at max_yaw_accel, so the reference is a
    # ramp of step/max_yaw_accel s; eq. 25 with the feedforward w_ref' makes the sliding
    # variable s = w - w_ref obey s' = -(k_eta1/phi_eta + k_eta2) s inside the boundary
    # layer (eq. 27): w follows the ramp exactly, any lag decays with
    # tau_e = 1/(k_eta1/phi_eta + k_eta2) = 1/16 s.
    ramp = step / r["max_yaw_accel"]
    tau_e = 1.0 / (r["k_eta1"] / r["phi_eta"] + r["k_eta2"])
    # The sampled loop acts on data up to actuation_latency + 2 T old (one period to the
    # servo, the hold, the odometry's backward difference): the feedforward keeps
    # accelerating that long after the ramp stopped -> overshoot <= max_yaw_accel d / step,
    # and the lag adds d to the decay's time constant.
    d = r["actuation_latency"] + 2 * T
    assert 0.8 * ramp - math.log(9) * tau_e <= m["rise_time_s"] <= 0.8 * ramp + \
        math.log(9) * tau_e
    assert 0.0 <= m["overshoot_pct"] <= 100 * r["max_yaw_accel"] * d / step
    assert 0.98 * ramp <= m["settling_time_s"] <= ramp - math.log(0.02) * (tau_e + d)
    # steady state: the wheels' goals are whole units of 0.229 rev/min (XM430 e-manual);
    # one unit of difference between them is R (0.229 2 pi / 60) / (2 b) of yaw rate, the
    # servo's integrator averages it: the mean error stays within half of that
    unit = r["wheel_radius"] * 0.229 * 2 * math.pi / 60 / (2 * r["half_track"])
    assert abs(m["steady_state_error"]) <= unit / 2
    assert m["final_yaw_rate_error"] <= 2 * unit and m["step_max_pitch_deg"] < 2.0
    # no pose reference: null in the file (JSON has no NaN; a strict reader takes it)
    assert not m["fell"] and m["final_position_error_m"] is None
    assert "yaw_rate" not in capsys.readouterr().err


def test_speed_step_has_its_figures(tmp_path) -> None:
    js = tmp_path / "m.json"
    # the paper's 10 s: the speed SMC's slow pole (-1.25 +- 0.22j, tests/controllers/
    # test_poles.py) overshoots and settles (2 %) only after ~6 s
    assert main(["sim", "--trajectory", "speed-step", "--json", str(js)]) == 0
    m = json.loads(js.read_text())
    for k in ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error",
              "step_max_pitch_deg", "final_speed_error", "final_yaw_rate_error"):
        assert math.isfinite(m[k]), k
    # the balance SMC leans forward to accelerate: the pitch during the step is the paper's
    # point; the 0.25 m/s step is reached (10-90 %) within the slow pole's ~1 s
    assert 0.5 < m["step_max_pitch_deg"] < 10 and 0.0 < m["rise_time_s"] < 1.0


@pytest.mark.parametrize("argv, match", [
    (["--trajectory", "yaw-step", "--step", "9"], "within max_yaw_rate"),
    (["--trajectory", "speed-step", "--step", "0"], "non-zero"),
    (["--trajectory", "yaw-step", "--step-at", "20"], "--step-at 20"),
    (["--trajectory", "yaw-step", "--step", "nan"], "finite"),
    (["--trajectory", "line", "--step", "0.1"], "yaw-step or speed-step only"),
])
def test_bad_step_options(argv, match, capsys) -> None:
    assert main(["sim", *argv]) == 2
    assert match in capsys.readouterr().err
