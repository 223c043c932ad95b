"""``--plant-file`` (issue 20): a [plant] table of --plant-param names and values, taken by
`balbot sim`, `balbot emulate` and `balbot sweep` (the spec's robot centre)."""

from __future__ import annotations

import argparse
import json

import pytest
from balbot.cli.commands.sweep import load as load_sweep
from balbot.cli.main import main
from balbot.codegen.robot import RobotDescriptionError, load
from balbot.hil.plant_file import read_plant_file, write_plant_file

ROBOT = load()


def _file(tmp_path, text: str):
    p = tmp_path / "robot-id.toml"
    p.write_text(text)
    return p


def test_sim_with_a_plant_file_is_sim_with_its_plant_params(tmp_path, capsys) -> None:
    f = _file(tmp_path, "[plant]\ncom_height = 0.27\nbody_mass = 3.0\n"
                        "[uncertainty]\ncom_height = 0.001\n")
    argv = ["sim", "--trajectory", "speed-step", "--duration", "2"]
    assert main([*argv, "--plant-file", str(f)]) == 0
    by_file = json.loads(capsys.readouterr().out)
    assert main([*argv, "--plant-param", "com_height=0.27",
                 "--plant-param", "body_mass=3.0"]) == 0
    by_param = json.loads(capsys.readouterr().out)
    by_file.pop("realtime_factor"), by_param.pop("realtime_factor")
    assert by_file == by_param
    # the nominal robot leans differently: the file did act
    assert main(argv) == 0
    nominal = json.loads(capsys.readouterr().out)
    assert nominal["max_pitch_deg"] != by_file["max_pitch_deg"]


def test_plant_param_wins_over_the_file(tmp_path, capsys) -> None:
    f = _file(tmp_path, "[plant]\nbody_mass = 3.0\n")
    argv = ["sim", "--trajectory", "speed-step", "--duration", "2"]
    assert main([*argv, "--plant-file", str(f), "--plant-param", "body_mass=2.6"]) == 0
    a = json.loads(capsys.readouterr().out)
    assert main(argv) == 0
    b = json.loads(capsys.readouterr().out)
    assert a["max_pitch_deg"] == b["max_pitch_deg"]


@pytest.mark.parametrize("command", [["sim", "--duration", "1"], ["emulate"]])
@pytest.mark.parametrize("text, match", [
    ("[plant]\nbody_mas = 3.0\n", "did you mean body_mass?"),
    ("[plant]\nk1 = 3.0\n", "use --param"),
    ("[plant]\nbody_mass = -1.0\n", "outside"),
    ("[plant]\nbody_mass = \"heavy\"\n", "expected a number"),
    ("[robot]\nbody_mass = 3.0\n", "unknown table"),
    ("body_mass = 3.0\n", "unknown table"),
    ("[plant\n", "not valid TOML"),
])
def test_a_bad_plant_file_is_refused_in_one_line(tmp_path, capsys, command, text,
                                                 match) -> None:
    f = _file(tmp_path, text)
    assert main([*command, "--plant-file", str(f)]) == 2
    err = capsys.readouterr().err
    assert match in err and str(f) in err and "Traceback" not in err


def test_emulate_refuses_a_sim_only_name_in_the_file(tmp_path, capsys) -> None:
    f = _file(tmp_path, "[plant]\ninit_pitch_deg = 3.0\n")
    assert main(["emulate", "--plant-file", str(f)]) == 2
    assert "only `balbot sim` uses it" in capsys.readouterr().err


def test_missing_file(tmp_path, capsys) -> None:
    assert main(["sim", "--plant-file", str(tmp_path / "none.toml")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_write_then_read_round_trips(tmp_path) -> None:
    p = tmp_path / "id.toml"
    write_plant_file(p, {"com_height": 0.27, "actuation_latency": 0.012},
                     {"com_height": 0.002}, note="by hand", info={"cost": 1.5, "run": "a b"})
    assert read_plant_file(p, ROBOT) == {"com_height": 0.27, "actuation_latency": 0.012}
    with pytest.raises(RobotDescriptionError):
        read_plant_file(_file(tmp_path, "[plant]\nnope = 1.0\n"), ROBOT)


def test_sweep_centres_the_spec_on_the_file(tmp_path) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text('[sweep]\nrobots = 40\n[[scenario]]\nname = "c"\nkind = "track"\n'
                    'trajectory = "circle"\n[plant]\n'
                    'com_height = { dist = "uniform", rel = 0.10 }\n')
    f = _file(tmp_path, "[plant]\ncom_height = 0.30\nbody_mass = 3.5\n")
    ns = argparse.Namespace(spec=str(spec), strict=False, robots=None, spec_seed=None,
                            plant_file=str(f))
    draws = load_sweep(ns).draws()
    heights = [d["com_height"] for d in draws]
    # +-10 % around the file's 0.30 (not robot.toml's 0.2414): [0.27, 0.33]
    assert min(heights) >= 0.27 and max(heights) <= 0.33 and min(heights) < 0.285 < 0.315 \
        < max(heights)
    assert all(d["body_mass"] == 3.5 for d in draws)       # not drawn: the file's value
    ns.plant_file = None
    assert all(0.2414 * 0.9 <= d["com_height"] <= 0.2414 * 1.1 and "body_mass" not in d
               for d in load_sweep(ns).draws())
    ns.plant_file = str(_file(tmp_path, "[plant]\nbody_mas = 3.0\n"))
    from balbot.host.errors import BalbotError
    with pytest.raises(BalbotError, match="did you mean body_mass"):
        load_sweep(ns)
