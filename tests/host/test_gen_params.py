"""`balbot gen --params FILE.toml`: live-parameter defaults from a [params] file (the shape
`balbot calibrate` writes and `balbot param load` reads)."""

import pytest
from balbot.cli.main import main


def test_the_params_file_becomes_the_firmware_defaults(tmp_path, capsys):
    f = tmp_path / "odo.toml"
    f.write_text("[params]\nodo_half_track = 0.105\nodo_radius_left = 0.101\n")
    assert main(["gen", "--params", str(f), "--out", str(tmp_path / "fw")]) == 0
    table = (tmp_path / "fw" / "balbot" / "src" / "balbot_params.c").read_text()
    assert '{"odo_half_track", 0.105f,' in table and '{"odo_radius_left", 0.101f,' in table


@pytest.mark.parametrize("content, match", [
    ("[params]\nodo_half_track = 0.5\n", "outside"),
    ("odo_half_track = 0.1\n", "no \\[params\\] table"),
    ("[params]\nbody_mass = 3.0\n", "not a live parameter"),
    ("[params]\nodo_half_track = 'x'\n", "not a number"),
    ("[params\n", "not valid TOML"),
])
def test_bad_params_files_are_refused_in_one_line(tmp_path, capsys, content, match):
    f = tmp_path / "p.toml"
    f.write_text(content)
    assert main(["gen", "--params", str(f), "--out", str(tmp_path / "fw")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    import re
    assert re.search(match, err), err
