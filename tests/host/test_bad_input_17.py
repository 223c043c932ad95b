"""The bad inputs of issue 17, one case each: one line on stderr, exit 2, no traceback,
and nothing started (the simulation, the robot link, the emulator and its truth socket are
stubs that fail the test when reached)."""

from __future__ import annotations

from pathlib import Path

import pytest
from balbot.cli.main import main


class Reached(Exception):
    pass


@pytest.fixture
def nothing_starts(monkeypatch):
    import balbot.hil.emulator as emulator
    import balbot.hil.sim as sim
    import balbot.hil.truth as truth
    import balbot.host.link as link

    def boom(*a, **k):
        raise Reached("the long work started")

    monkeypatch.setattr(sim, "simulate", boom)
    monkeypatch.setattr(link.Robot, "connect", classmethod(lambda cls, *a, **k: boom()))
    monkeypatch.setattr(emulator, "run_emulator", boom)
    monkeypatch.setattr(truth, "TruthClient", boom)


# (argv, text of the one error line); {tmp} is the test's folder
CASES = [
    ("track --port /dev/null --duration 1e12", "longer than the longest run, 3600 s"),
    ("sim --duration 0.001", "shorter than one control period (0.005 s)"),
    ("telemetry --port /dev/null --frames 0", "--frames: must be at least 1, not 0"),
    ("telemetry --port /dev/null --frames -5", "--frames: must be at least 1, not -5"),
    ("emulate --fault push:force=nan", "push: force=nan is not a finite number"),
    ("emulate-ctl --truth {tmp}/truth.sock fault push:force=nan",
     "push: force=nan is not a finite number"),
    ("emulate-ctl --truth {tmp}/truth.sock place --pitch 1e9",
     "1e9 deg is beyond +-90 deg"),
    ("telemetry --port /dev/null --record {tmp}/nonexistent/x.csv",
     "folder {tmp}/nonexistent does not exist"),
    ("telemetry --port /dev/null --record {tmp}/x.txt", "give a .csv or .mcap file name"),
    ("param set k_s1 -inf --port /dev/null", "k_s1 = -inf: not a finite number"),
]


@pytest.mark.parametrize("argv, text", CASES, ids=[c[0].replace("{tmp}", "TMP") for c in CASES])
def test_a_bad_input_is_one_line_and_exit_2_before_any_work(
        tmp_path: Path, capsys, nothing_starts, argv: str, text: str) -> None:
    try:
        code = main(argv.format(tmp=tmp_path).split())
    except SystemExit as exc:          # argparse usage errors
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err and "the long work started" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and text.format(tmp=tmp_path) in lines[0], err
    assert not (tmp_path / "nonexistent").exists()      # --record made no folder
    assert not (tmp_path / "x.txt").exists()


def test_emulate_ctl_state_never_prints_invalid_json(monkeypatch, capsys, tmp_path) -> None:
    """A diverged emulator (NaN in its state) still prints JSON that a strict parser reads,
    with null for the NaN, names them on stderr and exits 1."""
    import json

    import balbot.hil.truth as truth

    class Client:
        def __init__(self, *a, **k) -> None:
            pass

        def __enter__(self):
            return self

        def __exit__(self, *a) -> None:
            pass

        def request(self, cmd: str, **kw):
            assert cmd == "truth"
            return {"ok": True, "t": 1.5, "pitch": float("nan"), "x": 0.25,
                    "u": [1.0, float("inf")]}

    sock = tmp_path / "truth.sock"
    sock.write_text("")
    monkeypatch.setattr(truth, "TruthClient", Client)
    code = main(["emulate-ctl", "--truth", str(sock), "state"])
    out, err = capsys.readouterr()

    def strict(token: str) -> None:
        raise ValueError(f"not JSON: {token}")

    state = json.loads(out, parse_constant=strict)       # NaN / Infinity would raise
    assert state == {"t": 1.5, "pitch": None, "x": 0.25, "u": [1.0, None]}
    assert code == 1 and "pitch, u[1] are not finite" in err
