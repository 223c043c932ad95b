"""`balbot sim` as a user runs it."""

import json

import pytest
from balbot.cli.main import main


def test_sim_writes_metrics_json_and_plot(tmp_path, capsys):
    js, png = tmp_path / "m.json", tmp_path / "p.png"
    rc = main(["sim", "--trajectory", "line", "--duration", "3", "--json", str(js),
               "--plot", str(png), "--plant-param", "body_mass=2.8"])
    assert rc == 0
    m = json.loads(js.read_text())
    for key in ("fell", "max_pitch_deg", "final_pitch_deg", "final_position_error_m",
                "final_heading_error_deg", "max_roll_deg", "realtime_factor"):
        assert key in m
    assert m["fell"] is False
    assert png.stat().st_size > 10_000
    assert json.loads(capsys.readouterr().out) == m


@pytest.mark.parametrize("argv, match", [
    # plant params are checked by hil.plant.validate_overrides now (names, finite, bounds)
    (["--plant-param", "bogus=1"], "bogus: is not a plant parameter"),
    (["--plant-param", "body_mas=3"], "did you mean body_mass?"),
    (["--plant-param", "k1=3"], "use --param"),
    (["--plant-param", "body_mass=-5"], "outside [0.3, 20] kg"),
    (["--plant-param", "body_mass=0"], "outside"),
    (["--plant-param", "body_mass=nan"], "finite"),
    (["--plant-param", "wheel_radius=0"], "outside"),
    (["--plant-param", "gravity=-9.81"], "outside"),
    (["--plant-param", "plant_rate_hz=1"], "outside"),
    (["--plant-param", "plant_rate_hz=3000"], "multiple of control_rate_hz"),
    (["--plant-param", "body_mass"], "expected NAME=VALUE"),
    (["--param", "k1=99"], "outside"),
    (["--param", "body_mass=3"], "not a live parameter"),
    (["--trajectory", "nope.csv"], "does not exist"),
    (["--duration", "0"], "positive"),
    (["--fault", "push:force=3"], "takes payload, knees"),
    (["--fault", "payload:mass=-1"], "mass must be >= 0"),
    (["--fault", "payload:weight=1"], "expected one of"),
])
def test_sim_rejects_bad_input_with_a_clear_message(argv, match, capsys):
    assert main(["sim", "--duration", "1", *argv]) == 2
    assert match in capsys.readouterr().err


def test_a_bad_plant_param_is_one_line_and_names_no_hundred_parameters(capsys):
    assert main(["sim", "--duration", "1", "--plant-param", "foo=1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and len(err) < 200 and "Traceback" not in err


def test_sim_runs_fbfn_with_a_payload_dropped_on(tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["sim", "--duration", "1", "--controller", "fbfn", "--fault",
                 "payload:mass=1,height=0.2,at=0.5", "--json", str(out)]) == 0
    assert '"fell": false' in out.read_text()
