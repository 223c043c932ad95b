"""Every bad input of issue 11 gets one line on stderr and a non-zero exit, no traceback,
and is caught before the long work starts: the simulation / the robot link is replaced by
a stub that fails the test if it is reached."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from balbot.cli.main import main
from balbot.codegen.robot import load
from balbot.hil import trajectories

SQUARE = "x,y\n0.5,0\n0.5,0.5\n0,0.5\n0,0\n"     # 0.5 m sides, turning radius 0.25/0.5


class Reached(Exception):
    pass


@pytest.fixture
def no_run(monkeypatch):
    """The simulation and the robot link must not be reached."""
    import balbot.hil.sim as sim
    import balbot.host.link as link

    def boom(*a, **k):
        raise Reached("the long work started")

    monkeypatch.setattr(sim, "simulate", boom)
    monkeypatch.setattr(link.Robot, "connect", classmethod(lambda cls, *a, **k: boom()))


def run(capsys, *argv: str) -> tuple[int, str]:
    try:
        code = main(list(argv))
    except SystemExit as exc:      # argparse usage errors
        code = int(exc.code or 0)
    return code, capsys.readouterr().err


def one_line(code: int, err: str, text: str) -> None:
    assert code != 0, err
    assert "Traceback" not in err and "the long work started" not in err, err
    lines = [ln for ln in err.strip().splitlines() if "warning:" not in ln]
    assert len(lines) == 1 and text in lines[0], err


def read_only_dir(tmp_path: Path) -> Path:
    """root writes through chmod 555, so then a folder of /sys (root gets EACCES there)."""
    if os.geteuid() == 0:
        return Path("/sys/balbot-nope")
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    return d / "out"


def csv_file(tmp_path: Path, content: str | bytes, name: str = "t.csv") -> str:
    f = tmp_path / name
    f.write_bytes(content if isinstance(content, bytes) else content.encode())
    return str(f)


@pytest.mark.parametrize("value", ["nan", "inf"])
def test_sim_duration_not_finite(capsys, no_run, value) -> None:
    code, err = run(capsys, "sim", "--duration", value)
    one_line(code, err, f"--duration must be a positive finite number of seconds, not "
                        f"{value}")


def test_sim_plot_to_proc_is_refused_before_the_run(capsys, no_run) -> None:
    code, err = run(capsys, "sim", "--plot", "/proc/x.png")
    one_line(code, err, "cannot write /proc/x.png (--plot)")


def test_sim_json_under_a_file(tmp_path: Path, capsys, no_run) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    code, err = run(capsys, "sim", "--json", str(f / "m.json"))
    one_line(code, err, f"{f} is a file, not a folder")


def test_sim_plot_of_unknown_image_type(tmp_path: Path, capsys, no_run) -> None:
    code, err = run(capsys, "sim", "--plot", str(tmp_path / "x.xyz"))
    one_line(code, err, "unknown image type '.xyz'")


@pytest.mark.parametrize("out, text", [("/proc/nope", "cannot write /proc/nope (--out)"),
                                       ("/dev/null", "it is not a folder")])
def test_gen_out_unwritable(capsys, out, text) -> None:
    code, err = run(capsys, "gen", "--out", out)
    one_line(code, err, text)


def test_gen_out_read_only_dir(tmp_path: Path, capsys) -> None:
    out = read_only_dir(tmp_path)
    code, err = run(capsys, "gen", "--out", str(out))
    one_line(code, err, f"cannot write {out} (--out)")


@pytest.mark.parametrize("override, text", [
    ("k_alpha=1000", "--set k_alpha=1000 is outside its bounds [0, 50]"),  # robot.toml
    ("k_alpha=-1", "--set k_alpha=-1 is outside its bounds [0, 50]"),
    ("k_alpha=nan", "not a finite number"),
])
def test_gen_set_outside_the_bounds_is_refused(tmp_path: Path, capsys, override, text) -> None:
    code, err = run(capsys, "gen", "--out", str(tmp_path / "fw"), "--set", override)
    one_line(code, err, text)
    assert not (tmp_path / "fw" / "balbot").exists()


@pytest.mark.parametrize("content, text", [
    ("x,y\n1,0\n2\n", "line 3 has 1 fields, the header 2"),
    (b"x,y\n1,\xff\n", "not UTF-8 text"),
    ("x,y\n1e9,0\n", "waypoint (1e+09, 0) is more than 10000 m away"),
    ("x,y\n1,nan\n", "line 2, column y: not a finite number"),
    ("t,v,w\n0,0.2\n", "line 2 has 2 fields, the header 3"),
])
@pytest.mark.parametrize("command", ["sim", "track"])
def test_malformed_trajectory_files(tmp_path: Path, capsys, no_run, content, text,
                                    command) -> None:
    code, err = run(capsys, command, "--port", "/dev/ttyNOPE0", "--trajectory",
                    csv_file(tmp_path, content)) if command == "track" else \
        run(capsys, command, "--trajectory", csv_file(tmp_path, content))
    one_line(code, err, text)


def test_a_trajectory_file_over_the_size_limit(tmp_path: Path, capsys, no_run,
                                               monkeypatch) -> None:
    monkeypatch.setattr(trajectories, "MAX_FILE_BYTES", 100)
    code, err = run(capsys, "sim", "--trajectory",
                    csv_file(tmp_path, "x,y\n" + "1,0\n" * 40))   # 4 + 160 bytes > 100
    one_line(code, err, "164 bytes is over")


def test_plot_of_a_non_utf8_file(tmp_path: Path, capsys) -> None:
    code, err = run(capsys, "plot", csv_file(tmp_path, b"seq,\xff\xfe\n1,2\n"))
    one_line(code, err, "not UTF-8 text")


def test_track_json_to_proc_is_refused_before_connecting(capsys, no_run) -> None:
    code, err = run(capsys, "track", "--port", "/dev/ttyNOPE0", "--json", "/proc/x.json")
    one_line(code, err, "cannot write /proc/x.json (--json)")


@pytest.mark.parametrize("command", ["sim", "track"])
def test_a_square_tighter_than_the_turning_radius_is_refused(tmp_path: Path, capsys, no_run,
                                                             command) -> None:
    port = ["--port", "/dev/ttyNOPE0"] if command == "track" else []
    code, err = run(capsys, command, *port, "--trajectory", csv_file(tmp_path, SQUARE))
    # The corner at (0.5, 0) heading +x: the left turning circle's centre is (0.5, 0.5)
    # (radius 0.25 m/s / 0.5 rad/s = 0.5 m), exactly the next corner: inside, unreachable.
    one_line(code, err, "the turn from waypoint 1 (0.5, 0) to waypoint 2 (0.5, 0.5) is "
                        "tighter than the path's turning radius 0.5 m")
    assert "and 1 more" in err        # the corner (0, 0.5) -> (0, 0) likewise


def test_allow_infeasible_runs_it_with_a_warning(tmp_path: Path, capsys, no_run) -> None:
    code, err = run(capsys, "sim", "--trajectory", csv_file(tmp_path, SQUARE),
                    "--allow-infeasible", "--duration", "60")
    assert "warning: infeasible" in err and "the long work started" in err   # it ran


def test_a_profile_faster_than_max_speed_is_refused(tmp_path: Path, capsys, no_run) -> None:
    code, err = run(capsys, "sim", "--trajectory", csv_file(tmp_path, "t,v,w\n0,0.2,0\n"
                                                                      "2,5,0\n"))
    vmax = load()["max_speed"]                                       # robot.toml max_speed
    one_line(code, err, "segment 2 (line 3, t 2..end s): v 5 m/s is faster than max_speed "
                        f"{vmax:g} m/s")


def test_a_profile_turning_faster_than_max_yaw_rate_is_refused(tmp_path: Path, capsys,
                                                               no_run) -> None:
    code, err = run(capsys, "sim", "--trajectory", csv_file(tmp_path, "t,v,w\n0,0.2,2\n"))
    # radius 0.2/2 = 0.1 m; max_yaw_rate W rad/s at 0.2 m/s allows 0.2/W m (robot.toml's W;
    # 0.8 today: 0.25 m)
    w_max = load()["max_yaw_rate"]
    one_line(code, err, "w 2 rad/s (turning radius 0.1 m) is tighter than max_yaw_rate "
                        f"{w_max:g} rad/s allows ({0.2 / w_max:.3g} m at 0.2 m/s)")


def test_a_path_longer_than_the_duration_is_warned_about(tmp_path: Path, capsys,
                                                         no_run) -> None:
    code, err = run(capsys, "sim", "--trajectory", csv_file(tmp_path, "x,y\n10,0\n"),
                    "--duration", "5")
    # 10 m at trajectory_speed 0.25 m/s = 40 s
    assert "warning:" in err and "the path takes 40.0 s, longer than the 5 s" in err
    assert "the long work started" in err


def test_a_1km_waypoint_costs_only_the_duration_asked_for(tmp_path: Path) -> None:
    tr = trajectories.make(csv_file(tmp_path, "x,y\n1000,0\n"), load(), duration=30.0)
    # 30 s + at most MAX_TAIL_S = 60 s of the 4000 s path, at 1 ms: 90001 samples
    assert len(tr.t) == 90001
    assert tr.at(20.0)[:2] == pytest.approx((5.0, 0.0), abs=1e-9)   # 0.25 m/s * 20 s
